"""Mode wall: the device against a one-sided virtual wall in its own servo loop (``pspm.sim.wall``).

Against Colgate & Schenkel's analytic bound of the sampled wall (``analysis.zwidth.colgate_bound``),
the energy identities of the run and of PSPM's events, the trusted damping's booking against the
plant's true dissipation (a property), the contact gate, the chirp, and the refusals."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.analysis import compute_metrics
from pspm.analysis.zwidth import colgate_bound
from pspm.core import side
from pspm.dynamics.interaction import CHIRP, hand_reference
from pspm.dynamics.plant import plant_scratch, plant_tick
from pspm.scenarios import ConfigError, resolve
from pspm.sim import simulate

PHASES = [{"until": 0.2, "kind": "hold"}, {"until": 1.0, "kind": "minjerk", "target": 0.008},
          {"until": 3.0, "kind": "chirp", "amp": 0.001, "freq": 1.0, "freq_end": 30.0}]


def wall_cfg(*, b=2.0, B=0.0, T=1e-3, K=3000.0, velocity="backward", method=None, duration=3.0, **more):
    ov = [("servo_rate", 1.0 / T), ("master.friction", b), ("wall.K", K), ("wall.B", B),
          ("master.velocity", velocity), ("pspm.allow_active", True), ("duration", duration),
          ("master.force_limit", 1000.0), ("operator.phases", PHASES), *more.items()]
    return resolve("haptic-wall", ov, method=method)


def run(**kw):
    res = simulate(wall_cfg(**kw), kw.get("method"))
    return res, compute_metrics(res)


def passive(m):
    return m["passivity_margin_windowed"] >= -m["passivity_tolerance"]


# -- the plain wall against the analytic bound ------------------------------------------------------

@pytest.mark.parametrize("b, B, T", [(2.0, 0.0, 1e-3), (2.0, -0.5, 1e-3), (1.0, -0.2, 4e-3)])
def test_plain_wall_backward_flips_at_colgate_bound(b, B, T):
    """b > K T / 2 + |B| (backward difference): 5 % below the bound passive over every window, 10 %
    above it energy made (far beyond round-off).  (B < 0: a steady motion shows the |B| term; B > 0
    needs a motion at the Nyquist rate, which a hand does not make: see docs/pspm.md.)"""
    K = colgate_bound(b, B, T, "backward")
    _, below = run(b=b, B=B, T=T, K=0.95 * K)
    _, above = run(b=b, B=B, T=T, K=1.10 * K)
    assert passive(below), below["passivity_margin_windowed"]
    assert above["passivity_margin_windowed"] < -1e3 * above["passivity_tolerance"]
    assert not above["passive"] and any("wall.K" in r for r in above["not_passive_reasons"])


@pytest.mark.parametrize("b, T", [(2.0, 1e-3), (5.0, 5e-4)])
def test_plain_wall_exact_velocity_flips_at_2b_over_T(b, T):
    K = colgate_bound(b, 0.0, T, "exact")
    assert K == pytest.approx(2 * b / T)
    _, below = run(b=b, T=T, K=0.97 * K, velocity="exact")
    _, above = run(b=b, T=T, K=1.03 * K, velocity="exact")
    assert passive(below)
    assert above["passivity_margin_windowed"] < -1e3 * above["passivity_tolerance"]


def test_colgate_bound_function():
    assert colgate_bound(2.0, 0.5, 1e-3) == pytest.approx(3000.0)
    assert colgate_bound(2.0, -0.5, 1e-3) == pytest.approx(3000.0)
    assert colgate_bound(2.0, 0.5, 1e-3, "exact") == pytest.approx(5000.0)
    with pytest.raises(ValueError):
        colgate_bound(1.0, 0.0, 1e-3, "filtered")


# -- the wall's force: the contact gate, the law, the velocity estimates ---------------------------

@pytest.mark.parametrize("velocity", ["backward", "exact"])
def test_plain_wall_force_is_the_law_in_contact_and_zero_outside(velocity):
    K, B = 2500.0, -0.3
    res, _ = run(K=K, B=B, velocity=velocity)
    sv = res.servo
    xr, vr, tau, x, v = sv["xr"][0][:, 0], sv["vr"][0][:, 0], sv["tau"][0][:, 0], sv["x"][0][:, 0], sv["v"][0][:, 0]
    contact = xr > 0.0
    assert contact.sum() > 1000 and (~contact).sum() > 100
    assert np.all(tau[~contact] == 0.0)
    np.testing.assert_allclose(tau[contact], -K * xr[contact] - B * vr[contact], rtol=0, atol=1e-12)
    if velocity == "exact":
        np.testing.assert_array_equal(vr, v)
    else:
        np.testing.assert_allclose(vr[1:], np.diff(xr) * res.config["servo_rate"], rtol=1e-12, atol=1e-15)
        assert vr[0] == 0.0
    assert np.all(xr == x)     # no encoder: exact readings


def test_wall_side_minus_one_blocks_below():
    res, m = run(K=3000.0, **{"wall.side": -1, "wall.x": 0.0, "master.x0": 0.01, "operator.phases": [
        {"until": 0.2, "kind": "hold"}, {"until": 1.0, "kind": "minjerk", "target": -0.008},
        {"until": 3.0, "kind": "hold"}]})
    x, tau = res.servo["x"][0][:, 0], res.servo["tau"][0][:, 0]
    assert x.min() < 0 and np.all(tau >= 0.0) and tau.max() > 1.0
    assert m["wall_penetration_max"] == pytest.approx(-x.min())


# -- energy identities ----------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["pd", "pspm"])
def test_energy_identity_of_a_wall_run(method):
    """Per tick: ke(k+1) - ke(k) = tau_app dx + operator's work - the device friction's dissipation
    (the events' D, one event a tick), to round-off."""
    res, _ = run(K=3000.0, B=0.5, method=method)
    sv = res.servo
    ke, W, x = sv["ke"][0], sv["W"][0], sv["x"][0][:, 0]
    tau = np.clip(sv["tau"][0][:, 0], -1000.0, 1000.0)
    D = res.events[0]["D"]
    assert len(D) == len(res.t)                 # an event every tick
    lhs = np.diff(ke)
    rhs = tau[:-1] * np.diff(x) + np.diff(W) - D[1:]
    assert np.max(np.abs(lhs - rhs)) < 1e-12 * max(1.0, np.abs(ke).max() * 1e3)


def test_pspm_events_keep_the_reservoir_identity_and_harvest_no_more_than_dissipated():
    res, m = run(K=20000.0, b=10.5, method="pspm", **{"master.friction_trusted": 10.5, "master.E0": 0.01,
                                                       "master.Ebar": 0.01})
    e = res.events[0]
    np.testing.assert_allclose(e["E"], e["E_prev"] + e["dEy"] + e["Dmin_prev"] - e["dP"] - e["dEx"] - e["dEd"],
                               rtol=0, atol=1e-15)
    assert np.all(e["E"] >= 0.0) and np.all(e["E"] <= 0.01 + 1e-15)
    harvested = e["Dmin_prev"] + (e["charge"] - e["debt"])      # D_min(k-1) before the charge paid
    assert np.all(harvested <= np.maximum(e["Dmin_held"], 0.0) + 1e-15)
    assert harvested.sum() > 0
    assert m["passive"], m["passivity_margin_windowed"]


# -- the trusted damping ---------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(m=st.floats(0.05, 5.0), b=st.floats(0.0, 20.0), frac=st.floats(0.0, 1.0), v0=st.floats(-1.0, 1.0),
       F=st.floats(-20.0, 20.0), Kh=st.floats(0.0, 2000.0), xh=st.floats(-0.01, 0.01), T=st.sampled_from([2.5e-4,
                                                                                                          1e-3, 4e-3]),
       nsub=st.integers(1, 20))
def test_trusted_booking_never_exceeds_the_true_dissipation(m, b, frac, v0, F, Kh, xh, T, nsub):
    """b_t dx^2 / T <= b int v^2 dt over a tick for any b_t <= b (Cauchy-Schwarz), on the plant's
    own integrator with a hand and a held force."""
    n = 1
    mp = np.zeros((1, 8)); mp[0, 0] = m
    fric = np.array([[b]])
    x, v = np.zeros((1, 1)), np.array([[v0]])
    tau = np.array([[F]])
    xh_sub, vh_sub = np.full((nsub, 1), xh), np.zeros((nsub, 1))
    F0, Cd, vm, x0, v0s, M = plant_scratch(n)
    _, diss = plant_tick(0, 0, mp, fric, fric, x, v, tau, Kh > 0, np.array([Kh]), np.array([1.0]), xh_sub, vh_sub,
                         np.zeros(1), False, 0, 1.0, 0.0, 0.0, 0.0, nsub, T / nsub, F0, Cd, vm, x0, v0s, M)
    p = side.SideParams(np.array([100.0]), np.array([1.0]), np.zeros(1), False, 0.0, 1.0, True, True, False, 0.0,
                        1, side.DMIN_EXACT, 0, True)
    stt = side.new_state(p, np.zeros(1), 1)
    booked = side.book_trusted(stt, np.array([frac * b]), np.zeros(1), x[0].copy(), T, np.zeros(1))
    assert booked <= diss * (1 + 1e-12) + 1e-300
    assert stt.sc[side.S_HELD] == booked


def test_trusted_booking_per_tick_of_a_run_is_below_the_friction_dissipation():
    res, _ = run(K=20000.0, b=10.5, method="pspm", **{"master.friction_trusted": 10.5})
    from pspm.sim.wall import build, wall_ticks
    P, D = build(res.config, "pspm")
    wall_ticks(P, D, True)
    D_true = res.events[0]["D"]            # the friction's dissipation over the tick before each event
    assert D.sbt[1:].sum() > 0
    assert np.all(D.sbt[1:] <= D_true[1:] * (1 + 1e-12))


def test_pspm_on_a_stiff_wall_holds_with_trusted_damping_and_gives_way_without():
    """K = 20,000 N/m at 1 kHz on b = 1.05 K T / 2 (the plain wall passive by the hardware): without
    b_t PSPM pays the held spring's release from its reservoir, which runs dry and the wall gives way;
    with b_t = b it holds like the plain wall, keeping its reservoir."""
    tap = [{"until": 0.2, "kind": "hold"}, {"until": 0.6, "kind": "minjerk", "target": 0.001},
           {"until": 4.0, "kind": "chirp", "amp": 0.004, "freq": 2.0, "freq_end": 10.0}]     # tapping the wall
    kw = {"K": 20000.0, "b": 10.5, "method": "pspm", "duration": 4.0, "operator.phases": tap}
    _, pd = run(**{**kw, "method": "pd"})
    _, off = run(**kw)
    _, on = run(**kw, **{"master.friction_trusted": 10.5})
    assert pd["passive"] and off["passive"] and on["passive"]
    assert off["E_final1"] < 1e-4 and off["wall_ybar_past_max"] > 1e-3
    assert on["E_final1"] > 0.9 * 0.01 and on["wall_ybar_past_max"] < 1e-6
    assert on["wall_penetration_max"] == pytest.approx(pd["wall_penetration_max"], rel=0.05)


# -- the chirp ------------------------------------------------------------------------------------

def test_chirp_sweeps_its_frequency_and_is_continuous():
    start, amp = np.array([0.1]), np.array([0.002])
    t0, t1, f0, f1 = 1.0, 3.0, 2.0, 10.0
    xh, vh = np.zeros(1), np.zeros(1)
    ts = np.linspace(t0, t1, 20001)
    X, Vv = [], []
    for t in ts:
        hand_reference(CHIRP, t0, t1, start, np.array([f1]), amp, f0, t, xh, vh)
        X.append(xh[0]); Vv.append(vh[0])
    X, Vv = np.array(X), np.array(Vv)
    assert X[0] == start[0]
    np.testing.assert_allclose(np.gradient(X, ts)[1:-1], Vv[1:-1], atol=2e-3 * amp[0] * 2 * np.pi * f1)
    tau = ts - t0
    phi = f0 * tau + 0.5 * (f1 - f0) / (t1 - t0) * tau * tau         # its frequency f0 -> f1 linearly
    np.testing.assert_allclose(X, start[0] + amp[0] * np.sin(2 * np.pi * phi), rtol=0, atol=1e-15)
    crossings = np.count_nonzero(np.diff(np.sign(X[1:] - start[0])) != 0)
    assert abs(crossings - 2 * phi[-1]) <= 2     # (both ends lie on a crossing)
    # beyond the phase, the chirp holds its end point (the next phase starts there)
    hand_reference(CHIRP, t0, t1, start, np.array([f1]), amp, f0, t1 + 0.5, xh, vh)
    assert xh[0] == X[-1]


# -- refusals: one line, the key and the bound ----------------------------------------------------

def _err(ov, method=None):
    with pytest.raises(ConfigError) as e:
        resolve("haptic-wall", ov, method=method)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_refusals():
    msg = _err([("wall.K", 5000.0)])          # b = 2: K_max = 4000 with B = 0
    assert msg.startswith("wall.K:") and "4000" in msg and "allow_active" in msg
    assert _err([("wall.K", 3000.0), ("wall.B", -0.6)], method="pd").startswith("wall.K:")
    assert "master.friction_trusted" in _err([("master.friction_trusted", 3.0)])
    assert _err([("dof", 2)]).startswith("dof:")
    assert _err([("wall.B", -1.0), ("pspm.enabled", True)]).startswith("wall.B:")
    assert _err([], method="wave").startswith("mode:")
    assert _err([], method="tdpa").startswith("tdpa.kind:")
    assert _err([("master.wall.enabled", True)]).startswith("master.wall.enabled:")
    with pytest.raises(ConfigError, match=r"^master.velocity:"):
        resolve("contact", [("master.velocity", "backward")])
    with pytest.raises(ConfigError, match=r"^tdpa.kind:"):
        resolve("contact", [("tdpa.kind", "rkh")], method="tdpa")
    with pytest.raises(ConfigError, match=r"^wall.K:"):
        resolve("haptic-wall", [("wall.K", 0.0)])
    # allowed: the plain wall beyond its bound with allow_active, and pspm beyond it (it gives way)
    resolve("haptic-wall", [("wall.K", 5000.0), ("pspm.allow_active", True)])
    resolve("haptic-wall", [("wall.K", 5e4), ("pspm.enabled", True)])


def test_default_configs_keep_their_resolved_keys():
    cfg = resolve("contact")
    assert "wall" not in cfg and "velocity" not in cfg["master"] and "friction_trusted" not in cfg["slave"]


def test_haptic_wall_scenario_writes_a_run_directory(tmp_path):
    from pspm.api import load_config
    from pspm.api import simulate as api_simulate

    for enabled in (False, True):
        r = api_simulate(load_config("haptic-wall", overrides=[f"pspm.enabled={str(enabled).lower()}"]))
        out = r.save(tmp_path / str(enabled), plot=False)
        assert {p.name for p in out.iterdir()} == {"servo.csv", "events.csv", "summary.json"}
        assert r.metrics["passive"]
