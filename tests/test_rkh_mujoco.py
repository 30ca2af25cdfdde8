"""``tdpa.kind = "rkh"`` with a MuJoCo VE (``ve.engine = "mujoco"``): Ryu, Kwon & Hannaford's
passivity observer and controller at the device port in the MuJoCo driver's compiled device
chunks (``sim.device``, the rule ``coupling.rkh``'s), both sides plain as pd's; its log and totals
as the point proxy's (``coupling.rkh_haptic``), ``pspm run --method`` and ``pspm compare`` on
``mj-wall``, and the refusal of the methods that do not run there."""
import json

import numpy as np
import pytest
from conftest import read_csv, run_cli

import pspm
from pspm.analysis import compute_metrics
from pspm.analysis.compare import HAPTIC_COLUMNS
from pspm.analysis.metrics import pc_bank, port_energy, prediction_error
from pspm.scenarios import ConfigError, resolve
from pspm.sim import simulate

pytest.importorskip("mujoco")

#: mj-wall with a stiff device coupling (K1 = 1000 N/m), a slow VE (T_k = 50 ms) and a 100 ms
#: network delay: pd is stable while the hand holds the device and diverges after it lets go
#: (16 s; its port energy goes to -400 J); no saturation (the PC's damper is never clipped).
#: Without the delay the MuJoCo proxy, stepped in 0.5 ms substeps, follows the device closely
#: enough that pd's port energy never goes below 0 and the PC never acts.
ACTIVE = [("master.K", 1000.0), ("master.B", 10.0), ("master.force_limit", 1000.0), ("ve.T_min", 0.05),
          ("ve.T_max", 0.05), ("network.delay", {"kind": "constant", "min": 0.1, "max": 0.1})]


def _pair(overrides):
    pd = simulate(resolve("mj-wall", [*overrides, ("pspm.enabled", False)], method="pd"), "pd")
    rkh = simulate(resolve("mj-wall", [*overrides, ("tdpa.kind", "rkh")], method="tdpa"), "tdpa")
    return pd, rkh


@pytest.fixture(scope="module")
def active():
    return _pair(ACTIVE)


@pytest.fixture(scope="module")
def shipped():
    return _pair([])


def _applied(res):
    lim = res.config["master"]["force_limit"]
    return np.clip(res.servo["tau"][0], -lim, lim)


def test_pd_is_active_at_the_device_port(active):
    pd, _ = active
    assert port_energy(pd).min() < -1.0                         # J (measured -400 J)
    assert np.abs(pd.servo["x"][0]).max() > 0.3                 # m (measured 0.86 m)


def test_observed_energy_never_negative_where_the_pc_acts(active):
    """E_obs(n) >= 0 at every sample of the logged table, on a run where the PC acted; the PO's
    samples done are what the held force exchanged with the readings (exact readings: the true
    motion, to round-off), and E_obs(n) is them plus this sample's f v T."""
    _, rkh = active
    tab, tot, sv = rkh.method_log["table"], rkh.method_log["totals"], rkh.servo
    assert list(tab) == ["t", "E_obs", "E_port", "alpha"] and np.array_equal(tab["t"], rkh.t)
    T = 1.0 / rkh.config["servo_rate"]
    eo, ep, pe = tab["E_obs"], tab["E_port"], port_energy(rkh)
    scale = max(1.0, float(np.abs(pe).max()))
    assert eo.min() >= -1e-15 * scale
    assert tot["E_obs_min"][0] == eo.min()
    assert np.abs(ep - pe).max() <= 1e-12 * scale
    u, vr = _applied(rkh)[:, 0], sv["vr"][0][:, 0]
    assert np.abs(eo - (ep - u * vr * T)).max() <= 1e-12 * scale
    assert pe.min() >= -prediction_error(rkh) - 1e-12 * scale


def test_the_pc_acts_only_to_take_the_deficit_back(active):
    """The force is (2) on the plain set-position plus the PC's damper -alpha v^; where alpha > 0
    E_obs is exactly back at 0; the PC's ticks and what it took are counted (sum alpha v^2 T)."""
    _, rkh = active
    sv, tab, tot = rkh.servo, rkh.method_log["table"], rkh.method_log["totals"]
    al, vr = tab["alpha"], sv["vr"][0][:, 0]
    K, B = rkh.config["master"]["K"], rkh.config["master"]["B"]
    plain = -B * vr - K * (sv["xr"][0][:, 0] - sv["ybar"][0][:, 0])
    assert np.allclose(sv["tau"][0][:, 0] + al * vr, plain, rtol=0, atol=1e-9)
    assert al.min() >= 0.0 and tot["pc_ticks"] == [int((al > 0).sum()), 0] and tot["pc_ticks"][0] > 10
    assert np.abs(tab["E_obs"][al > 0]).max() <= 1e-15 * max(1.0, float(np.abs(tab["E_obs"]).max()))
    T = 1.0 / rkh.config["servo_rate"]
    assert tot["withheld"][0] > 0.0
    assert tot["withheld"][0] == pytest.approx(float(np.sum(al * vr * vr)) * T, rel=1e-12)
    assert rkh.saturated_ticks == [0, 0]


def test_both_sides_plain_pds_run_until_the_pc_first_acts(active):
    """The side controllers plain (PSPM off) on both sides: until the PC's first action the run
    is pd's bit for bit (the device, its set-position, the MuJoCo proxy), then it is not."""
    pd, rkh = active
    al = rkh.method_log["table"]["alpha"]
    j = int(np.argmax(al > 0))
    assert j > 0
    for key in ("x", "v", "ybar", "E"):
        assert np.array_equal(rkh.servo[key][:, :j + 1], pd.servo[key][:, :j + 1]), key
    assert np.array_equal(rkh.servo["tau"][:, :j], pd.servo["tau"][:, :j])      # tick j: the PC's damper
    assert not np.array_equal(rkh.servo["x"][0][j + 1], pd.servo["x"][0][j + 1])
    k = int(np.searchsorted(rkh.ve["t"], rkh.t[j]))
    assert k > 0 and np.array_equal(rkh.ve["x"][:k], pd.ve["x"][:k])
    assert not rkh.servo["E"].any() and not rkh.ve["E"].any()                  # no reservoir
    assert not rkh.ve["audit_charge"].any()                                     # nothing pays a charge


def test_a_run_where_the_pc_never_acts_is_pds_bit_for_bit(shipped):
    """The shipped mj-wall: the port's energy never goes below 0, the PC never acts, and every
    array of the run is pd's."""
    pd, rkh = shipped
    tot = rkh.method_log["totals"]
    assert tot["pc_ticks"] == [0, 0] and tot["withheld"] == [0.0, 0.0]
    assert not rkh.method_log["table"]["alpha"].any()
    assert rkh.method_log["table"]["E_obs"].min() >= 0.0
    for key, a in pd.servo.items():
        assert np.array_equal(rkh.servo[key], a), key
    for key, a in pd.ve.items():
        assert np.array_equal(rkh.ve[key], a), key
    for key, a in pd.packets.items():
        assert np.array_equal(rkh.packets[key], a), key
    assert rkh.network == pd.network and rkh.saturated_ticks == pd.saturated_ticks


def test_a_named_pd_is_the_plain_runs_bit_for_bit(shipped):
    """Naming the method (``pspm compare``'s ``Result.method``) adds the servo columns S, Nin,
    Nout and changes nothing of the run."""
    pd, _ = shipped
    plain = simulate(resolve("mj-wall", [("pspm.enabled", False)]))
    assert plain.method is None and pd.method == "pd"
    assert set(pd.servo) - set(plain.servo) == {"S", "Nin", "Nout"}
    for key, a in plain.servo.items():
        assert np.array_equal(pd.servo[key], a), key
    for s, e in enumerate(plain.events):
        assert all(np.array_equal(pd.events[s][c], e[c]) for c in e)
    K1 = pd.config["master"]["K"]
    assert np.array_equal(pd.servo["S"][0], pd.servo["E"][0] + 0.5 * K1 * (pd.servo["xr"][0] - pd.servo["ybar"][0])
                          [:, 0] ** 2)


def test_rkh_is_passive_at_the_port_or_says_why(active):
    """Its storage is the device's kinetic energy and what entered its port: the windowed margin
    >= -(round-off + one sample's miss); NOT PASSIVE names RKH's prediction; the PC's bank only
    takes; the device stays within 10 cm where pd flies off."""
    pd, rkh = active
    m = compute_metrics(rkh)
    tol, pred = m["passivity_tolerance"], m["rkh_prediction_error"]
    assert pred == prediction_error(rkh) and pred > 0.0
    assert m["passivity_margin_windowed"] >= -(tol + pred)
    assert m["passive"] == (m["passivity_margin_windowed"] >= -tol)
    if not m["passive"]:
        assert any(r.startswith("RKH's passivity controller") for r in m["not_passive_reasons"])
    bank = pc_bank(rkh)
    assert bank[-1] > 0.0 and bank.min() >= -tol
    assert np.all(np.isfinite(rkh.servo["x"])) and np.abs(rkh.servo["x"][0]).max() < 0.1
    assert np.abs(rkh.servo["x"][0]).max() < 0.3 * np.abs(pd.servo["x"][0]).max()


def test_pspm_run_method_tdpa_on_mj_wall(tmp_path, capsys):
    out = tmp_path / "r"
    assert run_cli("run", "mj-wall", "--method", "tdpa", "--set", "tdpa.kind=rkh", "--set", "duration=3",
                   "--out", out, "--no-plot") == 0
    text = capsys.readouterr().out
    assert "rkh at the device port" in text and "the PC acted on 0 ticks" in text
    head, tab = read_csv(out / "tdpa.csv")
    assert head == ["t", "E_obs", "E_port", "alpha"] and len(tab) == 3001
    doc = json.loads((out / "summary.json").read_text())
    assert doc["method"] == "tdpa" and doc["config"]["tdpa"]["kind"] == "rkh"
    assert doc["config"]["ve"]["engine"] == "mujoco"
    assert doc["metrics"]["compare"]["method"] == "rkh" and "rkh_prediction_error" in doc["metrics"]
    servo = read_csv(out / "servo.csv")[0]
    assert {"S1", "Nin1", "Nout1", "S2", "Nin2", "Nout2"} <= set(servo)
    assert (out / "ve.csv").is_file() and not (out / "events.csv").exists()


@pytest.fixture(scope="module")
def cmp():
    return pspm.compare("mj-wall", overrides=dict(ACTIVE), repeat=1)


def test_compare_on_mj_wall_runs_pspm_pd_and_rkh(cmp, active, tmp_path):
    pd, rkh = active
    assert cmp.methods == ("pspm", "pd", "tdpa")
    assert [r["method"] for r in cmp.rows] == ["pspm", "pd", "rkh"]
    assert all(set(r) == {c for c, _, _ in HAPTIC_COLUMNS} for r in cmp.rows)
    assert cmp.results["tdpa"].config["tdpa"]["kind"] == "rkh"
    ps_row, pd_row, rkh_row = cmp.rows
    assert pd_row["port_energy_min"] == pytest.approx(float(port_energy(pd).min())) and pd_row["port_energy_min"] < -1
    mt = cmp.results["tdpa"].metrics
    tol = mt["passivity_tolerance"] + mt["rkh_prediction_error"]
    assert rkh_row["port_energy_min"] >= -tol and rkh_row["passivity_margin_windowed"] >= -tol
    assert np.array_equal(cmp.results["tdpa"].servo["x"], rkh.servo["x"])       # the one driver
    assert np.array_equal(cmp.results["pd"].servo["x"], pd.servo["x"])
    assert rkh_row["mechanism_energy"] == pytest.approx(rkh.method_log["totals"]["withheld"][0])
    assert all(r["cost_per_tick_us"] > 0 for r in cmp.rows)                     # the whole driver, timed
    cmp.save(tmp_path / "c", plot=False)
    assert "| rkh |" in (tmp_path / "c" / "compare.md").read_text()
    assert (tmp_path / "c" / "tdpa" / "tdpa.csv").is_file()


def test_the_methods_that_do_not_run_there_are_refused_in_one_line():
    for m in ("wave", "tank"):
        with pytest.raises(ConfigError, match=r"^mode: 'haptic' runs with the methods pspm, pd, tdpa") as e:
            resolve("mj-wall", method=m)
        assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=r"^ve\.engine: 'mujoco' runs with the methods pspm, pd, tdpa") as e:
        simulate(resolve("mj-wall", method="pd"), "wave")
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=r"^tdpa\.kind: mode = 'haptic' runs tdpa as 'rkh' only"):
        resolve("mj-wall", method="tdpa")
