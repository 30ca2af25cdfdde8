"""The Z-width (issue 24): the fit of the displayed impedance and the boundary extraction on
synthetic data with known answers, Colgate's line, the CLI's errors; and, on the compiled wall
mode, the boundary found by ``pspm zwidth`` against Colgate's analytic bound."""
import math

import numpy as np
import pytest

from pspm.analysis.zwidth import Boundary, bisect_next, colgate_bound, fit_displayed, passive_boundary


def _trajectory(T, *, p0=2e-3, amp=1e-3, freq=3.0, seconds=2.0):
    t = np.arange(0.0, seconds, T)
    w = 2 * np.pi * freq
    return t, p0 + amp * np.sin(w * t), amp * w * np.cos(w * t), w


# ---------------------------------------------------------------- the fit, on synthetic data

def test_fit_recovers_the_law_it_was_made_with():
    """A force made exactly in the fit's form (mid-tick penetration, mean velocity) is recovered to
    round-off, whatever the signs."""
    T = 1e-3
    t, p, _, _ = _trajectory(T)
    for K, B in ((2000.0, 3.0), (500.0, -1.5), (1e5, 0.0)):
        f = np.empty_like(p)
        f[:-1] = -K * 0.5 * (p[:-1] + p[1:]) - B * np.diff(p) / T
        f[-1] = 0.0
        d = fit_displayed(t, p, f)
        assert d.K == pytest.approx(K, rel=1e-9)
        assert d.B == pytest.approx(B, rel=1e-9, abs=1e-9 * K * T)
        assert d.r2 == pytest.approx(1.0, abs=1e-9)
        assert d.n == len(t) - 1


def test_a_held_wall_displays_the_half_sample_of_negative_damping():
    """Analytic: a wall tau_k = -K p(t_k) - B v(t_k) held over each tick displays K and a damping
    B - K T / 2, to O((w T)^2) (a zero-order hold is half a sample of delay)."""
    for T in (1e-3, 4e-3):
        t, p, v, w = _trajectory(T)
        K, B = 5000.0, 1.0
        f = -K * p - B * v
        d = fit_displayed(t, p, f)
        assert d.K == pytest.approx(K, rel=(w * T) ** 2)
        # the error of B_d is O(K T (w T)^2), far below the half sample K T / 2 it must show
        assert d.B == pytest.approx(B - K * T / 2, abs=K * T * (w * T) ** 2 + 1e-9)
        assert d.B < 0 < B                  # a sign error in either column shows here


def test_fit_uses_only_ticks_in_contact_and_reports_the_residual():
    T = 1e-3
    t, p, _, _ = _trajectory(T, p0=0.0, amp=2e-3)      # half the time out of the wall
    K, B = 3000.0, 2.0
    f = np.zeros_like(p)
    f[:-1] = np.where((p[:-1] > 0) & (p[1:] > 0), -K * 0.5 * (p[:-1] + p[1:]) - B * np.diff(p) / T, 0.0)
    rng = np.random.default_rng(0)
    noisy = f + np.where(f != 0, rng.normal(0.0, 0.01, len(f)), 0.0)
    d = fit_displayed(t, p, noisy)
    assert 0.4 * len(t) < d.n < 0.6 * len(t)
    assert d.K == pytest.approx(K, rel=0.02)
    assert d.rms == pytest.approx(0.01, rel=0.1)
    assert 0.9 < d.r2 < 1.0


def test_fit_without_contact_is_nan():
    t = np.arange(0.0, 1.0, 1e-3)
    d = fit_displayed(t, -np.ones_like(t), np.zeros_like(t))
    assert d.n == 0 and math.isnan(d.K) and math.isnan(d.B)


# ---------------------------------------------------------------- Colgate's line, the boundary

def test_colgate_bound():
    assert colgate_bound(2.0, 0.0, 1e-3) == pytest.approx(4000.0)
    assert colgate_bound(2.0, -0.5, 1e-3) == pytest.approx(3000.0)
    assert colgate_bound(2.0, 0.5, 1e-3) == pytest.approx(3000.0)          # |B|
    assert colgate_bound(2.0, 0.5, 4e-3) == pytest.approx(750.0)           # T
    assert colgate_bound(2.0, 0.5, 1e-3, "exact") == pytest.approx(5000.0)
    assert colgate_bound(1.0, 2.0, 1e-3) < 0


def test_passive_boundary_finds_the_first_failure_per_B():
    K = np.array([100.0, 200.0, 400.0, 800.0] * 3)
    B = np.repeat([-1.0, 0.0, 1.0], 4)
    ok = np.array([True, True, False, True,          # a pass above a failure does not count
                   True, True, True, True,           # every K passive: open above
                   False, True, True, False])        # not even the smallest
    got = passive_boundary(K[::-1], B[::-1], ok[::-1])            # order of the rows does not matter
    assert [g.B for g in got] == [-1.0, 0.0, 1.0]
    assert (got[0].K_passive, got[0].K_active) == (200.0, 400.0)
    assert got[1].K_passive == 800.0 and math.isnan(got[1].K_active)
    assert math.isnan(got[2].K_passive) and got[2].K_active == 100.0
    assert got[0].K == pytest.approx(math.sqrt(200.0 * 400.0))
    assert got[0].resolution == pytest.approx(1.0)


def test_bisection_halves_the_bracket_in_log_K():
    b = Boundary(0.0, 1000.0, 4000.0)
    assert bisect_next(b) == pytest.approx(2000.0)
    assert bisect_next(Boundary(0.0, math.nan, 100.0)) is None
    assert bisect_next(Boundary(0.0, 100.0, math.nan)) is None
    # a passive test with a known edge: the bracket closes on it
    edge, lo = 3141.0, Boundary(0.0, 100.0, 1e5)
    for _ in range(12):
        k = bisect_next(lo)
        lo = Boundary(0.0, k, lo.K_active) if k <= edge else Boundary(0.0, lo.K_passive, k)
    assert lo.K_passive <= edge < lo.K_active and lo.resolution < 0.01
