"""A run directory as one MCAP file (``pspm export RUN_DIR --format mcap [--out FILE]``).

Reads a run directory as the run contract writes it, and nothing else: ``pspm run``'s
(summary.json, servo.csv, events.csv or a method's own log, packets.csv, ve.csv in haptic mode),
a real-time side's (``pspm side``: its summary.json, servo.csv, events.csv, packets_sent.csv,
packets_received.csv, ve.csv of a MuJoCo VE) or a ``pspm teleop`` directory (the pair's
summary.json and packets.csv, and the sides' directories ``master/`` and ``slave/``).

What the file holds
-------------------
- One channel per side and table, ``/{side}/{table}`` (``side`` ``master`` or ``slave``):
  ``/master/servo`` (t and the side-1 columns of servo.csv: ``x1, v1, f1, tau1, y1, ybar1, E1, ke1,
  W1``, per axis ``x1_0, ...`` with n DOF), ``/slave/servo``, ``/master/events`` (the rows of
  events.csv with ``side`` 1), ``/master/packets`` (packets.csv, by sender), ``/slave/ve`` (ve.csv:
  the VE is side 2), ``/master/packets_sent``, ``/master/packets_received`` (a real-time side's
  logs), and any other table of the directory with a time column (``tdpa.csv``, ``wave.csv``,
  ``tank.csv`` of ``pspm compare``'s methods) the same way.  One message per CSV row, its fields
  the CSV's columns by their names, unchanged.
- One time base: a message's log and publish time is its row's time (``t``; ``t_send`` for a
  packet sent, ``t_arrival`` for a copy received) in integer nanoseconds, rounded; the exact time
  is the message's own field.  A simulated run starts at 0; the real-time runtime's times are the
  host's monotonic clock, which the two sides of ``pspm teleop`` share.
- Metadata records (name -> {key: value} of strings, Foxglove's "Metadata" list): ``run``
  (scenario, method, side, the directory), ``config`` (the resolved config, one dotted key per
  leaf, values as JSON) and ``metrics`` likewise; for a ``pspm teleop`` directory also
  ``master/config``, ``master/metrics``, ``slave/...``.  Every summary.json is also attached
  byte for byte (attachment ``summary.json``, ``master/summary.json``, ...).

Why JSON messages with JSON Schema
----------------------------------
The messages are JSON objects (``message_encoding = "json"``) described by JSON Schemas
(``schema encoding = "jsonschema"``), one of the encodings Foxglove reads natively, and neither
ROS 2 messages (``mcap-ros2-support``) nor Foxglove's protobuf schemas:

- the fields keep the run contract's names (``E1``, ``Dmin_prev``, ``ybar1_0``), which the
  README, the paper's symbols and the CSVs use; ROS 2 forbids upper case in field names, and no
  standard ROS 2 or Foxglove message is a row of named scalars (``sensor_msgs/JointState`` fits
  x, v, f and nothing else: not ȳ, E, the events or the packets);
- the plot, raw-message, table and state-transition panels read any numeric (or string) field
  of a JSON message, so ``/master/servo.E1`` or ``/slave/events.ybar2`` plots as it is, without
  a message package or a custom layout;
- Python's ``json`` writes a float as its shortest round-trip repr, so a value read back is
  exactly the float the CSV says (the test checks every sample).  The one cost: JSON has no NaN
  or infinity, so a non-finite value (``t_arrival`` of a lost packet) is written ``null``; its
  field's schema still says ``"number"``, since Foxglove's JSON Schema reader takes one type per
  field (``["number", "null"]`` is refused there).
  Chunks are zstd-compressed, which takes most of JSON's size back.

Needs the ``mcap`` extra (``pip install 'pspm[mcap]'``): the ``mcap`` library, imported lazily.
"""
from __future__ import annotations

import csv
import heapq
import json
import math
import re
from pathlib import Path

from pspm.extras import MissingExtra
from pspm.scenarios.config import ConfigError

__all__ = ["DependencyNotInstalled", "export_mcap", "read_table", "row_time_column", "channels_of"]

EXTRA_MESSAGE = "pspm export --format mcap needs the 'mcap' extra: pip install 'pspm[mcap]'"
SIDES = {1: "master", 2: "slave"}
#: columns the run contract writes as integers (``%d``); ``session`` is a hex string
INT_COLS = frozenset(("side", "k", "seq", "arrivals", "events", "n"))
STR_COLS = frozenset(("session",))
#: each table's time column (the first of these it has)
TIME_COLS = ("t", "t_send", "t_arrival")
#: tables that belong to one side whatever their columns (the VE is side 2)
TABLE_SIDE = {"ve": 2}
_SIDE_COL = re.compile(r"^[A-Za-z]+?([12])(_\d+)?$")


class DependencyNotInstalled(MissingExtra):
    """The ``mcap`` extra is not installed (``pspm.extras.MissingExtra``: one line, exit 2 from the
    command line)."""

    extra = "mcap"


def _mcap():
    try:
        from mcap.reader import make_reader
        from mcap.writer import CompressionType, Writer
    except ImportError as exc:
        raise DependencyNotInstalled(EXTRA_MESSAGE) from exc
    return Writer, CompressionType, make_reader


def value(col, text):
    """A CSV cell as the value the message holds: str for ``session``, int for the contract's
    integer columns, else float (``nan`` and ``inf`` included)."""
    if col in STR_COLS:
        return text
    if col in INT_COLS:
        return int(text)
    return float(text)


def read_table(path):
    """A CSV of a run directory -> (columns, list of rows of values, see ``value``)."""
    with open(path, newline="") as fh:
        r = csv.reader(fh)
        try:
            cols = next(r)
        except StopIteration:
            return [], []
        return cols, [[value(c, s) for c, s in zip(cols, row, strict=True)] for row in r if row]


def row_time_column(cols):
    """The time column of a table (None: a table without time is not exported)."""
    return next((c for c in TIME_COLS if c in cols), None)


def _column_side(col):
    m = _SIDE_COL.match(col)
    return int(m.group(1)) if m else None


def channels_of(stem, cols, rows, side=None):
    """Split one table into channels: [(topic, columns, rows)].

    ``side`` is given for a per-side directory (all its rows are that side's); otherwise a table
    with a ``side`` column is split by it, one whose columns end in a side digit (``x1``, ``E2``,
    ``x1_0``) into each side's columns (the time column with both), ``ve`` goes to side 2.
    """
    tcol = row_time_column(cols)
    if side is None and stem in TABLE_SIDE:
        side = TABLE_SIDE[stem]
    if side is not None:
        return [(f"/{SIDES[side]}/{stem}", cols, rows)]
    if "side" in cols:
        j = cols.index("side")
        return [(f"/{SIDES[s]}/{stem}", cols, [r for r in rows if r[j] == s]) for s in (1, 2)
                if any(r[j] == s for r in rows)]
    per = {s: [c for c in cols if _column_side(c) == s] for s in (1, 2)}
    if not (per[1] or per[2]):
        return [(f"/{stem}", cols, rows)]
    shared = [c for c in cols if _column_side(c) is None]     # t (and any column of no side)
    out = []
    for s in (1, 2):
        if per[s]:
            keep = [cols.index(c) for c in cols if c in shared or _column_side(c) == s]
            out.append((f"/{SIDES[s]}/{stem}", [cols[j] for j in keep], [[r[j] for j in keep] for r in rows]))
    assert tcol is None or all(tcol in c for _, c, _ in out)
    return out


def _schema(name, cols):
    # one type per field: Foxglove's JSON Schema reader takes "boolean", "string", "number",
    # "integer", "object" or "array" and refuses a list of types (so no ["number", "null"],
    # though a non-finite float is null in the message)
    props = {c: ({"type": "string"} if c in STR_COLS else
                 {"type": "integer"} if c in INT_COLS else
                 {"type": "number", "description": "null where the CSV has nan or inf"}) for c in cols}
    return {"title": name, "type": "object", "properties": props, "required": list(cols)}


def _jsonable(v):
    return v if not isinstance(v, float) or math.isfinite(v) else None


def time_ns(t):
    """A row's time [s] as the message's log time [ns] (rounded; must be finite and >= 0)."""
    if not (math.isfinite(t) and t >= 0.0):
        raise ConfigError(f"a row's time must be finite and >= 0 s for MCAP, got {t!r}")
    return round(t * 1e9)


def flatten(obj, prefix=""):
    """Nested dicts -> {dotted key: JSON text of the leaf}."""
    out = {}
    if isinstance(obj, dict) and obj:
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    else:
        out[prefix] = json.dumps(obj)
    return out


def _side_dirs(run):
    """[(side or None, directory, metadata prefix)] of a run directory."""
    subs = [(s, run / name) for s, name in SIDES.items() if (run / name / "summary.json").is_file()]
    if subs:        # pspm teleop: the pair here, each side in its own directory
        return [(None, run, "")] + [(s, d, f"{SIDES[s]}/") for s, d in subs]
    summ = _load_summary(run)
    side = summ.get("side")
    if side is not None:       # pspm side: one side's directory
        side = {"master": 1, "slave": 2}.get(side, side)
    return [(side, run, "")]


def _load_summary(d):
    p = d / "summary.json"
    if not p.is_file():
        raise ConfigError(f"{d}: not a run directory (no summary.json)")
    try:
        return json.loads(p.read_text())
    except ValueError as exc:
        raise ConfigError(f"{p}: not JSON ({exc})") from exc


def collect(run):
    """A run directory -> (channels [(topic, cols, rows, time column)], metadata {name: {k: v}},
    attachments [(name, bytes)])."""
    run = Path(run)
    if not run.is_dir():
        raise ConfigError(f"{run}: no such run directory")
    chans, meta, att = [], {}, []
    for side, d, prefix in _side_dirs(run):
        summ = _load_summary(d)
        att.append((f"{prefix}summary.json", (d / "summary.json").read_bytes()))
        head = {k: json.dumps(v) for k, v in summ.items() if k not in ("config", "metrics")}
        meta[f"{prefix}run"] = {**head, "directory": str(d)}
        for key in ("config", "metrics"):
            if isinstance(summ.get(key), dict):
                meta[f"{prefix}{key}"] = flatten(summ[key])
        for p in sorted(d.glob("*.csv")):
            cols, rows = read_table(p)
            tcol = row_time_column(cols)
            if tcol is None:
                continue
            for topic, c, r in channels_of(p.stem, cols, rows, side=side):
                chans.append((topic, c, r, tcol))
    topics = [c[0] for c in chans]
    dup = {t for t in topics if topics.count(t) > 1}
    if dup:
        raise ConfigError(f"{run}: two tables give the channel {sorted(dup)[0]}")
    return chans, meta, att


def _stream(i, cid, cols, rows, j):
    # (log time, channel order, row order) sorts the merge: one time line over all channels
    return ((time_ns(r[j]), i, n, cid, cols, r) for n, r in enumerate(rows))


def export_mcap(run, out=None):
    """Write the run directory ``run`` as one MCAP file.

    Parameters
    ----------
    run : path
        A run directory (``pspm run``, ``pspm side``, ``pspm teleop``).
    out : path, optional
        The MCAP file (default ``RUN/run.mcap``); written to a temporary name and renamed.

    Returns
    -------
    dict
        ``{"path", "channels": {topic: messages}, "messages", "metadata": [names]}``.
    """
    Writer, CompressionType, _ = _mcap()
    run = Path(run)
    chans, meta, att = collect(run)
    out = Path(out) if out is not None else run / "run.mcap"
    tmp = out.with_name(out.name + ".tmp")
    counts = {}
    with open(tmp, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="pspm")
        streams = []
        for i, (topic, cols, rows, tcol) in enumerate(chans):
            name = "pspm." + topic.strip("/").replace("/", ".")
            sid = w.register_schema(name=name, encoding="jsonschema",
                                    data=json.dumps(_schema(name, cols)).encode())
            cid = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            counts[topic] = len(rows)
            streams.append(_stream(i, cid, cols, rows, cols.index(tcol)))
        for ns, _, n, cid, cols, r in heapq.merge(*streams):
            data = json.dumps(dict(zip(cols, map(_jsonable, r), strict=True)), allow_nan=False)
            w.add_message(channel_id=cid, log_time=ns, publish_time=ns, sequence=n, data=data.encode())
        for name, data in meta.items():
            w.add_metadata(name, data)
        for name, data in att:
            w.add_attachment(create_time=0, log_time=0, name=name, media_type="application/json", data=data)
        w.finish()
    tmp.replace(out)
    return {"path": str(out), "channels": counts, "messages": sum(counts.values()), "metadata": list(meta)}


def cli(a):
    """``pspm export RUN_DIR --format mcap [--out FILE]``."""
    if a.format != "mcap":
        raise ConfigError(f"--format: must be one of mcap, got {a.format!r}")
    res = export_mcap(a.run_dir, a.out)
    print(f"{res['path']}: {res['messages']} messages on {len(res['channels'])} channels "
          f"({', '.join(f'{t} {n}' for t, n in res['channels'].items())}); metadata {', '.join(res['metadata'])}")
    return 0
