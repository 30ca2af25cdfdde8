"""``tdpa.kind = "rkh"``: the passivity observer and controller of Ryu, Kwon & Hannaford at the port
of a servo-rate wall (``coupling.rkh``, ``pspm.sim.wall``)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.analysis import compute_metrics
from pspm.coupling.rkh import rkh_force
from pspm.scenarios import resolve
from pspm.sim import simulate

PUSH = [{"until": 0.2, "kind": "hold"}, {"until": 3.0, "kind": "push", "force": 2.0}]


def run(method, velocity="backward", phases=None):
    ov = [("master.friction", 2.0), ("wall.K", 20000.0), ("duration", 3.0), ("master.force_limit", 1000.0),
          ("pspm.allow_active", True), ("master.velocity", velocity)]
    if phases is not None:
        ov.append(("operator.phases", phases))
    if method == "tdpa":
        ov.append(("tdpa.kind", "rkh"))
    return simulate(resolve("haptic-wall", ov, method=method), method)


@pytest.mark.parametrize("velocity", ["backward", "exact"])
@pytest.mark.parametrize("phases", [None, PUSH], ids=["hand", "push"])
def test_observed_energy_never_negative_and_the_stiff_wall_settles(velocity, phases):
    """K = 20,000 N/m at 1 kHz on b = 2 N s/m (K T / 2 = 10 > b): the plain wall bounces the device
    off in a growing limit cycle; with the PO/PC E_obs >= 0 at every sample and the contact settles."""
    pd, rkh = run("pd", velocity, phases), run("tdpa", velocity, phases)
    eo = rkh.method_log["table"]["E_obs"]
    assert eo.min() >= -1e-15 * max(1.0, np.abs(eo).max())
    assert rkh.method_log["totals"]["pc_ticks"][0] > 0
    t = pd.t
    late = t > 2.0
    x_pd, x_rkh = pd.servo["x"][0][:, 0], rkh.servo["x"][0][:, 0]
    assert np.ptp(x_pd[late]) > 1e-3                     # the plain wall: a sustained bouncing of mm
    assert np.ptp(x_rkh[late]) < 0.1 * np.ptp(x_pd[late])
    assert np.ptp(x_rkh[t > 2.5]) < np.ptp(x_rkh[(t > 1.0) & (t < 1.5)])     # and it keeps settling
    assert np.max(x_rkh) <= np.max(x_pd) + 1e-12
    m = compute_metrics(rkh)
    assert np.isfinite(m["passivity_margin_windowed"])


@settings(max_examples=200, deadline=None)
@given(e=st.floats(-1.0, 1.0), tau=st.floats(-50.0, 50.0), v=st.floats(-1.0, 1.0).filter(lambda v: v == 0 or abs(v) > 1e-6),
       T=st.sampled_from([1e-4, 1e-3, 4e-3]))
def test_pc_zeroes_a_negative_observation_in_the_same_sample(e, tau, v, T):
    dsc = np.array([e])
    t = np.array([tau])
    vv = np.array([v])
    a = rkh_force(dsc, 0, t, vv, T)
    after = e - t[0] * v * T
    assert a >= 0.0
    if e - tau * v * T >= 0.0 or v == 0.0:        # nothing to take back, or nothing flows
        assert a == 0.0 and t[0] == tau
    else:
        assert after == pytest.approx(0.0, abs=1e-12 * max(1.0, abs(e)))


def test_rkh_is_a_wall_mode_method_only():
    from pspm.scenarios import ConfigError

    with pytest.raises(ConfigError, match="^tdpa.kind:"):
        resolve("haptic-wall", [], method="tdpa")
    cfg = resolve("haptic-wall", [("tdpa.kind", "rkh")], method="tdpa")
    assert cfg["tdpa"]["kind"] == "rkh"
    assert "kind" not in resolve("contact", [], method="tdpa")["tdpa"]


def zrun(method, K):
    """A Z-width point (``pspm zwidth``'s standard excitation) of haptic-wall at wall.K = K, B = 0."""
    from pspm.sweep.methods import METHODS as SWEEP
    from pspm.sweep.zwidth import T_END, standard_excitation

    ov = [("wall.K", K), ("pspm.allow_active", True), ("operator.phases", standard_excitation(0.0, 1)),
          ("duration", T_END)]
    if method == "tdpa":
        ov.append(("tdpa.kind", "rkh"))
    res = simulate(resolve("haptic-wall", ov, method=method), method)
    return res, SWEEP[method].metrics(res)


@pytest.mark.parametrize("K", [1414.0, 2000.0, 3800.0])
def test_rkh_is_as_passive_as_the_plain_wall_below_colgates_bound(K):
    """Below K = 2 b / T = 4000 N/m the plain wall is passive; RKH's PC only adds its damper, whose
    backward-difference sample pushes along the motion at a reversal (it gives back part of what
    it took): with what it took stored (``metrics.pc_bank``) its margin is >= pd's on every window
    (it flagged 32-540 nJ over single ticks before, K = 1414 .. 3800 N/m), and E_obs >= 0."""
    from pspm.analysis.metrics import pc_bank

    pd, mp = zrun("pd", K)
    rkh, mr = zrun("tdpa", K)
    tol = mr["passivity_tolerance"]
    assert mp["passivity_margin_windowed"] >= -mp["passivity_tolerance"]
    assert mr["passivity_margin_windowed"] >= -tol
    assert rkh.method_log["totals"]["pc_ticks"][0] > 0          # the PC acted
    eo = rkh.method_log["table"]["E_obs"]
    assert eo.min() >= -1e-15 * max(1.0, np.abs(eo).max())
    assert pc_bank(rkh).min() >= -tol
    assert compute_metrics(rkh)["passivity_margin_windowed"] == mr["passivity_margin_windowed"]


def test_a_pc_that_gives_back_more_than_it_took_is_caught():
    """The bank below 0 is energy made since t = 0: a controller whose damper pushed along the
    motion (its force logged as taken by a damper of the opposite sign) must read NOT passive;
    and without the bank the margin flags the reversals of a correct PC (the old storage)."""
    from pspm.analysis import metrics

    rkh, _ = zrun("tdpa", 2000.0)
    tol = metrics.windowed_passivity(rkh)["passivity_tolerance"]
    assert metrics.windowed_passivity(rkh)["passivity_margin_windowed"] >= -tol
    rkh.method_log["table"]["alpha"] = -rkh.method_log["table"]["alpha"]     # the same force, a damper reversed
    assert metrics.pc_bank(rkh).min() < -1e-6
    assert metrics.windowed_passivity(rkh)["passivity_margin_windowed"] < -1e-6
