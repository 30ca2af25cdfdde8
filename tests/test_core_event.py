"""The driver's event (``pspm.core.event``): the charge paid first (``pay_charge``), then
Algorithm 1; and the sampled-data harvest (``pspm.core.sampled``).

A charge (a debt: energy the held control or a saturated actuator put in) is paid out of what
the event holds, E(k-1) + dEy + D_min(k-1) + the coupling spring's 1/2|x - ybar(k-1)|_K^2, and
only up to that: then (4) is still feasible (ybar = x at worst), E(k) >= 0, and what is not
paid stays a debt for the next events.  The expected values here are computed by hand from
those definitions, not by the code under test.
"""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.core import (
    SAMPLING_CONTINUOUS,
    SAMPLING_HELD,
    charge_due,
    event,
    force_change_bound,
    harvest,
    held_dissipation,
    pay_charge,
)

K = np.array([100.0])


def run_event(charge, E_prev=0.01, dEy=0.002, Dmin=0.003, x=0.01, ybar_prev=0.0, y=0.05, Ebar=0.03):
    ybar = np.zeros(1)
    E, dEx, dEd, dP, Dmin_used, paid = event(True, np.array([y]), np.array([x]), np.array([ybar_prev]), K, E_prev,
                                             dEy, Dmin, charge, Ebar, True, ybar)
    return E, dEx, dEd, dP, Dmin_used, paid, ybar[0]


def test_pay_charge_pays_what_the_event_holds_and_no_more():
    # the event holds E + dEy + Dmin + 1/2 K (x - ybar_prev)^2 = 0.01 + 0.002 + 0.003 + 0.005
    held = 0.01 + 0.002 + 0.003 + 0.5 * 100.0 * 0.01 ** 2
    x, yb = np.array([0.01]), np.array([0.0])
    assert pay_charge(0.004, 0.01, 0.002, 0.003, x, yb, K) == pytest.approx(0.004, rel=1e-15)
    assert pay_charge(1.0, 0.01, 0.002, 0.003, x, yb, K) == pytest.approx(held, rel=1e-15)
    assert pay_charge(held, 0.01, 0.002, 0.003, x, yb, K) == pytest.approx(held, rel=1e-15)
    assert pay_charge(0.0, 0.01, 0.002, 0.003, x, yb, K) == 0.0
    assert pay_charge(-1.0, 0.01, 0.002, 0.003, x, yb, K) == 0.0
    assert pay_charge(1.0, 0.0, 0.0, 0.0, yb, yb, K) == 0.0          # nothing held: nothing paid


def test_event_pays_a_charge_within_what_it_holds():
    E, dEx, dEd, dP, Dmin_used, paid, ybar = run_event(0.004)
    assert paid == pytest.approx(0.004, rel=1e-15)
    assert Dmin_used == pytest.approx(0.003 - 0.004, rel=1e-12)      # paid out of D_min first
    # the rest of Algorithm 1 with D_min - paid: E = E_prev + dEy + Dmin_used - dP, y feasible?
    avail = 0.01 + 0.002 - 0.001 + 0.5 * 100.0 * 0.01 ** 2
    want_P = 0.5 * 100.0 * (0.01 - 0.05) ** 2                         # y = 0.05 costs 0.08 J: too much
    assert want_P > avail
    assert E == pytest.approx(0.0, abs=1e-16) and ybar != 0.05
    assert 0.5 * 100.0 * (0.01 - ybar) ** 2 == pytest.approx(avail, rel=1e-12)
    assert E == pytest.approx(0.01 + 0.002 + Dmin_used - dP - dEx - dEd, abs=1e-15)


def test_event_charge_above_what_it_holds_pays_exactly_that_and_empties_the_spring():
    held = 0.01 + 0.002 + 0.003 + 0.5 * 100.0 * 0.01 ** 2
    E, dEx, dEd, dP, Dmin_used, paid, ybar = run_event(0.5)
    assert paid == pytest.approx(held, rel=1e-15)                     # what it holds, no more
    assert 0.5 - paid == pytest.approx(0.5 - held)                    # the rest: a debt (driver's)
    assert E == 0.0 and dEx == 0.0 and dEd == 0.0
    assert ybar == pytest.approx(0.01, abs=1e-15)                     # ybar = x: the spring paid too
    assert E >= 0.0


def test_event_disabled_is_plain_coupling():
    ybar = np.zeros(1)
    out = event(False, np.array([0.05]), np.array([0.01]), np.array([0.0]), K, 0.02, 0.01, 0.003, 0.4, 0.03,
                True, ybar)
    E, dEx, dEd, dP, Dmin_used, paid = out
    assert (E, dEx, dEd, Dmin_used, paid) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert ybar[0] == 0.05
    assert dP == pytest.approx(0.5 * 100.0 * ((0.01 - 0.05) ** 2 - 0.01 ** 2), rel=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(0.0, 0.1), st.floats(0.0, 0.1), st.floats(0.0, 0.1),
       st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-0.1, 0.1), st.floats(1e-4, 0.1))
def test_event_with_any_charge(charge, E_prev, dEy, Dmin, x, ybar_prev, y, Ebar):
    E_prev = min(E_prev, Ebar)
    E, dEx, dEd, dP, Dmin_used, paid, ybar = run_event(charge, E_prev, dEy, Dmin, x, ybar_prev, y, Ebar)
    held = E_prev + dEy + Dmin + 0.5 * 100.0 * (x - ybar_prev) ** 2
    assert 0.0 <= paid <= charge + 1e-18 and paid <= held * (1 + 1e-12) + 1e-18
    assert paid == pytest.approx(min(charge, held), rel=1e-12, abs=1e-18)
    assert Dmin_used == pytest.approx(Dmin - paid, rel=1e-12, abs=1e-18)
    assert 0.0 <= E <= Ebar
    scale = held + abs(dP) + Ebar + charge
    assert abs(E - (E_prev + dEy + Dmin_used - dP - dEx - dEd)) <= 1e-12 * scale
    if charge >= held * (1 + 1e-9):
        assert E <= 1e-12 * scale and 0.5 * 100.0 * (ybar - x) ** 2 <= 1e-12 * scale   # the spring paid too


# -- the sampled-data accounting ---------------------------------------------------------------

def test_held_dissipation_by_hand():
    """tau = -B v - K (x - ybar) held while x moves from x0 to x1: B v dx - 1/2 K dx^2."""
    B, Kk, v, x0, x1, yb = 5.0, 100.0, 0.2, 0.01, 0.0102, -0.02
    tau = np.array([-B * v - Kk * (x0 - yb)])
    h = held_dissipation(tau, np.array([x0]), np.array([x1]), np.array([yb]), np.array([Kk]))
    dx = x1 - x0
    assert h == pytest.approx(B * v * dx - 0.5 * Kk * dx * dx, rel=1e-12)
    # a saturated force: -tau_sat dx - d(1/2 K (x - ybar)^2)
    ts = np.array([-1.0])
    h = held_dissipation(ts, np.array([x0]), np.array([x1]), np.array([yb]), np.array([Kk]))
    assert h == pytest.approx(1.0 * dx - 0.5 * Kk * ((x1 - yb) ** 2 - (x0 - yb) ** 2), rel=1e-12)
    # at rest nothing; starting from rest against a displaced spring: the held zero force
    # lets the spring store 1/2 K dx^2 for nothing (the sampled-spring leak)
    z = np.zeros(1)
    assert held_dissipation(z, z, z, z, np.array([Kk])) == 0.0
    assert held_dissipation(z, z, np.array([1e-3]), z, np.array([Kk])) == pytest.approx(-0.5 * Kk * 1e-6)


def test_force_change_bound_by_hand():
    eps = np.array([5e-5, 0.0, 1e-4])
    t1, t0 = np.array([1.0, -2.0, 0.5]), np.array([0.2, 3.0, 1.5])
    assert force_change_bound(t1, t0, eps) == pytest.approx(5e-5 * 0.8 + 1e-4 * 1.0, rel=1e-14)
    assert force_change_bound(t1, t1, eps) == 0.0


@pytest.mark.parametrize("D_est,H,debt,want", [
    (0.3, 0.5, 0.0, (0.3, 0.0)),          # the estimate below the held bound: the estimate
    (0.3, 0.1, 0.0, (0.1, 0.0)),          # never more than the held control dissipated
    (0.3, 0.1, 0.05, (0.1, 0.05)),        # an earlier debt stays due
    (0.3, -0.2, 0.0, (0.0, 0.2)),         # the held control gave energy: a charge
    (0.3, -0.2, 0.05, (0.0, 0.25)),
    (0.0, 0.0, 0.0, (0.0, 0.0)),
])
def test_harvest_held(D_est, H, debt, want):
    assert harvest(SAMPLING_HELD, D_est, H, debt) == pytest.approx(want, abs=1e-15)


def test_harvest_continuous_is_the_estimate():
    assert harvest(SAMPLING_CONTINUOUS, 0.3, -0.2, 0.05) == (0.3, 0.05)
    assert harvest(SAMPLING_CONTINUOUS, 0.3, 0.1, 0.0) == (0.3, 0.0)


def test_charge_due():
    assert charge_due(SAMPLING_HELD, -1e-9, 0.0) and charge_due(SAMPLING_HELD, 1.0, 1e-9)
    assert not charge_due(SAMPLING_HELD, 0.0, 0.0) and not charge_due(SAMPLING_HELD, 1.0, 0.0)
    assert not charge_due(SAMPLING_CONTINUOUS, -1.0, 0.0) and charge_due(SAMPLING_CONTINUOUS, -1.0, 1e-9)


# -- the D_min bounds (5) with a reading error: never more than the true motion can prove -------
def test_dmin_bounds_shrink_each_axis_by_two_reading_errors():
    """(5) and the samples bound use the displacement read less 2 eps per axis, and nothing where
    the motion read is within 2 eps (it may be none at all)."""
    from pspm.core.pspm import dmin_range, interval_track

    B, eps, dt = np.array([5.0, 2.0]), np.array([1e-4, 5e-5]), 0.004
    xmax, xmin = np.array([0.0105, 0.002]), np.array([0.01, 0.00195])      # ranges 5e-4 and 5e-5 < 2 eps
    assert dmin_range(B, xmax, xmin, dt, eps) == pytest.approx(5.0 * (5e-4 - 2e-4) ** 2 / dt, rel=1e-12)
    assert dmin_range(B, xmax, xmin, dt, np.zeros(2)) == pytest.approx(
        (5.0 * 5e-4 ** 2 + 2.0 * 5e-5 ** 2) / dt, rel=1e-12)
    hi, lo = np.array([0.0, 0.0]), np.array([0.0, 0.0])
    s = interval_track(np.array([3e-4, -8e-5]), np.zeros(2), B, dt, hi, lo, eps)
    assert s == pytest.approx(5.0 * (3e-4 - 2e-4) ** 2 / dt, rel=1e-12)              # axis 1: |dx| < 2 eps
    assert list(hi) == [3e-4, 0.0] and list(lo) == [0.0, -8e-5]
    assert interval_track(np.array([1e-4, 0.0]), np.zeros(2), B, dt, hi, lo, eps) == 0.0
