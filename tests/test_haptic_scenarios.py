"""Section IV scenarios: a device against a slow, varying-rate passive VE behind PSPM."""
import numpy as np
import pytest
from conftest import run_scenario_cli, simulate_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.analysis import compute_metrics, passivity_series

HAPTIC_PSPM = ("haptic-contact", "haptic-push")


def _pp(res, t0, t1):
    """Peak-to-peak of x1 and x2 (axis 0) over [t0, t1) [m]."""
    m = (res.t >= t0) & (res.t < t1)
    x = res.servo["x"][:, m, 0]
    return float((x.max(axis=1) - x.min(axis=1)).max())


def _energy(res):
    """Kinetic + coupling-spring energy of device and proxy at each servo row [J] (no reservoirs)."""
    cfg = res.config
    K = [float(cfg[s]["K"]) for s in ("master", "slave")]
    return sum(res.servo["ke"][s] + 0.5 * K[s] * ((res.servo["x"][s] - res.servo["ybar"][s]) ** 2).sum(axis=1)
               for s in (0, 1))


def test_ve_steps_cover_the_run_with_rates_in_range():
    res = simulate_scenario("haptic-contact", "duration=3.0")
    ve, cfg = res.ve, res.config
    assert ve["t"][0] == 0.0
    np.testing.assert_allclose(ve["t"][1:], ve["t"][:-1] + ve["T"][:-1], rtol=0, atol=1e-12)
    assert ve["T"].min() >= cfg["ve"]["T_min"] and ve["T"].max() <= cfg["ve"]["T_max"]
    assert ve["t"][-1] <= cfg["duration"] < ve["t"][-1] + ve["T"][-1]
    # a servo row shows the proxy's state at the latest VE update
    k = np.searchsorted(ve["t"], res.t + 1e-9, side="right") - 1
    np.testing.assert_array_equal(res.servo["x"][1][:, 0], ve["x"][k, 0])


def test_haptic_push_stable_and_energy_decays_while_off_oscillates():
    on = simulate_scenario("haptic-push")
    off = simulate_scenario("haptic-push-off")
    T = on.t[-1]
    # with PSPM: bounded, and the motion dies out after the push (0.5-0.6 s)
    assert np.abs(on.servo["x"]).max() < 0.1
    assert _pp(on, T - 4.0, T) < 0.05 * _pp(on, 1.0, 5.0)
    E = _energy(on)
    late = on.t > T - 4.0
    assert E[late].max() < 0.01 * E[(on.t > 0.6) & (on.t < 3.0)].max()
    # without PSPM: the oscillation does not decay; the device force saturates
    a, b = _pp(off, 2.0, 6.0), _pp(off, T - 4.0, T)
    assert b >= 0.5 * a and b > 0.02
    assert off.saturated_ticks[0] > 0


def test_haptic_contact_force_reflection_and_coordination():
    res = simulate_scenario("haptic-contact")
    m = compute_metrics(res)
    K1, K2 = res.config["master"]["K"], res.config["slave"]["K"]
    assert m["force_ratio"] is not None
    assert abs(m["force_ratio"] / (-K1 / K2) - 1.0) < 1e-3           # measured ~1.5e-4
    # own computation over the hold window (6-13 s): f1 = -(K1/K2) f2
    w = (res.t > 7.0) & (res.t < 13.0)
    f1, f2 = res.servo["f"][0][w, 0], res.servo["f"][1][w, 0]
    assert f2.mean() < -0.5                      # the wall pushes back on the proxy
    assert abs(f1.mean() / f2.mean() + K1 / K2) < 1e-3 * K1 / K2
    # coordination outside the wall: before contact and after the return
    for t0, t1 in ((0.0, 2.0), (18.0, 20.0)):
        s = (res.t >= t0) & (res.t < t1)
        # [m]; measured 4e-6 m on the return (the proxy settles at the VE's slow rate)
        assert np.abs(res.servo["x"][0][s, 0] - res.servo["x"][1][s, 0]).max() < 2e-5


@pytest.mark.parametrize("name", HAPTIC_PSPM)
@pytest.mark.parametrize("seed", [1, 7])
def test_verify_run_passes_on_haptic_scenarios(name, seed, tmp_path, verify_run):
    out = tmp_path / name
    assert run_scenario_cli(name, out, "duration=15.0", seed=seed) == 0
    p = verify_run(out, "--expect-pspm")
    assert p.returncode == 0, p.stdout + p.stderr
    assert (out / "ve.csv").is_file()


@settings(max_examples=12, deadline=None)
@given(T_min=st.floats(0.002, 0.03), T_span=st.floats(0.0, 0.05), d_min=st.floats(0.0, 1.0),
       d_span=st.floats(0.0, 1.5), push=st.floats(-8.0, 8.0), push_len=st.floats(0.01, 0.3),
       seed=st.integers(0, 2 ** 16))
def test_hybrid_passivity_margin_nonnegative(T_min, T_span, d_min, d_span, push, push_len, seed):
    """(8): V(t) - V(0) <= int f1 v1 dt + sum f_k vhat_k T_k over drawn update rates, delays, pushes."""
    res = simulate_scenario(
        "haptic-push", "duration=4.0", f"ve.T_min={T_min}", f"ve.T_max={T_min + T_span}",
        f"network.delay.min={d_min}", f"network.delay.max={d_min + d_span}",
        ("operator.phases", [{"until": 0.2, "kind": "release"},
                             {"until": 0.2 + push_len, "kind": "push", "force": push},
                             {"until": 100.0, "kind": "release"}]), seed=seed)
    V, W = passivity_series(res)
    tol = 1e-3 + 0.02 * V.max()                  # the independent checker's tolerance
    assert (V - V[0] - W).max() <= tol
    m = compute_metrics(res)
    assert m["hybrid_passivity_margin"] >= 0.0
    for e in res.events:
        assert (e["E"] >= 0).all()
        np.testing.assert_allclose(e["E"], e["E_prev"] + e["dEy"] + e["Dmin_prev"] - e["dP"] - e["dEx"] - e["dEd"],
                                   rtol=0, atol=1e-12)


def test_ve_trace_of_update_intervals(tmp_path, verify_run):
    """ve.T_kind = trace: the VE steps follow the trace cyclically; out-of-range traces are refused."""
    trace = tmp_path / "T.txt"
    trace.write_text("# VE update intervals [s]\n0.010\n0.030\n0.050\n0.020\n")
    res = simulate_scenario("haptic-contact", "duration=3.0", 've.T_kind="trace"', f've.T_file="{trace}"')
    want = np.array([0.010, 0.030, 0.050, 0.020])
    np.testing.assert_array_equal(res.ve["T"], want[np.arange(len(res.ve["T"])) % 4])
    out = tmp_path / "run"
    assert run_scenario_cli("haptic-contact", out, "duration=3.0", 've.T_kind="trace"', f've.T_file="{trace}"') == 0
    p = verify_run(out, "--expect-pspm")
    assert p.returncode == 0, p.stdout
    trace.write_text("0.001\n")
    assert run_scenario_cli("haptic-contact", tmp_path / "bad", 've.T_kind="trace"', f've.T_file="{trace}"') == 2
    assert not (tmp_path / "bad").exists()
