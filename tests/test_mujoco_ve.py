"""A MuJoCo scene as the slow, varying-rate VE (issue 14): ``ve.engine = "mujoco"``.

The scenes against the point proxy's (mj-wall vs haptic-contact: force reflection and
coordination), the push of Fig. 8 with and without PSPM, the device side's passivity by the shared
checker under random T_k, the energy audit's bookkeeping, and the one-line errors.
"""
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import run_scenario_cli, simulate_scenario

from pspm.analysis import compute_metrics
from pspm.sim.output import write_run

pytest.importorskip("mujoco")

#: haptic-push's push and network (Fig. 8) on mj-wall: the device and the proxy start at -50 mm
PUSH = [("operator.phases", [{"until": 0.5, "kind": "release"}, {"until": 0.6, "kind": "push", "force": 6.0},
                             {"until": 30.0, "kind": "release"}]),
        ("network.delay", {"kind": "uniform", "min": 1.0, "max": 2.0}), ("duration", 30.0)]
#: the checks of the shared checker that see the device side (and the VE's events, which are the core's); the
#: three of (7) (ve-step, ve-energy, dmin-ve) and the hybrid passivity of the point proxy do not apply (README)
DEVICE_CHECKS = ("identity", "dP", "E-range", "dEx-rule", "chain", "optimal", "dmin", "shuffle", "servo",
                 "ve-chain", "portwork", "inflight", "controller", "controller-w")


@pytest.fixture(scope="module")
def wall_runs():
    return simulate_scenario("mj-wall"), simulate_scenario("haptic-contact")


def test_mj_wall_force_reflection_and_coordination_as_haptic_contact(wall_runs):
    mj, pr = wall_runs
    m, p = compute_metrics(mj), compute_metrics(pr)
    assert m["force_ratio_samples"] > 1000
    assert abs(m["force_ratio"] / m["force_ratio_expected"] - 1.0) < 0.02       # -K1/K2 within 2 %
    assert abs(m["force_ratio"] / p["force_ratio"] - 1.0) < 0.02
    # coordination outside the wall: both releases end coordinated, as with the point proxy
    for c in m["coordination"]:
        assert c["error_end"] < 1e-4
    # free motion towards the wall (before contact at ~3.6 s): the proxy follows the device as closely
    t = mj.t
    free = (t > 2.0) & (t < 3.5)
    gap_mj = np.abs(mj.servo["x"][0][free, 0] - mj.servo["x"][1][free, 0]).max()
    gap_pr = np.abs(pr.servo["x"][0][free, 0] - pr.servo["x"][1][free, 0]).max()
    assert gap_mj < 1.5 * gap_pr + 1e-3


def test_mj_wall_contact_is_the_scene_wall(wall_runs):
    mj, _ = wall_runs
    ve = mj.ve
    hold = (ve["t"] > 7.0) & (ve["t"] < 12.0)
    # in contact the proxy sits at the wall (0 mm, a fraction of a mm soft) and feels its push
    assert np.all(np.abs(ve["x"][hold, 0]) < 5e-4)
    assert np.all(ve["f"][hold, 0] < -2.0)


def test_push_stable_with_pspm_and_growing_without():
    amp = {}
    for on in (True, False):
        r = simulate_scenario("mj-wall", *PUSH, ("pspm.enabled", on))
        x, t = r.servo["x"][0][:, 0], r.t
        amp[on] = [np.ptp(x[(t >= a) & (t < a + 5.0)]) for a in (10.0, 15.0, 20.0, 25.0)]
        if on:
            m = compute_metrics(r)
            assert m["passivity_excess_max"] <= 1e-9
    assert amp[True][-1] < 1e-3                       # settled
    assert amp[False][-1] > 0.05                      # a growing oscillation, bounded only by saturation
    assert amp[False][-1] > 2.0 * amp[False][0]


#: what the checker takes for the point proxy of (7): never applicable to a MuJoCo VE (README)
NOT_APPLICABLE = ("ve-step", "ve-energy", "dmin-ve", "passivity", "passivity-w")


@pytest.mark.parametrize("net", [(), ("network.loss=0.2", "network.duplicate=0.3")], ids=["net-default", "net-lossy"])
@pytest.mark.parametrize("name", ["mj-wall", "mj-box", "mj-peg"])
def test_shipped_scenes_pass_every_check_that_applies(name, net, tmp_path, checker, capsys):
    """As tests/test_verify.py for the point proxy: the whole scene through the CLI, then the shared
    checker with --expect-pspm --strict-controller; every check but those of (7) passes, and those
    are the only ones the checker's haptic mode adds."""
    out = tmp_path / "run"
    assert run_scenario_cli(name, out, *net) == 0
    capsys.readouterr()
    res, _ = checker(out, "--expect-pspm", "--strict-controller")
    status = {c["name"]: c["status"] for c in res}
    assert set(DEVICE_CHECKS) | set(NOT_APPLICABLE) | {"pspm-on"} >= set(status)
    bad = {n: s for n, s in status.items() if n not in NOT_APPLICABLE and s != "pass"}
    assert not bad, bad


@pytest.mark.parametrize("T_min,T_max", [(0.010, 0.050), (0.001, 0.100)])
def test_device_side_passive_by_the_checker_under_random_rates(tmp_path, checker, T_min, T_max):
    out = tmp_path / "run"
    cfg_sets = [("ve.T_min", T_min), ("ve.T_max", T_max), ("duration", 12.0), ("seed", 3)]
    r = simulate_scenario("mj-wall", *cfg_sets)
    write_run(r, out, compute_metrics(r))
    res, stats = checker(out, "--strict-controller")
    status = {c["name"]: c["status"] for c in res}
    bad = {n: status.get(n) for n in DEVICE_CHECKS if status.get(n) != "pass"}
    assert not bad, bad
    assert stats["ve_T_min"] >= T_min - 1e-12 and stats["ve_T_max"] <= T_max + 1e-12


def test_audit_columns_and_charge():
    r = simulate_scenario("mj-box", ("duration", 14.0))
    ve = r.ve
    np.testing.assert_allclose(ve["G"], ve["E_w_next"] - ve["E_w"] - ve["W"], atol=1e-15)
    # the steps chain: the world's energy at the end of one step is that at the start of the next
    np.testing.assert_allclose(ve["E_w"][1:], ve["E_w_next"][:-1], atol=1e-15)
    m = compute_metrics(r)
    assert m["ve_generated_energy"] > 0.0            # MuJoCo makes a little energy (contacts, Euler)
    assert m["ve_generated_net"] < -0.1              # friction dissipates the push's work (2.45 N x ~80 mm)
    assert m["ve_audit_charged"] == 0.0
    c = simulate_scenario("mj-box", ("duration", 14.0), ("ve.audit", "charge"))
    mc = compute_metrics(c)
    np.testing.assert_allclose(mc["ve_audit_charged"], mc["ve_generated_energy"], rtol=1e-12)
    assert mc["ve_audit_charged"] > 0
    assert mc["charge_paid2"] > 0
    # with the world's energy as storage the VE is passive up to its unpaid debt
    assert mc["passivity_excess_max"] <= mc["debt_final2"] + 1e-9


def test_held_dissipation_harvested_exactly():
    r = simulate_scenario("mj-wall", ("duration", 8.0))
    e, ve = r.events[1], r.ve
    # each VE event harvests the held dissipation of the step before it (no charge in this run)
    assert np.all(e["charge"] == 0.0)
    k = np.searchsorted(ve["t"], e["t"][1:] - 1e-12) - 1
    np.testing.assert_allclose(e["Dmin_prev"][1:], ve["Dh"][k], rtol=1e-12, atol=1e-18)
    assert np.all(ve["Dh"] >= 0.0)                    # B2 >= K2 h / 2: the held coupling never gives energy


def test_same_seed_same_result():
    a = simulate_scenario("mj-peg", ("duration", 4.0))
    b = simulate_scenario("mj-peg", ("duration", 4.0))
    for c in ("x", "f", "E"):
        np.testing.assert_array_equal(a.servo[c], b.servo[c])
    np.testing.assert_array_equal(a.ve["G"], b.ve["G"])


@pytest.mark.parametrize("name", ["mj-wall", "mj-box", "mj-peg"])
def test_shipped_scenes_run(tmp_path, name, capsys):
    assert run_scenario_cli(name, tmp_path / name, "duration=3.0") == 0
    s = json.loads((tmp_path / name / "summary.json").read_text())
    assert "ve_generated_energy" in s["metrics"]
    hdr = (tmp_path / name / "ve.csv").read_text().splitlines()[0].split(",")
    for c in ("E_w", "E_w_next", "W", "G", "Dh", "audit_charge"):
        assert c in hdr


def _one_line_exit2(capsys, tmp_path, *sets):
    rc = run_scenario_cli("mj-wall", tmp_path / "bad", *sets)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("pspm: error: ")
    assert not (tmp_path / "bad").exists()
    return err


def test_bad_mjcf_file(tmp_path, capsys):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body name='proxy'><joint type='slide'/></worldbody></mujoco>")
    assert "ve.model" in _one_line_exit2(capsys, tmp_path, f've.model="{bad}"')
    assert "ve.model" in _one_line_exit2(capsys, tmp_path, 've.model="no-such-scene"')


def test_unknown_body(tmp_path, capsys):
    err = _one_line_exit2(capsys, tmp_path, 've.body="nope"')
    assert "ve.body" in err and "proxy" in err


def test_bad_axis_mapping(tmp_path, capsys):
    assert "ve.axes" in _one_line_exit2(capsys, tmp_path, 've.axes=["y"]')     # no slide joint along y
    assert "ve.axes" in _one_line_exit2(capsys, tmp_path, 've.axes=["w"]')     # not an axis
    assert "ve.axes" in _one_line_exit2(capsys, tmp_path, 've.axes=["x", "y"]')  # dof = 1


def test_missing_extra_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)     # import mujoco now raises ImportError
    err = _one_line_exit2(capsys, tmp_path)
    assert "pspm[mujoco]" in err


def test_teleop_with_a_mujoco_ve_in_real_time(tmp_path):
    """``pspm teleop mj-wall``: the slave is the MuJoCo VE at its varying rate, in real time over UDP
    through the relay, against the simulated master (no time asserted: the machine stalls)."""
    import subprocess

    from conftest import read_csv

    out = tmp_path / "rt"
    r = subprocess.run([sys.executable, "-m", "pspm.cli", "teleop", "mj-wall", "--out", str(out), "--set",
                        "duration=4", "--no-plot"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads((out / "slave" / "summary.json").read_text())["metrics"]
    m = json.loads((out / "master" / "summary.json").read_text())["metrics"]
    assert s["ve_steps"] > 4.0 / 0.05 and s["events"] > 10
    assert 0.010 <= s["ve_T_mean"] <= 0.050
    assert m["events"] > 10 and m["receiver"]["accepted"] > 10          # the device took the VE's packets
    hdr, ve = read_csv(out / "slave" / "ve.csv")
    assert len(ve) == s["ve_steps"] and "G" in hdr and "E_w" in hdr
    T = ve[:, hdr.index("T")]
    assert T.min() >= 0.010 - 1e-12 and T.max() <= 0.050 + 1e-12
    # the VE's events are the core's: the energy identity of each
    hdr_e, ev = read_csv(out / "slave" / "events.csv")
    c = {k: ev[:, hdr_e.index(k)] for k in ("E_prev", "dEy", "Dmin_prev", "dP", "E", "dEx", "dEd")}
    np.testing.assert_allclose(c["E"], c["E_prev"] + c["dEy"] + c["Dmin_prev"] - c["dP"] - c["dEx"] - c["dEd"],
                               atol=1e-9)


FREE_WALL = """<mujoco model="free-wall">
  <option timestep="0.0005" integrator="Euler" gravity="0 0 0"/>
  <default><geom condim="1" solref="0.002 1" solimp="0.99 0.999 0.001"/></default>
  <worldbody>
    <geom name="wall" type="box" pos="0.054 0 0" size="0.05 0.05 0.05"/>
    <body name="tool" pos="-0.05 0 0">
      <freejoint/>
      <geom type="sphere" size="0.004" mass="0.001"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_a_free_body_as_the_proxy(tmp_path, checker):
    """A free-jointed proxy (its other 3 translations and rotations left to the world) behaves as
    mj-wall's slide-jointed one: the same force reflection, the device side passive."""
    path = tmp_path / "free-wall.xml"
    path.write_text(FREE_WALL)
    r = simulate_scenario("mj-wall", ("ve.model", str(path)), ("ve.body", "tool"), ("duration", 14.0))
    m = compute_metrics(r)
    assert abs(m["force_ratio"] / m["force_ratio_expected"] - 1.0) < 0.02
    assert m["passivity_excess_max"] <= 1e-9 + m["ve_generated_energy"]
    write_run(r, tmp_path / "run", m)
    res, _ = checker(tmp_path / "run", "--strict-controller")
    bad = {c["name"]: c["status"] for c in res if c["name"] in DEVICE_CHECKS and c["status"] != "pass"}
    assert not bad, bad


def test_scene_without_an_implicit_damper_is_refused(tmp_path, capsys):
    src = (Path(__file__).resolve().parents[1] / "src/pspm/scenarios/mjcf/mj-wall.xml").read_text()
    bad = tmp_path / "explicit.xml"
    bad.write_text(src.replace('gravity="0 0 0"/>', 'gravity="0 0 0"><flag eulerdamp="disable"/></option>'))
    err = _one_line_exit2(capsys, tmp_path, f've.model="{bad}"')
    assert "eulerdamp" in err
    bad.write_text(src.replace('integrator="Euler"', 'integrator="RK4"'))
    assert "RK4" in _one_line_exit2(capsys, tmp_path, f've.model="{bad}"')


def test_measured_update_intervals_in_real_time_only(tmp_path, capsys):
    """ve.T_kind = "measured": in real time each T_k is the previous update's compute time, within
    [T_min, T_max]; the simulator refuses it (a run must be reproducible from its seed)."""
    import subprocess

    from conftest import read_csv

    assert "real time only" in _one_line_exit2(capsys, tmp_path, 've.T_kind="measured"')
    out = tmp_path / "rt"
    r = subprocess.run([sys.executable, "-m", "pspm.cli", "teleop", "mj-wall", "--out", str(out), "--set",
                        "duration=3", "--set", 've.T_kind="measured"', "--set", "ve.T_min=0.002", "--no-plot"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    hdr, ve = read_csv(out / "slave" / "ve.csv")
    T = ve[:, hdr.index("T")]
    assert len(T) > 10 and T.min() >= 0.002 - 1e-12 and T.max() <= 0.050 + 1e-12
    t = ve[:, hdr.index("t")]
    assert np.all(np.diff(t) >= T[:-1] - 1e-9)        # the next update no sooner than T_k after


def test_reproduce_says_when_it_left_the_mujoco_scenes_out(monkeypatch):
    import pspm.reproduce as r

    monkeypatch.setattr(r, "HAVE_MUJOCO", False)
    lines = r._mujoco_section({}, ())
    assert any("Left out" in q and "pspm[mujoco]" in q for q in lines)
    monkeypatch.setattr(r, "HAVE_MUJOCO", True)
    assert r._mujoco_section({}, ()) == []
