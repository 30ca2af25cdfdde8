"""``tdpa.kind = "rkh"`` in haptic mode: Ryu, Kwon & Hannaford's passivity observer and controller
at the device port, both set-positions plain as pd's (``coupling.rkh_haptic``); its storage, its
refusals, ``pspm run --method`` and ``pspm compare`` on a haptic scenario (a MuJoCo VE's:
tests/test_rkh_mujoco.py)."""
import json

import numpy as np
import pytest
from conftest import run_cli

import pspm
from pspm.analysis import compute_metrics
from pspm.analysis.compare import HAPTIC_COLUMNS
from pspm.analysis.metrics import pc_bank, port_energy, prediction_error
from pspm.scenarios import ConfigError, resolve
from pspm.sim import simulate

#: haptic-contact with a stiff coupling (K1 = 1000 N/m) and a slow VE (T_k = 50 ms): pd is stable
#: while the hand holds the device and diverges after it lets go; no saturation (the PC's damper
#: is never clipped)
STIFF = [("master.K", 1000.0), ("master.B", 10.0), ("master.force_limit", 1000.0), ("ve.T_min", 0.05),
         ("ve.T_max", 0.05)]


@pytest.fixture(scope="module")
def runs():
    pd = simulate(resolve("haptic-contact", [*STIFF, ("pspm.enabled", False)], method="pd"), "pd")
    rkh = simulate(resolve("haptic-contact", [*STIFF, ("tdpa.kind", "rkh")], method="tdpa"), "tdpa")
    return pd, rkh


def _applied(res):
    lim = res.config["master"]["force_limit"]
    return np.clip(res.servo["tau"][0], -lim, lim)


def test_pd_is_active_at_the_device_port(runs):
    """The energy that entered the port, -sum u . dx, goes far below 0 for pd: the coupling, network
    and VE behind it give out energy they never took, and the device flies off."""
    pd, _ = runs
    assert port_energy(pd).min() < -1.0                         # J (measured -105 J)
    assert np.abs(pd.servo["x"][0]).max() > 0.3
    assert compute_metrics(pd)["passivity_margin_windowed"] < -1.0


def test_observed_energy_never_negative_and_the_observer_books_the_held_force(runs):
    """E_obs(n) >= 0 at every sample; the PO's samples done are what the held force exchanged with
    the true motion (exact readings: to round-off), so the port's energy of the samples done is
    E_obs of the sample before less the one-sample miss of f v T, and >= -that miss, a bound of
    order |u| a T^2."""
    _, rkh = runs
    tab, sv = rkh.method_log["table"], rkh.servo
    T = 1.0 / rkh.config["servo_rate"]
    eo, pe = tab["E_obs"], port_energy(rkh)
    scale = max(1.0, float(np.abs(pe).max()))
    assert eo.min() >= -1e-15 * scale
    assert np.abs(tab["E_port"] - pe).max() <= 1e-12 * scale
    u = _applied(rkh)[:, 0]
    x, vr, v = sv["x"][0][:, 0], sv["vr"][0][:, 0], sv["v"][0][:, 0]
    miss = u[:-1] * (np.diff(x) - vr[:-1] * T)
    assert np.abs(pe[1:] - (eo[:-1] - miss)).max() <= 1e-12 * scale
    delta = prediction_error(rkh)
    assert pe.min() >= -delta - 1e-12 * scale
    assert 0.0 < delta <= np.max(np.abs(u[:-1]) * np.abs(np.diff(v))) * T     # |dx - v T| <= T |dv| a tick


def test_the_pc_acts_only_to_take_the_deficit_back(runs):
    """The force is (2) on the plain set-position plus the PC's damper -alpha v^; where alpha > 0
    the PC took E_obs exactly back to 0, no more; it acted."""
    _, rkh = runs
    sv, tab = rkh.servo, rkh.method_log["table"]
    al, vr = tab["alpha"], sv["vr"][0][:, 0]
    K, B = rkh.config["master"]["K"], rkh.config["master"]["B"]
    plain = -B * vr - K * (sv["xr"][0][:, 0] - sv["ybar"][0][:, 0])
    assert np.allclose(sv["tau"][0][:, 0] + al * vr, plain, rtol=0, atol=1e-9)
    assert al.min() >= 0.0 and rkh.method_log["totals"]["pc_ticks"][0] == int((al > 0).sum()) > 10
    assert np.abs(tab["E_obs"][al > 0]).max() <= 1e-15 * max(1.0, float(np.abs(tab["E_obs"]).max()))
    assert rkh.method_log["totals"]["withheld"][0] > 0.0


def test_set_positions_are_pds_until_the_pc_first_acts(runs):
    """Both set-positions plain: until the PC's first action the run is pd's, bit for bit, on both
    sides; the proxy's set-position is always a position the device sent."""
    pd, rkh = runs
    al = rkh.method_log["table"]["alpha"]
    j = int(np.argmax(al > 0))
    assert j > 0
    for key in ("x", "v", "ybar"):
        assert np.array_equal(rkh.servo[key][:, :j + 1], pd.servo[key][:, :j + 1]), key
    assert np.array_equal(rkh.servo["tau"][:, :j], pd.servo["tau"][:, :j])      # tick j: the PC's damper
    assert not np.array_equal(rkh.servo["x"][0][j + 1], pd.servo["x"][0][j + 1])
    k = int(np.searchsorted(rkh.ve["t"], rkh.t[j]))
    assert k > 0 and np.array_equal(rkh.ve["x"][:k], pd.ve["x"][:k])
    period = int(round(rkh.config["network"]["period"] * rkh.config["servo_rate"]))
    sent = np.concatenate([rkh.servo["xr"][0][::period, 0], [rkh.config["slave"]["x0"]]])
    assert np.isin(rkh.ve["ybar"][:, 0], sent).all()


def test_rkh_is_passive_at_the_port_and_the_device_bounded(runs):
    """The windowed margin (the device's kinetic energy and what entered its port, the PC's bank
    among it) >= -(tol + the one-sample miss), tol the round-off: the miss is not in the tolerance,
    so a run whose port dipped beyond the round-off is NOT PASSIVE with RKH's prediction as its
    reason; the device never holds more energy than the hand gave it; it stays within 10 cm where
    pd flies 0.3 m or more."""
    pd, rkh = runs
    m = compute_metrics(rkh)
    tol, pred = m["passivity_tolerance"], m["rkh_prediction_error"]
    assert pred == prediction_error(rkh) and 0.0 < pred and tol < pred
    margin = m["passivity_margin_windowed"]
    assert -(tol + pred) <= margin < 0.0                        # the floor is the port's energy dip, not 0
    assert m["passive"] == (margin >= -tol)
    if not m["passive"]:
        assert any(r.startswith("RKH's passivity controller") for r in m["not_passive_reasons"])
    assert m["hybrid_passivity_margin"] >= -tol                 # (8): the hand's work >= -V(0)
    sv = rkh.servo
    assert np.all(sv["ke"][0] <= sv["W"][0] + tol)
    assert np.all(np.isfinite(sv["x"])) and np.abs(sv["x"][0]).max() < 0.1
    assert np.abs(sv["x"][0]).max() < 0.3 * np.abs(pd.servo["x"][0]).max()
    bank = pc_bank(rkh)
    assert bank[-1] > 0.0 and bank.min() >= -tol                # the PC's damper took energy, never gave net


def test_a_pc_that_gives_energy_is_caught(runs):
    """A PC of the wrong sign (the logged force with its damper reversed, -alpha v^ -> +alpha v^):
    the port's energy goes below 0 beyond the tolerance, read NOT passive."""
    import dataclasses

    _, rkh = runs
    al, vr = rkh.method_log["table"]["alpha"], rkh.servo["vr"][0]
    tau = rkh.servo["tau"].copy()
    tau[0] += 2.0 * al[:, None] * vr
    bad = dataclasses.replace(rkh, servo=dict(rkh.servo, tau=tau))
    m = compute_metrics(rkh)
    assert port_energy(bad).min() < -10 * m["passivity_tolerance"]
    assert not compute_metrics(bad)["passive"]


def test_refusals_are_one_line(tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"^tdpa\.kind: mode = 'haptic' runs tdpa as 'rkh' only"):
        resolve("haptic-push", method="tdpa")
    with pytest.raises(ConfigError, match=r"^tdpa\.kind: 'rkh' runs in mode = 'wall' or 'haptic' only"):
        resolve("contact", [("tdpa.kind", "rkh")], method="tdpa")
    with pytest.raises(ConfigError, match=r"^mode: 'haptic' runs with the methods pspm, pd, tdpa"):
        resolve("haptic-push", method="wave")
    out = tmp_path / "haptic-push"
    assert run_cli("run", "haptic-push", "--method", "tdpa", "--out", out, "--no-plot") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(k in err for k in ("tdpa.kind", "'rkh'", "'channel'")), err
    assert not out.exists()
    from pspm.sim.run import measure

    with pytest.raises(ConfigError, match="^method: 'tdpa' in mode 'haptic' runs with logs only"):
        measure(resolve("haptic-push", [("tdpa.kind", "rkh")], method="tdpa"), "tdpa")


def test_pspm_run_method_tdpa_writes_the_ports_log(tmp_path, capsys):
    out = tmp_path / "r"
    assert run_cli("run", "haptic-contact", "--method", "tdpa", "--set", "tdpa.kind=rkh", "--set", "duration=3",
                   "--out", out, "--no-plot") == 0
    text = capsys.readouterr().out
    assert "rkh at the device port" in text and "passive over every window" in text
    head = (out / "tdpa.csv").read_text().splitlines()[0]
    assert head == "t,E_obs,E_port,alpha"
    doc = json.loads((out / "summary.json").read_text())
    assert doc["method"] == "tdpa" and doc["config"]["tdpa"]["kind"] == "rkh"
    assert doc["metrics"]["compare"]["method"] == "rkh" and doc["metrics"]["passive"]
    assert (out / "ve.csv").is_file()


@pytest.fixture(scope="module")
def cmp():
    return pspm.compare("haptic-contact", overrides=dict(STIFF), repeat=1)


def test_compare_on_a_haptic_scenario_runs_pspm_pd_and_rkh(cmp, runs, tmp_path):
    pd, rkh = runs
    assert cmp.methods == ("pspm", "pd", "tdpa")
    assert [r["method"] for r in cmp.rows] == ["pspm", "pd", "rkh"]
    assert all(set(r) == {c for c, _, _ in HAPTIC_COLUMNS} for r in cmp.rows)
    assert cmp.results["tdpa"].config["tdpa"]["kind"] == "rkh"
    ps, pd_row, rkh_row = cmp.rows
    assert pd_row["port_energy_min"] == pytest.approx(float(port_energy(pd).min()))
    assert pd_row["port_energy_min"] < -1.0
    mt = cmp.results["tdpa"].metrics
    tol = mt["passivity_tolerance"] + mt["rkh_prediction_error"]       # the round-off and one sample's miss
    assert rkh_row["port_energy_min"] >= -tol and rkh_row["passivity_margin_windowed"] >= -tol
    assert np.array_equal(cmp.results["tdpa"].servo["x"], rkh.servo["x"])      # the one driver
    assert rkh_row["mechanism_energy"] == pytest.approx(rkh.method_log["totals"]["withheld"][0])
    cmp.save(tmp_path / "c", plot=False)
    assert "| rkh |" in (tmp_path / "c" / "compare.md").read_text()
    assert "port_energy_min" in (tmp_path / "c" / "compare.csv").read_text().splitlines()[0]


@pytest.mark.parametrize("argv,keys", [
    (["haptic-push", "--methods", "pd,wave"], ("'wave'", "mode 'haptic'", "pspm, pd, tdpa")),
    (["mj-wall", "--methods", "pd,tank"], ("'tank'", "mode 'haptic'", "pspm, pd, tdpa")),
], ids=["wave", "mujoco-tank"])
def test_compare_refuses_what_does_not_apply_in_one_line(argv, keys, tmp_path, capsys):
    out = tmp_path / "c"
    assert run_cli("compare", *argv, "--out", out) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(k in err for k in keys), err
    assert not out.exists()
