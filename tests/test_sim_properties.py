"""Properties of whole simulated runs over random network schedules and operator scripts:
the energy identity per event and 0 <= E <= Ebar, the event chain, D_min below the plant's
dissipation, and passivity of the closed loop (the verifier's tolerance).

Actuator saturation: the plant gets tau clipped to force_limit, while servo ``tau`` is the
commanded (2).  Where the clipping put energy in (tau_sat - tau) . dx > 0 over a tick, the engine
charges it to the reservoir at the side's next event, through D_min: so Dmin_prev may be below
the harvested estimate (even negative), and between a clipped tick and the next event the
stored energy V may exceed the port work by the clipping work not yet charged."""
import numpy as np
import pytest
from conftest import simulate_scenario
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pspm.analysis import passivity_series

SETTINGS = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def network_and_pspm(draw):
    dmin = draw(st.floats(0.0, 0.3))
    return [
        f"seed={draw(st.integers(0, 10 ** 6))}",
        f"network.delay.min={dmin}",
        f"network.delay.max={dmin + draw(st.floats(0.0, 0.5))}",
        f"network.loss={draw(st.sampled_from([0.0, 0.1, 0.5]))}",
        f"network.duplicate={draw(st.sampled_from([0.0, 0.3, 1.0]))}",
        f"pspm.iir={str(draw(st.booleans())).lower()}",
        f'pspm.dmin="{draw(st.sampled_from(["range", "samples"]))}"',
        f"pspm.echo={str(draw(st.booleans())).lower()}",
    ]


def check_events(res):
    """Per-event invariants of both sides (the identity at every event, saturation included:
    the clipping charge is paid only up to what the reservoir and the spring hold)."""
    cfg = res.config
    Ts = 1.0 / cfg["servo_rate"]
    dt = Ts / cfg["physics_substeps"]
    for s, side in enumerate(("master", "slave")):
        e, sv = res.events[s], res.servo
        K = np.broadcast_to(np.asarray(cfg[side]["K"], float), (cfg["dof"],))
        B = np.broadcast_to(np.asarray(cfg[side]["B"], float), (cfg["dof"],))
        Ebar = cfg[side]["Ebar"]
        if not len(e["t"]):
            continue
        P = 0.5 * (K * (e["x"] - e["ybar"]) ** 2).sum(axis=1)
        Pp = 0.5 * (K * (e["x"] - e["ybar_prev"]) ** 2).sum(axis=1)
        scale = e["E_prev"] + e["dEy"] + np.abs(e["Dmin_prev"]) + Pp + P + Ebar
        rhs = e["E_prev"] + e["dEy"] + e["Dmin_prev"] - e["dP"] - e["dEx"] - e["dEd"]
        ok = np.abs(e["E"] - rhs) <= 1e-12 * scale
        assert np.all(ok), f"energy identity violated at side {s + 1} t = {e['t'][~ok][:5]}"
        assert np.all(np.abs(e["dP"] - (P - Pp)) <= 1e-12 * scale)
        assert np.all(e["E"] >= 0.0) and np.all(e["E"] <= Ebar)
        assert np.all(sv["E"][s] >= 0.0) and np.all(sv["E"][s] <= Ebar)
        for q in ("dEy", "dEx", "dEd", "Dmin_range", "Dmin_samples", "D"):
            assert np.all(e[q] >= 0.0)
        # D_min (5) or the samples bound, less the clipping work charged to the reservoir
        raw = e["Dmin_samples"] if cfg["pspm"]["dmin"] == "samples" else e["Dmin_range"]
        if res.saturated_ticks[s] == 0:
            assert np.array_equal(e["Dmin_prev"], raw)
        else:
            assert np.all(e["Dmin_prev"] <= raw)
        assert np.all(e["E"][(e["dEx"] + e["dEd"]) > 0] == Ebar)
        if cfg["pspm"]["echo"]:
            assert np.all(e["dEd"] == 0.0)
        else:
            assert np.all(e["dEd"] <= e["dEy"])
        # chain: each event starts from the previous one's state (Algorithm 1, line 1 first)
        assert e["E_prev"][0] == cfg[side]["E0"]
        assert np.array_equal(e["ybar_prev"][0], sv["x"][s][0])
        assert np.array_equal(e["E_prev"][1:], e["E"][:-1])
        assert np.array_equal(e["ybar_prev"][1:], e["ybar"][:-1])
        assert np.all(np.diff(e["t"]) > 0)
        # D_min <= the plant's damping dissipation over the interval (trapezoid over the physics
        # substeps; the path's own int B v^2 differs from it by at most 1/2 B dt v^2 at the ends)
        vmax2 = float((B * sv["v"][s] ** 2).sum(axis=1).max())
        assert np.all(raw <= e["D"] * (1 + 1e-9) + dt * vmax2 + 1e-15)


@SETTINGS
@given(network_and_pspm())
def test_energy_identity_and_bounds_random_networks(overrides):
    res = simulate_scenario("stabilize", "duration=3.0", *overrides)
    assert min(len(e["t"]) for e in res.events) > 0
    # the shaking saturates the master's actuator: see test_saturation_charge_exceeding_reservoir
    check_events(res)


@st.composite
def operator_script(draw):
    """A random script: shake (amplitude, frequency), a move to a random target, a hold, release."""
    t1 = draw(st.floats(0.3, 1.5))
    t2 = t1 + draw(st.floats(0.2, 1.0))
    t3 = t2 + draw(st.floats(0.0, 0.5)) + 0.01
    phases = [
        {"until": t1, "kind": "shake", "amp": draw(st.floats(0.0, 0.06)), "freq": draw(st.floats(0.5, 8.0))},
        {"until": t2, "kind": "move", "target": draw(st.floats(-0.1, 0.1))},
        {"until": t3, "kind": "hold"},
        {"until": 100.0, "kind": "release"},
    ]
    return [("operator.phases", phases), ("operator.K", draw(st.floats(100.0, 3000.0)))]


def pending_clip_work(res):
    """Per servo row j: the clipping work sum over ticks k in [last event of the side, j) of
    max(0, (tau_sat_k - tau_k) . (x_{k+1} - x_k)) [J], summed over both sides -- what the engine
    has yet to charge to the reservoirs at row j."""
    N = len(res.t)
    out = np.zeros(N)
    for s, side in enumerate(("master", "slave")):
        tau, x = res.servo["tau"][s], res.servo["x"][s]
        lim = res.config[side]["force_limit"]
        w = np.zeros(N)
        w[:-1] = np.maximum(0.0, ((np.clip(tau, -lim, lim) - tau)[:-1] * np.diff(x, axis=0)).sum(axis=1))
        cum = np.concatenate([[0.0], np.cumsum(w)])               # cum[j] = sum_{k < j} w_k
        ev_tick = np.rint(res.events[s]["t"] * res.config["servo_rate"]).astype(int)
        last = np.zeros(N, int)
        last[ev_tick] = ev_tick
        last = np.maximum.accumulate(last)                          # latest event tick <= j (0 if none)
        out += cum[:N] - cum[last]
    return out


def passivity_excess(res):
    V, W = passivity_series(res)
    return V - V[0] - W, 1e-3 + 0.02 * V.max()


NO_SATURATION = ("master.force_limit=1000.0", "slave.force_limit=1000.0")


@SETTINGS
@given(operator_script(), network_and_pspm(), st.sampled_from(["stabilize", "contact"]))
def test_passivity_random_operator(script, net, base):
    """Passivity of the closed loop, max_t V - V(0) - W <= 1e-3 + 0.02 max V, with actuators
    that do not saturate."""
    res = simulate_scenario(base, "duration=4.0", *net, *script, *NO_SATURATION)
    assert res.saturated_ticks == [0, 0]
    check_events(res)
    excess, tol = passivity_excess(res)
    assert excess.max() <= tol, f"passivity excess {excess.max():.3g} J > {tol:.3g} J"


@SETTINGS
@given(operator_script(), network_and_pspm(), st.sampled_from(["stabilize", "contact"]))
def test_passivity_saturated_up_to_uncharged_clipping_work(script, net, base):
    """With the shipped 8 N actuator limits, the excess is at most the clipping work the
    reservoirs have not been charged yet (charged at each side's next event)."""
    res = simulate_scenario(base, "duration=4.0", *net, *script)
    check_events(res)
    excess, tol = passivity_excess(res)
    assert (excess - pending_clip_work(res)).max() <= tol


# A saturating script (found by hypothesis, then enlarged): the master is pulled 25 cm in 0.5 s
# while its set-position, from the slave 0.25 s away, lags, and the 8 N limit clips
# tau = -B v - K (x - ybar) for ~500 ticks: the coupling spring's energy 1/2 K |x - ybar|^2 in V
# grows as if the full force had resisted the motion.  Before 74de9c9 ("saturation work charged to
# the reservoir") V - V(0) - W peaked at 0.946 J against a tolerance of 0.053 J.
def saturation_script(loss):
    return (("operator.phases", [{"until": 1.0, "kind": "hold"}, {"until": 1.5, "kind": "move", "target": 0.2},
                                 {"until": 1.51, "kind": "hold"}, {"until": 100.0, "kind": "release"}]),
            "operator.K=190.0", "seed=0", "network.delay.min=0.25", "network.delay.max=0.25", "pspm.echo=false",
            f"network.loss={loss}", "duration=4.0")


@pytest.mark.parametrize("limit", [(), NO_SATURATION], ids=["saturating", "unsaturated"])
def test_passivity_saturation_script(limit):
    res = simulate_scenario("stabilize", *saturation_script(0.0), *limit)
    assert (res.saturated_ticks[0] > 100) == (limit == ())
    check_events(res)
    excess, tol = passivity_excess(res)
    assert excess.max() <= tol, f"passivity excess {excess.max():.4g} J > {tol:.4g} J"


def test_passivity_saturation_script_lossy():
    """Regression: with 95 % loss the clipping work must be charged at once (an event at the
    next tick), not at the next accepted packet (it reached 0.206 J > tol 0.037 J)."""
    res = simulate_scenario("stabilize", *saturation_script(0.95))
    assert res.saturated_ticks[0] > 100
    check_events(res)
    excess, tol = passivity_excess(res)
    assert excess.max() <= tol, f"passivity excess {excess.max():.4g} J > {tol:.4g} J"


# Found by hypothesis: shaking at 6 Hz, 5.5 cm with a stiff hand: the clipping charge at one
# event (0.0654 J) exceeded E_prev + P_prev = 0.0651 J; charging it whole made E negative and
# modulate() clamped it, creating 2.75e-4 J.  Now the event pays what it can and the rest is a
# debt paid by the next events.
CHARGE_EXCEEDS = (("operator.phases", [{"until": 1.0, "kind": "shake", "amp": 0.0546875, "freq": 6.0},
                                       {"until": 2.0, "kind": "move", "target": 0.0},
                                       {"until": 2.01, "kind": "hold"}, {"until": 100.0, "kind": "release"}]),
                  "operator.K=419.0", "seed=1", "network.delay.min=0.0", "network.delay.max=0.5",
                  "network.loss=0.5", "pspm.echo=false", "duration=4.0")


def test_saturation_charge_exceeding_reservoir():
    res = simulate_scenario("stabilize", *CHARGE_EXCEEDS)
    assert res.saturated_ticks[0] > 0
    check_events(res)
    excess, tol = passivity_excess(res)
    assert excess.max() <= tol


def test_saturation_charge_exceeding_reservoir_unsaturated():
    res = simulate_scenario("stabilize", *CHARGE_EXCEEDS, *NO_SATURATION)
    check_events(res)


def test_passivity_saturation_script_lossy_unsaturated():
    res = simulate_scenario("stabilize", *saturation_script(0.95), *NO_SATURATION)
    excess, tol = passivity_excess(res)
    assert excess.max() <= tol


def test_passivity_series_definition():
    """V and W recomputed from the servo arrays (V: kinetic + coupling spring + reservoir)."""
    res = simulate_scenario("stabilize", "duration=2.0")
    V, W = passivity_series(res)
    sv = res.servo
    Vm = sum(sv["ke"][s] + 0.5 * res.config[side]["K"] * (sv["x"][s][:, 0] - sv["ybar"][s][:, 0]) ** 2 + sv["E"][s]
             for s, side in enumerate(("master", "slave")))
    p = (sv["f"][0] * sv["v"][0]).sum(axis=1) + (sv["f"][1] * sv["v"][1]).sum(axis=1)
    Wm = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(res.t))])
    assert np.allclose(V, Vm, rtol=1e-12, atol=1e-15)
    assert np.allclose(W, Wm, rtol=1e-12, atol=1e-15)
    assert np.allclose(sv["ke"][0], 0.5 * res.config["master"]["mass"] * sv["v"][0][:, 0] ** 2, rtol=1e-12, atol=0)


def test_dissipation_sums_match_the_event_log():
    """The loop's running sums (available without logging) equal the sums of the event log."""
    res = simulate_scenario("stabilize", "duration=4.0")
    for s in range(2):
        e = res.events[s]
        want = [e["Dmin_range"].sum(), e["Dmin_samples"].sum(), e["D"].sum()]
        np.testing.assert_allclose(res.dissipation_sums[s], want, rtol=1e-12, atol=1e-15)
        assert 0.0 < want[0] <= want[2] and want[1] <= want[2] * (1 + 1e-9)
