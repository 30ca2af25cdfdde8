"""Properties of whole simulated runs over the whole valid config space (``configs.random_config``):
the energy identity per event and 0 <= E <= Ebar, the event chain, the sampled-data accounting
(each event harvests at most what the held control (2) really dissipated, recomputed here from
the servo log; a held control that gave energy is a debt paid first), and passivity of every
controller and of the closed loop, cumulative and over every window, to round-off (the exact
port work W, the energy in flight).  None of this needs the shared checker (``energy_checks``).

Actuator saturation: servo ``tau`` is the commanded (2) and the plant gets it clipped at
force_limit; the held accounting books the force applied, so saturated runs are exact too.
"""
import numpy as np
import pytest
from configs import EXAMPLES, random_config
from conftest import simulate_scenario
from energy_checks import closed_loop_excess, controller_excess, held_per_interval, reading_allowance, tolerance
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pspm.scenarios import resolve
from pspm.sim import simulate

settings.register_profile("pspm", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("pspm")


def check_events(res):
    """Per-event invariants of both sides, the held accounting recomputed from the logs."""
    cfg = res.config
    held_mode = cfg["pspm"]["sampling"] == "held"
    for s, side in enumerate(("master", "slave")):
        e, sv = res.events[s], res.servo
        K = np.broadcast_to(np.asarray(cfg[side]["K"], float), (cfg["dof"],))
        Ebar = cfg[side]["Ebar"]
        if not len(e["t"]):
            continue
        P = 0.5 * (K * (e["x"] - e["ybar"]) ** 2).sum(axis=1)
        Pp = 0.5 * (K * (e["x"] - e["ybar_prev"]) ** 2).sum(axis=1)
        scale = e["E_prev"] + e["dEy"] + np.abs(e["Dmin_prev"]) + Pp + P + Ebar + e["charge"]
        rhs = e["E_prev"] + e["dEy"] + e["Dmin_prev"] - e["dP"] - e["dEx"] - e["dEd"]
        ok = np.abs(e["E"] - rhs) <= 1e-12 * scale
        assert np.all(ok), f"energy identity violated at side {s + 1} t = {e['t'][~ok][:5]}"
        assert np.all(np.abs(e["dP"] - (P - Pp)) <= 1e-12 * scale)
        assert np.all(e["E"] >= 0.0) and np.all(e["E"] <= Ebar)
        assert np.all(sv["E"][s] >= 0.0) and np.all(sv["E"][s] <= Ebar)
        for q in ("dEy", "dEx", "dEd", "Dmin_range", "Dmin_samples", "D", "charge", "debt"):
            assert np.all(e[q] >= 0.0), q
        assert np.all(e["E"][(e["dEx"] + e["dEd"]) > 0] == Ebar)
        if cfg["pspm"]["echo"]:
            assert np.all(e["dEd"] == 0.0)
        else:
            assert np.all(e["dEd"] <= e["dEy"])
        # chain: each event starts from the previous one's state (Algorithm 1, line 1 first)
        assert e["E_prev"][0] == cfg[side]["E0"]
        read = sv["x"] if (s == 1 and res.ve is not None) else sv["xr"]      # the VE proxy is exact
        assert np.array_equal(e["ybar_prev"][0], read[s][0])
        assert np.array_equal(e["E_prev"][1:], e["E"][:-1])
        assert np.array_equal(e["ybar_prev"][1:], e["ybar"][:-1])
        assert np.all(np.diff(e["t"]) > 0)
        if s == 1 and res.ve is not None:
            continue                   # the VE proxy harvests its exact discrete dissipation
        raw = e["Dmin_samples"] if cfg["pspm"]["dmin"] == "samples" else e["Dmin_range"]
        # D_min (5) and the samples bound <= the interval's damping dissipation D, per interval and
        # without slack: both bound int B xd^2 along the substeps' piecewise-linear path from
        # below (Cauchy-Schwarz), and D is that integral
        # (the differences of positions round at eps |x|: 8 eps sqrt(sum B X^2) sqrt(D_min / T))
        B = np.broadcast_to(np.asarray(cfg[side]["B"], float), (cfg["dof"],))
        X2 = float((B * np.abs(sv["x"][s]).max(axis=0) ** 2).sum())
        T = np.diff(np.concatenate([[0.0], e["t"]]))
        for est in (e["Dmin_range"], e["Dmin_samples"]):
            rnd = 8 * np.finfo(float).eps * np.sqrt(X2 * est / np.maximum(T, 1e-300))
            assert np.all(est <= e["D"] * (1 + 1e-12) + rnd + 1e-18)
        if cfg["pspm"]["enabled"]:
            check_credits(res, s)
        paid = e["charge"] - e["debt"]
        assert np.all(paid >= 0.0) and np.all(e["Dmin_prev"] >= -e["charge"] * (1 + 1e-12))
        if held_mode and cfg["pspm"]["enabled"]:
            # Dmin_held is what the held control dissipated over the interval: recomputed from
            # the readings, the ybar and the saturated force of the servo log
            H = held_per_interval(res, s)
            hscale = 1e-12 + 1e-9 * (np.abs(H) + raw + e["charge"])
            if not np.any(np.asarray(cfg[side]["encoder"]) > 0):
                assert np.all(np.abs(e["Dmin_held"] - H) <= hscale)
            # the event harvests min(estimate, held) and first pays the charge: the previous
            # debt plus what the held control gave
            want = np.minimum(raw, np.maximum(e["Dmin_held"], 0.0)) - paid
            assert np.all(np.abs(e["Dmin_prev"] - want) <= hscale)
            prev_debt = np.concatenate([[0.0], e["debt"][:-1]])
            assert np.all(np.abs(e["charge"] - prev_debt - np.maximum(-e["Dmin_held"], 0.0)) <= hscale)
            assert np.all(e["Dmin_prev"] <= np.maximum(e["Dmin_held"], 0.0) + hscale)


def check_credits(res, s):
    """Side s credits at each event exactly the dE of the other side's distinct packets taken
    since its previous event (the first copy's receive tick; duplicates never), from packets.csv."""
    cfg, e, pk = res.config, res.events[s], res.packets
    Ts = 1.0 / cfg["servo_rate"]
    m = (pk["side"] == (2 if s == 0 else 1)) & (pk["arrivals"] > 0)
    t_send, t_arr, dE = pk["t_send"][m], pk["t_arrival"][m], pk["dE"][m]
    tick = np.maximum(np.ceil(t_arr / Ts - 1e-9), np.ceil(t_send / Ts - 1e-9) + 1)
    ev_tick = np.rint(e["t"] / Ts)
    prev = np.concatenate([[-1.0], ev_tick[:-1]])
    want = np.array([dE[(tick > a) & (tick <= b)].sum() for a, b in zip(prev, ev_tick, strict=True)])
    np.testing.assert_allclose(e["dEy"], want, rtol=1e-12, atol=1e-18)


def assert_passive(res):
    """Every controller and the closed loop passive, cumulative and over every window, to
    round-off; with a debt left unpaid, the closed loop's excess stays within that debt."""
    tol = tolerance(res)
    unpaid = float(res.accounting[:, 2].sum())           # largest debts (0 when all paid)
    for s in ((0,) if res.ve is not None else (0, 1)):
        if not res.config["pspm"]["enabled"]:
            break
        assert controller_excess(res, s, windowed=False) <= tol + res.accounting[s, 2]
        assert controller_excess(res, s) <= tol + res.accounting[s, 2], f"side {s + 1}"
    if res.config["pspm"]["enabled"]:
        assert closed_loop_excess(res, windowed=False) <= tol + unpaid
        assert closed_loop_excess(res) <= tol + unpaid


def simulate_overrides(base, overrides):
    return simulate(resolve(base, overrides))


@settings(max_examples=EXAMPLES)
@given(random_config())
def test_random_configs_are_exactly_passive(c):
    """Over the whole config space (light frictionless devices, arms, 1-3 DOF, 250-2000 Hz,
    1-20 ms packets, delays to 2 s, loss, duplication, both D_min modes, echo, the IIR,
    saturation, reservoirs 1e-6..1 J, walls, haptic mode): exact accounting, exact passivity."""
    res = simulate_overrides(*c)
    check_events(res)
    assert_passive(res)
    assert res.accounting[:, 3].max() <= res.accounting[:, 2].max()


@settings(max_examples=EXAMPLES)
@given(random_config(haptic=False, encoder=True))
def test_random_configs_with_encoders(c):
    """Readings rounded to an encoder count: the bound books the worst reading error, the
    closed loop stays passive to within what a reading error can show at one row."""
    res = simulate_overrides(*c)
    check_events(res)
    row = reading_allowance(res)            # 0 without an encoder
    unpaid = res.accounting[:, 2].sum()
    assert closed_loop_excess(res, windowed=False) <= tolerance(res) + row + unpaid
    assert closed_loop_excess(res) <= tolerance(res) + 2 * row + unpaid
    for s in (0, 1):
        assert controller_excess(res, s) <= tolerance(res) + 2 * row + res.accounting[s, 2]


@settings(max_examples=EXAMPLES)
@given(random_config(haptic=False), st.sampled_from(["continuous"]))
def test_continuous_sampling_keeps_the_letter_of_the_paper(c, sampling):
    """pspm.sampling = continuous: the event harvests the D_min estimate whole (the paper's
    letter; the saturation work is still charged), no held bound."""
    base, ov = c
    res = simulate_overrides(base, [*ov, f'pspm.sampling="{sampling}"'])
    for s in (0, 1):
        e = res.events[s]
        raw = e["Dmin_samples"] if res.config["pspm"]["dmin"] == "samples" else e["Dmin_range"]
        paid = e["charge"] - e["debt"]
        if res.config["pspm"]["enabled"]:
            np.testing.assert_allclose(e["Dmin_prev"], raw - paid, rtol=0, atol=1e-15)


# -- runs that really carry a debt ------------------------------------------------------------
# The held spring is active when B < K Ts / 2 (Colgate): at 250 Hz, K = 500 N/m, B = 0.5 N s/m
# each tick it releases 1/2 K dx^2 more than the damper takes.  Tiny reservoirs cannot pay it.
LEAKY = ("servo_rate=250.0", "network.period=0.004", "master.K=500.0", "master.B=0.5", "slave.K=500.0",
         "pspm.allow_active=true",      # refused otherwise: it breaks B >= K T / 2 on purpose
         "slave.B=0.5", "master.friction=0.0", "slave.friction=0.0", "duration=3.0",
         'operator.phases=[{until = 0.5, kind = "shake", amp = 0.01, freq = 3.0}, {until = 9.0, kind = "release"}]')


def test_a_debt_is_charged_logged_and_bounds_the_excess():
    res = simulate_scenario("stabilize", *LEAKY, "master.Ebar=1e-6", "master.E0=1e-6", "slave.Ebar=1e-6",
                            "slave.E0=1e-6")
    e = res.events[0]
    check_events(res)
    assert res.accounting[0, 0] < -1e-2                 # the held control gave ~20 mJ
    assert e["debt"].max() > 1e-5 and (e["debt"] > 0).sum() > 10     # a debt really ran
    # every joule the loop made is a joule still owed
    excess = closed_loop_excess(res, windowed=False)
    assert excess > 1e-5
    assert excess <= res.accounting[:, 2].sum() + tolerance(res)
    m_debt = res.accounting[0, 2]
    assert m_debt == pytest.approx(e["debt"].max(), rel=1e-12)


def test_the_same_leak_drains_a_full_reservoir():
    """With 1 J reservoirs the same active held control is paid for, until the reservoirs are
    empty: PSPM charges what the held control gives, it cannot make B < K Ts / 2 passive
    for ever (the reservoir's energy lets the set-positions move, and the leak grows)."""
    res = simulate_scenario("stabilize", *LEAKY, "master.Ebar=1.0", "master.E0=1.0", "slave.Ebar=1.0",
                            "slave.E0=1.0")
    check_events(res)
    paid = res.accounting[:, 1].sum()
    assert paid > 0.5                                          # most of the 2 J went to the leak
    assert res.servo["E"][0].min() < 1e-6                      # drained
    gave = sum(np.maximum(-e["Dmin_held"], 0.0).sum() for e in res.events)
    assert paid <= gave * (1 + 1e-9)                           # charges are what the held control gave
    excess = closed_loop_excess(res, windowed=False)
    assert excess <= res.accounting[:, 2].sum() + tolerance(res)


# -- regressions ------------------------------------------------------------------------------
def saturation_script(loss):
    # the master is pulled 25 cm in 0.5 s while its set-position lags and the 8 N limit clips
    # tau for ~500 ticks (before saturation was booked, V - V(0) - W reached 0.946 J)
    return (("operator.phases", [{"until": 1.0, "kind": "hold"}, {"until": 1.5, "kind": "move", "target": 0.2},
                                 {"until": 1.51, "kind": "hold"}, {"until": 100.0, "kind": "release"}]),
            "operator.K=190.0", "seed=0", "network.delay.min=0.25", "network.delay.max=0.25", "pspm.echo=false",
            f"network.loss={loss}", "duration=4.0")


@pytest.mark.parametrize("loss", [0.0, 0.95])
@pytest.mark.parametrize("sampling", ["held", "continuous"])
def test_saturation_script(loss, sampling):
    res = simulate_scenario("stabilize", *saturation_script(loss), f'pspm.sampling="{sampling}"')
    assert res.saturated_ticks[0] > 100
    check_events(res)
    if sampling == "held":
        assert_passive(res)


def test_dissipation_sums_match_the_event_log():
    """The loop's running sums (available without logging) equal the sums of the event log."""
    res = simulate_scenario("stabilize", "duration=4.0")
    for s in range(2):
        e = res.events[s]
        want = [e["Dmin_range"].sum(), e["Dmin_samples"].sum(), e["D"].sum()]
        np.testing.assert_allclose(res.dissipation_sums[s], want, rtol=1e-12, atol=1e-15)
        assert 0.0 < want[0] <= want[2] and want[1] <= want[2] * (1 + 1e-9)
        np.testing.assert_allclose(res.accounting[s, 0], held_per_interval(res, s).sum(), rtol=1e-9, atol=1e-15)


def test_release_free_held_is_passive_continuous_is_not():
    """The shipped frictionless release: harvesting what the held control dissipated keeps the
    loop passive to round-off; (5) as if the control were continuous makes energy (the issue
    measured -0.042 J against V(0) = 0.03 J)."""
    held = simulate_scenario("release-free", "duration=15.0")
    cont = simulate_scenario("release-free", "duration=15.0", 'pspm.sampling="continuous"')
    check_events(held)
    assert_passive(held)
    assert closed_loop_excess(cont, windowed=False) > 0.01
    assert controller_excess(cont, 0, windowed=False) > 1e-3
    # what the continuous (5) harvested beyond the held control's real dissipation
    over = sum((e["Dmin_prev"] - np.maximum(e["Dmin_held"], 0)).clip(0).sum() for e in cont.events)
    assert over > 0.01
