"""The coupling methods' textbook behaviour, the identical channel, and ``pspm compare``'s contract.

- TDPA's passivity controller acts only when its observer would go negative, and then lands it
  exactly at zero; with reflection it keeps a reserve no larger than ``tdpa.reserve``.
- Wave variables with wave integrals do not drift under a constant delay (with loss): the
  reconstruction never needs its energy limit, reaches every target integral, and at rest both
  integrals agree and so do the positions.
- The tank never gives its robot more energy than it holds, tick by tick (recomputed from the
  servo log), and never credits more than was sent.
- Every method of a seed sees the same channel: identical ``t_send, arrivals, t_arrival`` in
  ``packets.csv``; PSPM's run through ``pspm compare`` is ``pspm run``'s, plus "method" and the
  ledger columns.
- Bad input is one line, exit 2, nothing written.
"""
import json

import numpy as np
import pytest
from conftest import read_csv, run_cli
from energy_checks import (
    applied_force,
    credited_beyond_sent,
    method_closed_loop_excess,
    method_tolerance,
    storage_excess,
)

from pspm.comparison import resolve_methods
from pspm.scenarios import ConfigError
from pspm.sim import simulate


def sim(scenario, method, *overrides):
    return simulate(resolve_methods(scenario, (method,), list(overrides))[method], method)


# -- TDPA ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tdpa_stabilize():
    return sim("stabilize", "tdpa", "duration=12.0")


def test_tdpa_controller_acts_only_when_its_observer_would_go_negative(tdpa_stabilize):
    res = tdpa_stabilize
    ev = res.method_log["table"]
    acted = ev["lam"] < 1.0
    assert acted.sum() > 20 and (~acted).sum() > 20          # it acts, and not always
    short = ev["dP_desired"] > ev["available"]
    assert np.array_equal(acted, short)                      # acts exactly when the jump would overdraw
    scale = 1e-12 + 1e-9 * np.abs(ev["dP_desired"])
    # when it acts, the jump it applies takes exactly what was available: the observer lands at 0
    assert np.all(np.abs(ev["dP"][acted] - ev["available"][acted]) <= scale[acted])
    # when it does not, the whole jump is applied
    assert np.all(ev["dP"][~acted] == ev["dP_desired"][~acted])
    assert np.all(res.servo["E"] >= -method_tolerance(res))   # the observer never negative
    assert res.method_log["totals"]["withheld"].sum() > 0


def test_tdpa_observer_is_the_transmitted_energy():
    """Without an initial energy, what a side can ever spend on jumps is what the other side's
    port put into the channel: sum of dP > 0 <= the other side's transmitted E_in."""
    res = sim("stabilize", "tdpa", "duration=8.0", "master.E0=0.0", "slave.E0=0.0")
    ev, tot = res.method_log["table"], res.method_log["totals"]
    for s in (1, 2):
        mine = ev["side"] == s
        spent = ev["dP"][mine & (ev["dP"] > 0)].sum()
        assert spent > 1e-4
        assert spent <= tot["E_in"][2 - s] * (1 + 1e-12) + 1e-15
        assert spent == pytest.approx(tot["E_out"][s - 1], rel=1e-12)


def test_tdpa_reflection_reserve_bounded_and_passive():
    res = sim("stabilize", "tdpa", "duration=8.0", "tdpa.reflection=true", "tdpa.reserve=0.005")
    K = np.array([res.config["master"]["K"], res.config["slave"]["K"]])
    spring = 0.5 * K[:, None] * (res.servo["xr"][:, :, 0] - res.servo["ybar"][:, :, 0]) ** 2
    reserve_plus_credit = res.servo["S"] - spring
    assert np.all(reserve_plus_credit >= -method_tolerance(res))
    for s in (0, 1):
        assert storage_excess(res, s) <= method_tolerance(res)
    assert credited_beyond_sent(res) <= method_tolerance(res)


# -- wave variables ------------------------------------------------------------------------------
@pytest.mark.parametrize("loss", [0.0, 0.4])
def test_wave_integrals_do_not_drift_under_constant_delay(loss):
    """Under a constant delay every packet's integral is reconstructed within the send-time gap it
    covers: without loss the reconstruction finishes each packet before the next arrives (what is
    left never exceeds the latest packet's increment); with loss it lags by a few gaps and catches
    up; it never needs its energy limit, and at rest nothing is left and the positions agree."""
    res = sim("track", "wave", 'network.delay={kind="constant", min=0.25, max=0.25}', f"network.loss={loss}",
              "seed=3", "duration=50.0")
    log, tot = res.method_log["table"], res.method_log["totals"]
    assert np.all(tot["withheld"] == 0.0)                    # the energy limit never cut the reconstruction
    k = np.sqrt(res.config["wave"]["b"] / 2.0)               # U = (b y + p) / sqrt(2 b): in metres, U / k
    rest = res.t >= 48.0                                     # released at 21 s
    for s in (1, 2):
        U, V = log[f"U{s}"], log[f"V{s}"]                    # the target integral received, the reconstructed
        err = np.abs(U - V)
        if loss == 0.0:
            inc = np.zeros_like(U)
            ch = np.flatnonzero(np.diff(U) != 0) + 1
            inc[ch] = np.abs(U[ch] - U[ch - 1])
            latest = inc[np.maximum.accumulate(np.where(inc > 0, np.arange(len(U)), 0))]
            assert np.all(err <= latest * (1 + 1e-9) + 1e-15)
        assert err.max() / k < 0.1                           # bounded while moving (a few gaps' worth) ...
        assert err[rest].max() / k < 1e-4                    # ... and nothing left at rest [m]
    x = res.servo["x"][:, -1, 0]
    assert abs(x[0] - x[1]) < 1e-5                           # both integrals agree: the positions coordinate


def test_wave_channel_energy_never_exceeds_what_was_sent():
    res = sim("stabilize", "wave", "duration=10.0", "network.loss=0.3", "network.duplicate=0.3")
    sv, tot = res.servo, res.method_log["totals"]
    # every side credits at most the other side's cumulative wave energy, and no more over time
    assert tot["wave_energy_credited"][0] <= tot["wave_energy_sent"][1] + 1e-15
    assert tot["wave_energy_credited"][1] <= tot["wave_energy_sent"][0] + 1e-15
    assert credited_beyond_sent(res) <= method_tolerance(res)
    assert np.all(sv["E"] >= -method_tolerance(res))


def test_wave_budget_capacity_caps_the_budget_and_stays_passive():
    """Without a capacity the budget of a shaken, lossy stabilize run grows far beyond its start;
    with ``wave.C_max`` it never exceeds the capacity (or its start, E0), what arrives beyond it is
    counted as overflow, and the closed loop still makes no energy."""
    free = sim("stabilize", "wave", "duration=10.0", "network.loss=0.3")
    capped = sim("stabilize", "wave", "duration=10.0", "network.loss=0.3", "wave.C_max=1e-3")
    E0 = max(capped.config["master"]["E0"], capped.config["slave"]["E0"])
    assert free.servo["E"].max() > 10 * max(E0, 1e-3)        # the budget grows when nothing caps it
    assert np.all(free.method_log["totals"]["overflow"] == 0.0)
    tol = method_tolerance(capped)
    assert capped.servo["E"].max() <= max(1e-3, E0) + tol
    assert capped.method_log["totals"]["overflow"].sum() > 0.0
    assert method_closed_loop_excess(capped) <= tol
    assert np.all(capped.servo["S"] >= -tol)


# -- energy tank ---------------------------------------------------------------------------------
@pytest.mark.parametrize("scenario,acts", [("stabilize", True), ("track", False)])
def test_tank_never_gives_more_than_it_holds(scenario, acts):
    res = sim(scenario, "tank", "duration=12.0")
    H = res.servo["S"]
    given = np.zeros_like(H)
    for s in (0, 1):
        x, u = res.servo["x"][s], applied_force(res, s)
        given[s, :-1] = np.maximum((u[:-1] * np.diff(x, axis=0)).sum(axis=1), 0.0)   # over tick j
    tol = method_tolerance(res)
    assert np.all(given <= H + tol), "the tank gave more than it held"
    assert np.all(H >= 0.0) and np.all(H <= res.config["tank"]["H_max"] + tol)
    assert res.accounting[:, 2].max() == 0.0                 # no debt
    assert (res.method_log["totals"]["withheld"].sum() > 0) == acts     # the passivity layer acted (stabilize)
    assert credited_beyond_sent(res) <= tol


# -- the same channel for every method; compare's contract ----------------------------------------
@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "stabilize"
    code = run_cli("compare", "stabilize", "--out", out, "--seed", "5", "--set", "duration=4.0", "--set",
                   "network.loss=0.2", "--set", "network.duplicate=0.3", "--set", "tdpa.reflection=true",
                   "--repeat", "1")
    assert code == 0
    return out


METHODS = ("pspm", "pd", "tdpa", "wave", "tank")


def test_every_method_sees_the_same_channel(compared):
    cols = None
    for m in METHODS:
        h, d = read_csv(compared / m / "packets.csv")
        assert h == ["side", "seq", "t_send", "dE", "arrivals", "t_arrival"]
        keep = d[:, [0, 1, 2, 4, 5]]
        if cols is None:
            cols = keep
            assert (keep[:, 3] == 0).any() and (keep[:, 3] == 2).any()       # losses and copies drawn
        else:
            np.testing.assert_array_equal(keep, cols)
        text = (compared / m / "packets.csv").read_text().splitlines()
        if m == "pspm":
            ref = [(",".join(r.split(",")[:3]), ",".join(r.split(",")[4:])) for r in text]
        else:
            assert [(",".join(r.split(",")[:3]), ",".join(r.split(",")[4:])) for r in text] == ref


def test_compare_run_directories(compared):
    rows = (compared / "compare.csv").read_text().splitlines()
    assert rows[0].split(",")[0] == "method" and [r.split(",")[0] for r in rows[1:]] == list(METHODS)
    assert (compared / "compare.md").read_text().count("\n| ") >= 6
    assert (compared / "compare.png").stat().st_size > 10000
    for m in METHODS:
        d = compared / m
        summ = json.loads((d / "summary.json").read_text())
        assert summ["method"] == m and summ["scenario"] == "stabilize"
        assert ("tdpa" in summ["config"]) == (m == "tdpa") and summ["config"].get("tdpa", {}).get("reflection", True)
        h, data = read_csv(d / "servo.csv")
        for c in ("tau1", "tau2", "W1", "W2", "S1", "S2", "Nin1", "Nout2"):
            assert c in h, (m, c)
        S = data[:, [h.index("S1"), h.index("S2")]]
        assert np.all(S >= -1e-12), m
        own = {"pspm": "events.csv", "pd": "events.csv", "tdpa": "tdpa.csv", "wave": "wave.csv", "tank": "tank.csv"}
        assert (d / own[m]).is_file()
        assert summ["metrics"]["compare"]["method"] == m
        # coordination after each release after the first grasp, in order: |x1 - x2| at its end
        t = data[:, 0]
        dist = np.abs(data[:, h.index("x1")] - data[:, h.index("x2")])
        want, t0 = [], 0.0
        for ph in summ["config"]["operator"]["phases"]:
            if ph["kind"] == "release" and 0.0 < t0 < t[-1]:
                want.append(dist[np.flatnonzero(t <= min(ph["until"], t[-1]))[-1]])
            t0 = ph["until"]
        got = summ["metrics"]["compare"]["coordination_each"]
        assert len(want) >= 1 and got == pytest.approx(want, rel=1e-9, abs=1e-15)
        assert summ["metrics"]["compare"]["coordination"] == max(got)
    head = rows[0].split(",")
    each = [r.split(",")[head.index("coordination_each")] for r in rows[1:]]
    assert all(len(e.split(";")) >= 1 and float(e.split(";")[0]) >= 0 for e in each)


def test_pspm_through_compare_is_pspm_run(compared, tmp_path):
    """The same servo columns and events as ``pspm run`` with the same config (compare adds
    S, Nin, Nout and "method")."""
    assert run_cli("run", "stabilize", "--out", tmp_path / "run", "--no-plot", "--seed", "5", "--set",
                   "duration=4.0", "--set", "network.loss=0.2", "--set", "network.duplicate=0.3") == 0
    h1, d1 = read_csv(tmp_path / "run" / "servo.csv")
    h2, d2 = read_csv(compared / "pspm" / "servo.csv")
    assert h2[:len(h1)] == h1
    np.testing.assert_array_equal(d2[:, :len(h1)], d1)
    assert (tmp_path / "run" / "events.csv").read_text() == (compared / "pspm" / "events.csv").read_text()
    assert (tmp_path / "run" / "packets.csv").read_text() == (compared / "pspm" / "packets.csv").read_text()
    assert "method" not in json.loads((tmp_path / "run" / "summary.json").read_text())


BAD = [
    (["--methods", "pspm,lqr"], "lqr"),
    (["--methods", "pspm,pspm"], "pspm"),
    (["--methods", ","], "--methods"),
    (["--methods", "pspm,wave", "--set", "tdpa.reflection=true"], "tdpa.reflection"),
    (["--methods", "tank", "--set", "tank.share=1.5"], "tank.share"),
    (["--methods", "tank", "--set", "tank.H_min=0.05"], "tank.H_min"),
    (["--methods", "wave", "--set", "wave.b=-1"], "wave.b"),
    (["--methods", "tdpa", "--set", "tdpa.reserve=0"], "tdpa.reserve"),
    (["--methods", "wave", "--set", "wave.impedance=1"], "wave.impedance"),
    (["--methods", "pspm", "--set", "master.K=-1"], "master.K"),
]


def test_reproduce_comparison_section(tmp_path, capsys):
    """``pspm reproduce``'s comparison section: a table per scenario with a row per method (its
    numbers those of the run directories it wrote) and the figure it links to."""
    from pspm.comparison import DEFAULT_METHODS
    from pspm.reproduce import compare_section

    lines = compare_section(tmp_path, names=("stabilize", "track"), overrides=("duration=3.0",))
    capsys.readouterr()
    text = "\n".join(lines)
    assert text.startswith("## The methods compared")
    for name in ("stabilize", "track"):
        assert f"### `{name}`" in text and f"](compare/{name}/compare.png)" in text
        assert (tmp_path / "compare" / name / "compare.png").stat().st_size > 10000
        table = text.split(f"### `{name}`")[1].split("\n\n")[1].splitlines()[2:]
        assert [r.split(" | ")[0].lstrip("| ") for r in table] == list(DEFAULT_METHODS)
        for m, row in zip(DEFAULT_METHODS, table, strict=True):
            summ = json.loads((tmp_path / "compare" / name / m / "summary.json").read_text())
            assert summ["method"] == m and summ["config"]["duration"] == 3.0
            margin = summ["metrics"]["compare"]["passivity_margin"]
            assert row.split(" | ")[1] == f"{1e3 * margin:.3g}"          # mJ, as the run measured it


def test_bench_compare_times_every_method():
    from pspm.bench import bench_compare

    r = bench_compare("stabilize", repeat=1, duration=1.0)
    assert r["scenario"] == "stabilize" and r["simulated_seconds"] == 1.0
    assert list(r["methods"]) == list(METHODS) and all(t > 0 for t in r["methods"].values())
    assert r["core_seconds"] == pytest.approx(sum(r["methods"].values()))


@pytest.mark.parametrize("args,key", BAD, ids=[b[1] for b in BAD])
def test_compare_bad_input_one_line_exit_2_nothing_written(args, key, tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli("compare", "stabilize", "--out", out, *args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pspm: error:") and key in err and "\n" not in err
    assert not out.exists()


def test_compare_refuses_methods_haptic_mode_has_not_and_run_refuses_method_keys(tmp_path, capsys):
    assert run_cli("compare", "haptic-push", "--methods", "pd,tank", "--out", tmp_path / "h") == 2
    assert "mode 'haptic'" in capsys.readouterr().err
    assert not (tmp_path / "h").exists()
    assert run_cli("run", "contact", "--out", tmp_path / "r", "--set", "tank.H_max=1.0") == 2
    assert "tank.H_max" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="haptic"):
        resolve_methods("haptic-push", ("wave",))
    assert resolve_methods("haptic-push", ("tdpa",))["tdpa"]["tdpa"]["kind"] == "rkh"     # tdpa there is RKH's
