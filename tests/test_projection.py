"""The projection of (4): ybar = argmin |y - ybar| s.t. 1/2 |ybar - x|_K^2 <= c.

Checked against brute force on the ellipse boundary (2-D), against random and local searches on
the boundary (n-D), against the KKT conditions y - ybar = lam K (ybar - x), lam >= 0 with the
constraint active, closed form == root find for isotropic K, and feasible y returned exactly.
Tolerances are round-off bounds: a few ulps of the quantities involved.
"""
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pspm.core import project, project_closed_form, project_rootfind, spring_energy

EPS = np.finfo(float).eps


def Q(z, x, K):
    return 0.5 * float(np.sum(K * (z - x) ** 2))


def log_floats(lo, hi):
    """Floats log-uniform in [10**lo, 10**hi]."""
    return st.floats(lo, hi).map(lambda e: 10.0 ** e)


@st.composite
def infeasible_problem(draw, n=None, iso=False):
    """(y, x, K, c) with y strictly outside the ellipsoid (Q(y) = rho c, rho > 1), c > 0."""
    n = draw(st.integers(1, 5)) if n is None else n
    if iso:
        K = np.full(n, draw(log_floats(-1, 3)))
    else:
        K = np.array(draw(st.lists(log_floats(-1, 3), min_size=n, max_size=n)))
    x = np.array(draw(st.lists(st.floats(-1, 1), min_size=n, max_size=n)))
    d = np.array(draw(st.lists(st.floats(-1, 1), min_size=n, max_size=n)))
    assume(np.abs(d).max() > 1e-3)
    c = draw(log_floats(-6, 1))
    rho = 1.0 + draw(log_floats(-9, 6))
    y = x + d * np.sqrt(rho * c / Q(d, 0.0 * d, K))
    assume(Q(y, x, K) > c * (1 + 1e-12))
    return y, x, K, c


def roundoff_Q(z, x, K):
    """Bound on the rounding error of Q(z) from the rounding of z's entries (and of z - x)."""
    return 4 * EPS * float(np.sum(K * np.abs(z - x) * (np.abs(z) + np.abs(x))))


def check_kkt_and_active(y, x, K, c, ybar):
    """KKT of (4) with the constraint active, to round-off."""
    # constraint active: Q(ybar) = c (relative 1e-12, plus the rounding of ybar's entries)
    assert abs(Q(ybar, x, K) - c) <= 1e-12 * c + roundoff_Q(ybar, x, K)
    # stationarity y - ybar = lam K (ybar - x), lam >= 0 (lam: least squares on the ray)
    g, r = K * (ybar - x), y - ybar
    lam = float(r @ g / (g @ g))
    assert lam >= 0.0
    scale = (np.abs(x).max() + np.abs(y).max() + np.abs(ybar).max()) * (1.0 + lam * K.max())
    assert np.abs(r - lam * g).max() <= 64 * EPS * scale


def golden_min(f, a, b, iters=120):
    """Local minimum of f on [a, b] by golden-section search: (argmin, min)."""
    g = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return (c, fc) if fc < fd else (d, fd)


@settings(max_examples=200, deadline=None)
@given(infeasible_problem(n=2))
def test_projection_2d_matches_brute_force(prob):
    """2-D: nearest point of the densely sampled, then refined, ellipse boundary."""
    y, x, K, c = prob
    ybar = np.empty(2)
    assert not project(y, x, K, c, ybar)
    r = np.sqrt(2.0 * c / K)                                  # semi-axes of the ellipse

    def dist(th):
        return float(np.hypot(x[0] + r[0] * np.cos(th) - y[0], x[1] + r[1] * np.sin(th) - y[1]))

    th = np.linspace(0.0, 2.0 * np.pi, 20001)
    dd = np.hypot(x[0] + r[0] * np.cos(th) - y[0], x[1] + r[1] * np.sin(th) - y[1])
    i = int(np.argmin(dd))
    step = th[1] - th[0]
    _, brute = golden_min(dist, th[i] - step, th[i] + step)
    brute = min(brute, float(dd[i]))
    got = float(np.linalg.norm(ybar - y))
    # any boundary point is at least as far as the projection (ybar feasible: see KKT check)
    assert got <= brute + 1e-12 * (brute + r.max()) + 8 * EPS * (np.abs(y).max() + np.abs(x).max())
    check_kkt_and_active(y, x, K, c, ybar)


@settings(max_examples=150, deadline=None)
@given(infeasible_problem(), st.integers(0, 2 ** 32 - 1))
def test_projection_nd_beats_boundary_samples(prob, seed):
    """n-D: no random boundary point, and no point of the boundary near ybar, is closer to y."""
    y, x, K, c = prob
    n = len(y)
    ybar = np.empty(n)
    assert not project(y, x, K, c, ybar)
    check_kkt_and_active(y, x, K, c, ybar)
    rng = np.random.default_rng(seed)
    r = np.sqrt(2.0 * c / K)
    # boundary points x + r * u, |u| = 1: uniform directions and small perturbations of ybar's
    u0 = (ybar - x) / r
    u = np.vstack([rng.normal(size=(4000, n)),
                   u0 + 10.0 ** rng.uniform(-8, -1, (4000, 1)) * rng.normal(size=(4000, n))])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    z = x + r * u
    got = float(np.linalg.norm(ybar - y))
    tol = 8 * EPS * (np.abs(y).max() + np.abs(x).max() + r.max()) * (1 + n)
    assert np.linalg.norm(z - y, axis=1).min() >= got - tol


@settings(max_examples=200, deadline=None)
@given(infeasible_problem(), st.booleans())
def test_rootfind_kkt(prob, through_project):
    """project_rootfind (any diagonal K) satisfies KKT with the constraint active."""
    y, x, K, c = prob
    ybar = np.full(len(y), np.nan)
    if through_project:
        assert not project(y, x, K, c, ybar)
    else:
        project_rootfind(y, x, K, c, ybar)
    assert np.all(np.isfinite(ybar))
    check_kkt_and_active(y, x, K, c, ybar)


@settings(max_examples=200, deadline=None)
@given(infeasible_problem(iso=True))
def test_closed_form_equals_rootfind_isotropic(prob):
    y, x, K, c = prob
    a, b = np.empty(len(y)), np.empty(len(y))
    project_closed_form(y, x, K, c, a)
    project_rootfind(y, x, K, c, b)
    scale = np.abs(x).max() + np.abs(y - x).max()
    assert np.abs(a - b).max() <= 1e-12 * scale
    check_kkt_and_active(y, x, K, c, a)


@st.composite
def feasible_problem(draw):
    n = draw(st.integers(1, 5))
    K = np.array(draw(st.lists(log_floats(-1, 3), min_size=n, max_size=n)))
    x = np.array(draw(st.lists(st.floats(-1, 1), min_size=n, max_size=n)))
    y = np.array(draw(st.lists(st.floats(-1, 1), min_size=n, max_size=n)))
    slack = draw(st.sampled_from([0.0, 1e-12, 1.0]))      # on the boundary, just inside, inside
    c = Q(y, x, K) * (1.0 + slack) + draw(st.sampled_from([0.0, 1e-6]))
    return y, x, K, c


@settings(max_examples=200, deadline=None)
@given(feasible_problem())
def test_feasible_y_returned_exactly(prob):
    y, x, K, c = prob
    assume(spring_energy(x, y, K) <= c)     # Q here is numpy's sum: may differ in the last ulp
    out = np.full(len(y), np.nan)
    assert project(y, x, K, c, out)
    assert np.array_equal(out, y)


def test_feasible_center_and_zero_budget():
    x = np.array([0.1, -0.2])
    K = np.array([100.0, 50.0])
    out = np.empty(2)
    # y = x is feasible even with no energy at all
    assert project(x.copy(), x, K, 0.0, out)
    assert np.array_equal(out, x)
    # infeasible y, no energy: the feasible set is the point x
    y = np.array([0.3, 0.4])
    assert not project(y, x, K, 0.0, out)
    assert np.array_equal(out, x)


@pytest.mark.parametrize("K", [[100.0], [100.0, 100.0, 100.0], [100.0, 1.0, 1e3]])
def test_projection_known_1d_and_axis_case(K):
    """Along a coordinate axis the projection is known in closed form: x + sign sqrt(2c/K_i)."""
    K = np.array(K)
    n = len(K)
    x = np.linspace(-0.1, 0.1, n)
    c = 0.01
    for i in range(n):
        y = x.copy()
        y[i] += 1.0
        out = np.empty(n)
        assert not project(y, x, K, c, out)
        want = x.copy()
        want[i] += np.sqrt(2 * c / K[i])
        assert np.abs(out - want).max() <= 1e-14


def test_rootfind_tiny_budget():
    """Regression: for c / Q(y) below ~1e-200 the Newton derivative underflowed to 0 and the
    root find stopped at the bracket's left end, outside the ellipsoid; it now bisects."""
    y, x, K, c = np.array([0.0, 0.0, 0.0625]), np.zeros(3), np.array([1.0, 10.0, 1.0]), 1e-240
    out = np.empty(3)
    project_rootfind(y, x, K, c, out)
    assert Q(out, x, K) <= c * (1 + 1e-12)
