"""Config validation and the CLI contract: bad input is one line ``pspm: error: ...`` naming the
key, exit code 2, nothing written; ``pspm list``; the run directory's files and columns."""
import json

import numpy as np
import pytest
from conftest import PSPM_SCENARIOS, read_csv, run_cli, run_scenario_cli

from pspm.scenarios import ConfigError, resolve, scenario_names

# (scenario, --set items, text the message must contain: the key, or what was wrong)
BAD = [
    ("nosuch-scenario", [], "nosuch-scenario"),
    ("contact", ["master.foo=1"], "master.foo"),
    ("contact", ["foo=1"], "foo"),
    ("contact", ['duration="abc"'], "duration"),
    ("contact", ["duration=abc"], "duration"),            # bare word: taken as a string
    ("contact", ["duration=-1"], "duration"),
    ("contact", ["pspm.iir=3"], "pspm.iir"),
    ("contact", ["master.K=-1"], "master.K"),
    ("contact", ["slave.B=0"], "slave.B"),
    ("contact", ["master.E0=1.0"], "master.E0"),
    ("contact", ["network.loss=1.5"], "network.loss"),
    ("contact", ["network.delay.max=0.01"], "network.delay.max"),      # < delay.min
    ("contact", ['network.delay.kind="gauss"'], "network.delay.kind"),
    ("contact", ['network.delay.kind="trace"'], "network.delay.file"),  # trace needs a file
    ("contact", ["network.period=0.0055"], "network.period"),         # not a multiple of 1 ms
    ("contact", ['pspm.dmin="exact"'], "pspm.dmin"),
    ("contact", ["seed=-3"], "seed"),
    ("contact", ['pspm.sampling="exact"'], "pspm.sampling"),
    ("contact", ["master.encoder=-1e-5"], "master.encoder"),
    ("contact-3dof", ["slave.encoder=[1e-5, 2e-5]"], "slave.encoder"),   # dof 3, two values
    ("contact", ["master.velocity_cutoff=0"], "master.velocity_cutoff"),
    ("haptic-push", ["pspm.iir=true"], "pspm.iir"),              # the VE sends one packet per update
    ("haptic-push", ["slave.encoder=5e-5"], "slave.encoder"),    # the VE proxy has no encoder
    ("teleop-demo", ["runtime.power_cap=0"], "runtime.power_cap"),
    ("teleop-demo", ["runtime.power_cap=nan"], "runtime.power_cap"),
    ("teleop-demo", ["runtime.event_cap=-1"], "runtime.event_cap"),
    ("teleop-demo", ["runtime.cap_violations=0"], "runtime.cap_violations"),
    ("teleop-demo", ["runtime.cap_violations=1.5"], "runtime.cap_violations"),
    ("teleop-demo", ["runtime.x_limit=0"], "runtime.x_limit"),
    ("contact", ["master.foo"], "master.foo"),            # malformed --set: no '='
    ("contact", ["master.K=[1.0, 2.0]"], "master.K"),     # dof 1, two values
    ("contact-3dof", ["slave.B=[1.0, 2.0]"], "slave.B"),  # dof 3, two values
    ("arm-2link", ["master.link_mass=[1.0]"], "master.link_mass"),
    ("arm-2link", ["master.mass=1.0"], "master.mass"),    # not used by an arm
    ("contact", [("operator.phases", [{"until": 1.0, "kind": "fly"}])], "operator.phases[0].kind"),
    ("contact", [("operator.phases", [{"until": 1.0, "kind": "move"}])], "operator.phases[0]"),
    # the human-like operator: minimum-jerk reaches need a target, a tremor is sub-millimetre
    ("contact", [("operator.phases", [{"until": 1.0, "kind": "minjerk"}])], "operator.phases[0]"),
    ("contact", [("operator.phases", [{"until": 1.0, "kind": "hold"}, {"until": 2.0, "kind": "minjerk",
                                                                      "target": 0.0, "amp": 2e-3}])],
     "operator.phases[1].amp"),
    ("contact", [("operator.phases", [{"until": 1.0, "kind": "hold", "amp": 1e-4, "freq": 80.0}])],
     "operator.phases[0].freq"),
    ("contact", ["operator.tremor.amp=2e-3"], "operator.tremor.amp"),
    ("contact", ["operator.tremor.amp=-1e-4"], "operator.tremor.amp"),
    ("contact", ["operator.tremor.freq_min=0"], "operator.tremor.freq_min"),
    ("contact", ["operator.tremor.freq_max=100"], "operator.tremor.freq_max"),
    ("contact", ["operator.tremor.freq_max=6.0"], "operator.tremor.freq_max"),      # < freq_min (8 Hz)
    ("contact", ['operator.tremor.amp="big"'], "operator.tremor.amp"),
    ("contact", ["operator.tremor.band=[8, 12]"], "operator.tremor.band"),
]
CLI_BAD = [b for b in BAD if all(isinstance(s, str) for s in b[1])]


def _id(b):
    return f"{b[0]}:{'|'.join(map(str, b[1]))}"


@pytest.mark.parametrize("bad", BAD, ids=_id)
def test_resolve_raises_config_error_naming_the_key(bad):
    name, sets, key = bad
    with pytest.raises(ConfigError) as err:
        resolve(name, sets)
    msg = str(err.value)
    assert key in msg
    assert "\n" not in msg


def check_cli_error(capsys, rc, out, key):
    cap = capsys.readouterr()
    assert rc == 2
    lines = cap.err.splitlines()
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("pspm: error: ")
    assert key in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("bad", CLI_BAD, ids=_id)
def test_cli_bad_config(bad, tmp_path, capsys):
    name, sets, key = bad
    out = tmp_path / "run"
    rc = run_scenario_cli(name, out, *sets)
    check_cli_error(capsys, rc, out, key)


def test_cli_bad_seed_option(tmp_path, capsys):
    out = tmp_path / "run"
    check_cli_error(capsys, run_scenario_cli("contact", out, seed=-1), out, "seed")


def test_table_override_sets_its_keys():
    """--set with a TOML table sets each of its keys (same as setting them one by one)."""
    from pspm.scenarios import resolve

    a = resolve("contact", ['network.delay={kind="constant", min=0.2, max=0.2}'])
    b = resolve("contact", ['network.delay.kind="constant"', "network.delay.min=0.2", "network.delay.max=0.2"])
    assert a == b and a["network"]["delay"]["kind"] == "constant" and a["network"]["period"] == 0.005


def test_cli_table_override_unknown_subkey_is_a_config_error(tmp_path, capsys):
    out = tmp_path / "run"
    rc = run_scenario_cli("contact", out, 'network.delay={kind="constant", mean=0.2}')
    check_cli_error(capsys, rc, out, "network.delay.mean")


@pytest.mark.parametrize("content", [
    pytest.param("abc\n", id="not-a-number"),
    pytest.param("0.1\n-0.2\n", id="negative"),
    pytest.param("0.1, 0.2, 0.3\n", id="three-columns"),
    pytest.param("# nothing\n", id="empty"),
])
def test_cli_malformed_trace_is_a_config_error(content, tmp_path, capsys):
    trace = tmp_path / "trace.csv"
    trace.write_text(content)
    out = tmp_path / "run"
    rc = run_scenario_cli("contact", out, "duration=1.0", 'network.delay.kind="trace"',
                          f'network.delay.file="{trace}"')
    check_cli_error(capsys, rc, out, "network.delay.file")


def test_cli_missing_trace_file(tmp_path, capsys):
    out = tmp_path / "run"
    rc = run_scenario_cli("contact", out, 'network.delay.kind="trace"',
                          f'network.delay.file="{tmp_path / "nope.csv"}"')
    check_cli_error(capsys, rc, out, "network.delay.file")


def test_cli_list(capsys):
    assert run_cli("list") == 0
    out = capsys.readouterr().out
    names = scenario_names()
    assert set(PSPM_SCENARIOS) | {"stabilize-off"} <= set(names)
    listed = [line.split()[0] for line in out.splitlines() if line.strip()]
    assert listed == names


def test_resolve_overrides_and_seed():
    cfg = resolve("contact", ["network.delay.max=1.5", "master.K=120", "pspm.iir=true"], seed=9)
    assert cfg["network"]["delay"]["max"] == 1.5
    assert cfg["master"]["K"] == 120.0 and isinstance(cfg["master"]["K"], float)
    assert cfg["pspm"]["iir"] is True
    assert cfg["seed"] == 9
    assert resolve("contact")["seed"] == 1
    assert resolve("contact-3dof", ["master.K=[1, 2, 3]"])["master"]["K"] == [1.0, 2.0, 3.0]


REQUIRED = ["dof", "duration", "servo_rate", "seed", "pspm.enabled", "pspm.iir", "network.period",
            "network.delay.kind", "network.delay.min", "network.delay.max", "network.loss", "network.duplicate"]
SIDE_KEYS = ["K", "B", "E0", "Ebar"]


def _get(cfg, key):
    for k in key.split("."):
        assert isinstance(cfg, dict) and k in cfg, key
        cfg = cfg[k]
    return cfg


def _contract_columns(dof):
    ax = (lambda b: [b]) if dof == 1 else (lambda b: [f"{b}_{j}" for j in range(dof)])
    servo = ["t"]
    for s in (1, 2):
        for c in ("x", "v", "f", "tau", "y", "ybar"):
            servo += ax(f"{c}{s}")
        servo += [f"E{s}", f"ke{s}", f"W{s}"]
    events = ["side", "k", "t", "E_prev", "dEy", "Dmin_prev", "dP", "E", "dEx", "dEd"]
    for c in ("x", "y", "ybar_prev", "ybar"):
        events += ax(c)
    return servo, events


@pytest.mark.parametrize("name,dof,point", [("contact", 1, True), ("contact-3dof", 3, True), ("arm-2link", 2, False)])
def test_run_directory_contract(name, dof, point, tmp_path, capsys):
    out = tmp_path / "run"
    assert run_scenario_cli(name, out, "duration=2.0") == 0
    capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())
    assert {"scenario", "config", "metrics"} <= set(summary)
    assert summary["scenario"] == name
    cfg = summary["config"]
    for key in REQUIRED:
        _get(cfg, key)
    assert cfg["dof"] == dof and cfg["duration"] == 2.0
    for side in ("master", "slave"):
        for k in SIDE_KEYS:
            _get(cfg, f"{side}.{k}")
        assert ("mass" in cfg[side]) == point
    servo_cols, event_cols = _contract_columns(dof)
    h, data = read_csv(out / "servo.csv")
    assert h == servo_cols
    assert data.shape == (2001, len(servo_cols))
    h, ev = read_csv(out / "events.csv")
    assert h[:len(event_cols)] == event_cols             # extra diagnostic columns may follow
    assert ev.shape[1] == len(h)
    assert set(ev[:, 0]) <= {1.0, 2.0}
    dEx = ev[:, h.index("dEx")]
    hp, pk = read_csv(out / "packets.csv")
    assert hp == ["side", "seq", "t_send", "dE", "arrivals", "t_arrival"]
    n_sent = int(np.floor(2.0 / cfg["network"]["period"] - 1e-9)) + 1     # sent at 0, T, ..., < duration
    assert pk.shape == (2 * n_sent, 6)
    for s in (1, 2):
        mine = pk[pk[:, 0] == s]
        assert np.array_equal(mine[:, 1], np.arange(n_sent))
        assert np.allclose(mine[:, 2], mine[:, 1] * cfg["network"]["period"], rtol=0, atol=1e-12)
        # the packets carry what the side's events queued, less what waits for the next send
        queued = dEx[ev[:, 0] == s].sum()
        assert mine[:, 3].sum() <= queued + 1e-15
        assert np.all(mine[:, 4] >= 1)             # no loss configured: every packet arrives
        assert np.all(mine[:, 5] >= mine[:, 2] + cfg["network"]["delay"]["min"] - 1e-12)
    assert not (out / "figure.png").exists()              # --no-plot
    m = summary["metrics"]
    assert {"passivity_margin", "network", "events1", "events2"} <= set(m)
    assert (m["events1"], m["events2"]) == (int((ev[:, 0] == 1).sum()), int((ev[:, 0] == 2).sum()))


def test_config_round_trips_through_summary(tmp_path, capsys):
    """The config in summary.json is the resolved config: re-resolving its values gives it back."""
    out = tmp_path / "run"
    assert run_scenario_cli("takeoff", out, "duration=1.5", "network.loss=0.25", seed=5) == 0
    capsys.readouterr()
    cfg = json.loads((out / "summary.json").read_text())["config"]
    assert cfg == json.loads(json.dumps(resolve("takeoff", ["duration=1.5", "network.loss=0.25"], seed=5)))
