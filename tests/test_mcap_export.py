"""``pspm export RUN_DIR --format mcap``: the file read back with the ``mcap`` reader holds every
row of every table of the run directory, exactly, on one time base.

The CSVs are parsed here on their own (``csv`` and ``float``), not with the exporter's reader:
each message's fields must equal the CSV's cells (NaN as ``null``), each message's log time must
be its row's time in ns, rounded, and the channels of a table together must hold all its rows
and columns (split by side).  Runs: a simulated haptic run (ve.csv), a simulated teleoperation
run with loss (NaN arrival times), and a real-time side's directory written by ``Side.write``
on a fake clock with a genuine peer's packets, gathered into a ``pspm teleop`` layout.
"""
import csv
import json
import math
import re

import pytest

mcap_reader = pytest.importorskip("mcap.reader", reason="the 'mcap' extra")
try:
    import jsonschema  # not a dependency: where it is installed, the schemas are checked too
except ImportError:
    jsonschema = None

from conftest import run_cli  # noqa: E402
from foxglove_rules import foxglove_reads  # noqa: E402
from test_side_loop import T0, FakeClock, cfg_of, make_side  # noqa: E402

from pspm.interop.mcap_export import export_mcap, flatten  # noqa: E402


def csv_table(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def cell(col, text):
    if col == "session":
        return text
    if col in ("side", "k", "seq", "arrivals", "events", "n"):
        return int(text)
    v = float(text)
    return v if math.isfinite(v) else None


def read_mcap(path):
    """{topic: [(log_time, publish_time, message dict)]}, metadata {name: dict}, attachments
    {name: bytes}, {topic: (schema encoding, message encoding, schema dict)}."""
    with open(path, "rb") as fh:
        r = mcap_reader.make_reader(fh, validate_crcs=True)
        msgs, chans = {}, {}
        for schema, channel, message in r.iter_messages(log_time_order=True):
            msgs.setdefault(channel.topic, []).append((message.log_time, message.publish_time,
                                                       json.loads(message.data)))
            chans[channel.topic] = (schema.encoding, channel.message_encoding, json.loads(schema.data))
        for channel in r.get_summary().channels.values():     # channels without a message too
            msgs.setdefault(channel.topic, [])
        stats = r.get_summary().statistics          # the summary section agrees with the messages
        assert stats.message_count == sum(map(len, msgs.values()))
        assert stats.channel_count == len(msgs)
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        att = {a.name: bytes(a.data) for a in r.iter_attachments()}
    return msgs, meta, att, chans


SIDE_COL = re.compile(r"^[A-Za-z]+?([12])(_\d+)?$")


def check_table(msgs, path, tcol, prefix_side=None):
    """The channels of one CSV hold its rows exactly; returns the topics checked."""
    cols, rows = csv_table(path)
    stem = path.stem
    if prefix_side is not None:
        groups = {prefix_side: (cols, rows)}
    elif "side" in cols:
        j = cols.index("side")
        groups = {{"1": "master", "2": "slave"}[s]: (cols, [r for r in rows if r[j] == s]) for s in ("1", "2")}
        assert sum(len(g[1]) for g in groups.values()) == len(rows)
    elif stem == "ve":
        groups = {"slave": (cols, rows)}
    else:       # servo.csv of a simulated run: each side's columns, t with both
        groups = {}
        for s, name in (("1", "master"), ("2", "slave")):
            keep = [j for j, c in enumerate(cols) if not SIDE_COL.match(c) or SIDE_COL.match(c).group(1) == s]
            groups[name] = ([cols[j] for j in keep], [[r[j] for j in keep] for r in rows])
        assert {c for g in groups.values() for c in g[0]} == set(cols)
    topics = []
    for side, (gc, gr) in groups.items():
        topic = f"/{side}/{stem}"
        got = msgs[topic]
        assert len(got) == len(gr), topic
        for (log_time, pub, m), row in zip(got, gr, strict=True):
            assert list(m) == gc
            want = {c: cell(c, s) for c, s in zip(gc, row, strict=True)}
            assert m == want, topic            # exact: floats compared with ==, NaN as null
            assert log_time == pub == round(float(row[gc.index(tcol)]) * 1e9)
        topics.append(topic)
    return topics


def check_channels_in_time_order(path):
    with open(path, "rb") as fh:
        times = [m.log_time for _, _, m in mcap_reader.make_reader(fh).iter_messages(log_time_order=False)]
    assert times == sorted(times)          # written on one time line


TCOL = {"servo": "t", "events": "t", "ve": "t", "packets": "t_send", "packets_sent": "t_send",
        "packets_received": "t_arrival"}


@pytest.mark.parametrize("scenario, sets", [
    ("haptic-contact", ["duration=1.0"]),
    ("contact", ["duration=1.0", "network.loss=0.3"]),
])
def test_simulated_run_exported_exactly(tmp_path, scenario, sets):
    run = tmp_path / "run"
    assert run_cli("run", scenario, "--out", run, "--no-plot", *sum((["--set", s] for s in sets), [])) == 0
    out = tmp_path / "run.mcap"
    assert run_cli("export", run, "--format", "mcap", "--out", out) == 0
    msgs, meta, att, chans = read_mcap(out)
    checked = []
    for p in sorted(run.glob("*.csv")):
        checked += check_table(msgs, p, TCOL[p.stem])
    assert sorted(checked) == sorted(msgs)           # no channel the CSVs do not hold
    assert ("/slave/ve" in msgs) == (scenario == "haptic-contact")
    for topic, (enc, menc, schema) in chans.items():
        assert (enc, menc) == ("jsonschema", "json")
        foxglove_reads(schema)
        for _, _, m in msgs[topic]:       # null only where a float was not finite
            assert all(schema["properties"][k]["type"] == "number" for k, v in m.items() if v is None)
        if jsonschema is not None:        # every message is an instance of its channel's schema
            for _, _, m in msgs[topic][:200]:
                if None not in m.values():
                    jsonschema.validate(m, schema)
    summ = json.loads((run / "summary.json").read_text())
    assert meta["config"] == flatten(summ["config"]) and meta["metrics"] == flatten(summ["metrics"])
    assert json.loads(meta["config"]["master.K"]) == summ["config"]["master"]["K"]
    assert json.loads(meta["run"]["scenario"]) == scenario
    assert att["summary.json"] == (run / "summary.json").read_bytes()
    if scenario == "contact":        # lost packets: t_arrival NaN in the CSV, null in the message
        assert any(m["t_arrival"] is None and m["arrivals"] == 0 for _, _, m in msgs["/master/packets"])
    check_channels_in_time_order(out)


def _side_dir(out, side):
    """A real-time side's directory: ``Side.write`` after 0.3 s on a fake clock; the slave with a
    genuine peer's packets arriving (so its packets_received.csv has rows; the master's peer
    answers its handshake but sends nothing)."""
    cfg = cfg_of()
    fc = FakeClock()
    s, peer, net = make_side(cfg, side, fc)
    for q in range(40 if side == 2 else 0):
        net.deliver(T0 + 0.005 * q + 0.02, peer.seal(T0 + 0.005 * q, (-0.05,), 1e-6))
    with s:
        s.run(duration=0.3)
        s.write(out, s.metrics(0.3))


def test_realtime_teleop_layout_exported_exactly(tmp_path):
    run = tmp_path / "teleop"
    for side, name in ((1, "master"), (2, "slave")):
        _side_dir(run / name, side)
    pair = {"scenario": "teleop-demo", "layout": "per-side", "config": {"duration": 0.3}, "metrics": {"x": 1.0}}
    (run / "summary.json").write_text(json.dumps(pair))
    res = export_mcap(run)
    assert res["path"] == str(run / "run.mcap")
    msgs, meta, att, _ = read_mcap(run / "run.mcap")
    checked = []
    for name in ("master", "slave"):
        for p in sorted((run / name).glob("*.csv")):
            checked += check_table(msgs, p, TCOL[p.stem], prefix_side=name)
        summ = json.loads((run / name / "summary.json").read_text())
        assert meta[f"{name}/config"] == flatten(summ["config"])
        assert att[f"{name}/summary.json"] == (run / name / "summary.json").read_bytes()
        assert bool(msgs[f"/{name}/packets_received"]) == (name == "slave")
        # the host clock's times, as the side wrote them (no offset)
        assert msgs[f"/{name}/servo"][0][2]["t"] > T0 - 1
    assert sorted(checked) == sorted(msgs)
    assert meta["metrics"] == {"x": "1.0"} and json.loads(meta["run"]["layout"]) == "per-side"
    sessions = {m["session"] for _, _, m in msgs["/slave/packets_received"]}
    assert all(isinstance(x, str) and len(x) == 16 for x in sessions)
    check_channels_in_time_order(run / "run.mcap")


def test_export_refuses_what_is_not_a_run_directory(tmp_path, capsys):
    assert run_cli("export", tmp_path / "nothing") == 2
    assert "no such run directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert run_cli("export", tmp_path / "empty") == 2
    assert "no summary.json" in capsys.readouterr().err
    assert run_cli("export", tmp_path / "empty", "--format", "bag") == 2
    assert "--format: must be one of mcap" in capsys.readouterr().err
    assert not list(tmp_path.glob("**/*.mcap*"))


def test_without_the_extra_one_line_naming_it(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text("{}")
    monkeypatch.setitem(__import__("sys").modules, "mcap.writer", None)     # import fails
    assert run_cli("export", run) == 2
    err = capsys.readouterr().err.strip()
    assert err == "pspm: error: pspm export --format mcap needs the 'mcap' extra: pip install 'pspm[mcap]'"


def test_a_methods_own_log_exported_exactly(tmp_path):
    """``pspm compare``'s run directory of a method with its own log (tdpa.csv: per side)."""
    out = tmp_path / "cmp"
    assert run_cli("compare", "track", "--methods", "tdpa", "--set", "duration=1.0", "--no-plot", "--repeat", "1",
                   "--out", out) == 0
    run = out / "tdpa"
    res = export_mcap(run, tmp_path / "tdpa.mcap")
    msgs, meta, _, _ = read_mcap(tmp_path / "tdpa.mcap")
    checked = []
    for p in sorted(run.glob("*.csv")):
        checked += check_table(msgs, p, TCOL.get(p.stem, "t"))
    assert sorted(checked) == sorted(msgs) == sorted(res["channels"])
    assert {"/master/tdpa", "/slave/tdpa"} <= set(msgs) and json.loads(meta["run"]["method"]) == "tdpa"
