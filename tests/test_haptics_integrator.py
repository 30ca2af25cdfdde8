"""The VE proxy: the passive integrator (7) and the discrete-gradient wall.

Tolerances are at round-off relative to the energy (or force) scale of the step.  That scale
includes the energy resolution of the positions themselves: a position stored at magnitude |x|
is known to eps |x|, which moves the step's energies by ~ stiffness * |x| * |d| (d = x1 - x0),
so ``_step_scale`` adds that term next to the magnitudes of the balance's own terms.
"""
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.haptics import proxy_step, proxy_step_wall, step_dissipation, ve_step, wall_potential

RTOL = 1e-12
SETTINGS = settings(max_examples=200, deadline=None)

mass = st.floats(1e-4, 10.0)
damp = st.floats(0.0, 50.0)
stiff = st.floats(0.0, 2e3)
pos = st.floats(-0.1, 0.1)
vel = st.floats(-5.0, 5.0)
force = st.floats(-50.0, 50.0)
step_T = st.floats(1e-3, 0.1)
seeds = st.integers(0, 2**32 - 1)


def _U(x, s, w_x, w_K):
    """Wall potential written out independently of the package [J]."""
    p = s * (x - w_x)
    return 0.5 * w_K * p * p if p > 0.0 else 0.0


def _residuals(M2, B2, K2, ybar, x0, v0, T, f, x1, v1):
    """Residuals of both lines of (7) and their round-off scales."""
    vhat = 0.5 * (v1 + v0)
    terms = (M2 * (v1 - v0) / T, B2 * vhat, K2 * (0.5 * (x1 + x0) - ybar), -f)
    a = 2.0 * M2 / T**2 + B2 / T + K2
    r1 = sum(terms)
    s1 = sum(abs(t) for t in terms) + a * (abs(x0) + abs(x1) + abs(ybar))
    r2 = vhat - (x1 - x0) / T
    s2 = abs(v0) + abs(v1) + (abs(x0) + abs(x1)) / T
    return r1, s1, r2, s2


def _balance(M2, B2, K2, ybar, x0, v0, T, f, x1, v1, stiff_extra=0.0):
    """Defect of the discrete energy balance of a step and its round-off scale [J]."""
    vhat = 0.5 * (v1 + v0)
    dK = 0.5 * M2 * (v1**2 - v0**2)
    dP = 0.5 * K2 * ((x1 - ybar) ** 2 - (x0 - ybar) ** 2)
    work = f * vhat * T
    diss = B2 * vhat**2 * T
    defect = dK + dP - (work - diss)
    return defect, _step_scale(M2, B2, K2, ybar, x0, v0, T, f, x1, v1, stiff_extra)


def _step_scale(M2, B2, K2, ybar, x0, v0, T, f, x1, v1, stiff_extra=0.0):
    d = x1 - x0
    vhat = 0.5 * (v1 + v0)
    a = 2.0 * M2 / T**2 + B2 / T + K2 + stiff_extra
    mag = abs(x0) + abs(x1) + abs(ybar)
    return (0.5 * M2 * (v0**2 + v1**2) + 0.5 * K2 * ((x1 - ybar) ** 2 + (x0 - ybar) ** 2)
            + abs(f * vhat * T) + B2 * vhat**2 * T + a * mag * abs(d)
            + K2 * mag * (abs(x0 - ybar) + abs(x1 - ybar)))


# --------------------------------------------------------------------------- proxy_step


@SETTINGS
@given(mass, damp, stiff, pos, pos, vel, step_T, force)
def test_proxy_step_equals_linear_solve(M2, B2, K2, ybar, x0, v0, T, f):
    # (7) as a 2x2 linear system in (x1, v1).
    A = np.array([[K2 / 2.0, M2 / T + B2 / 2.0],
                  [-1.0 / T, 0.5]])
    rhs = np.array([f + M2 * v0 / T - B2 * v0 / 2.0 - K2 * x0 / 2.0 + K2 * ybar,
                    -x0 / T - v0 / 2.0])
    x1_ref, v1_ref = np.linalg.solve(A, rhs)
    x1, v1 = proxy_step(M2, B2, K2, ybar, x0, v0, T, f)
    # The solve's error is ~ cond(A) eps on the scale of the state.
    tol = 1e-12 * np.linalg.cond(A) * (abs(x0) + abs(x1_ref) + abs(ybar)
                                       + T * (abs(v0) + abs(v1_ref)) + abs(f) * T**2 / M2) + 1e-300
    assert abs(x1 - x1_ref) <= tol
    assert abs(v1 - v1_ref) * T <= tol


@SETTINGS
@given(mass, damp, stiff, seeds, st.integers(1, 60))
def test_proxy_step_energy_balance_and_residuals(M2, B2, K2, seed, N):
    rng = np.random.default_rng(seed)
    x, v = rng.uniform(-0.1, 0.1), rng.uniform(-1.0, 1.0)
    for _ in range(N):
        T = rng.uniform(1e-3, 0.1)
        ybar = rng.uniform(-0.1, 0.1)
        f = rng.uniform(-20.0, 20.0)
        x1, v1 = proxy_step(M2, B2, K2, ybar, x, v, T, f)
        r1, s1, r2, s2 = _residuals(M2, B2, K2, ybar, x, v, T, f, x1, v1)
        assert abs(r1) <= RTOL * s1
        assert abs(r2) <= RTOL * s2
        defect, scale = _balance(M2, B2, K2, ybar, x, v, T, f, x1, v1)
        assert abs(defect) <= RTOL * scale
        x, v = x1, v1


# --------------------------------------------------------------------------- the wall


def _drive(seed, w_K, w_B, side, N=300, M2=1e-3, B2=5.0, K2=500.0, w_x=0.01):
    """Random trajectory into and out of the wall: ybar hops between free space and up to
    30 mm inside, T in [0.01, 0.05] s, a random external force.  Returns per-step records."""
    rng = np.random.default_rng(seed)
    x, v = w_x - side * 0.03, 0.0
    rec = []
    for _ in range(N):
        T = rng.uniform(0.01, 0.05)
        ybar = w_x + side * rng.uniform(-0.05, 0.03)
        f_ext = rng.uniform(-2.0, 2.0)
        x1, v1, f = proxy_step_wall(M2, B2, K2, ybar, x, v, T, f_ext, side, w_x, w_K, w_B)
        rec.append((ybar, x, v, T, f_ext, f, x1, v1))
        x, v = x1, v1
    return rec, (M2, B2, K2, w_x)


@SETTINGS
@given(seeds, st.floats(0.0, 1e5), st.floats(0.0, 20.0), st.sampled_from([1.0, -1.0]))
def test_wall_step_energy_balance_and_residuals(seed, w_K, w_B, side):
    rec, (M2, B2, K2, w_x) = _drive(seed, w_K, w_B, side, N=100)
    for ybar, x0, v0, T, f_ext, f, x1, v1 in rec:
        extra = w_K + w_B / T
        r1, s1, r2, s2 = _residuals(M2, B2, K2, ybar, x0, v0, T, f, x1, v1)
        assert abs(r1) <= RTOL * (s1 + extra * (abs(x0) + abs(x1) + abs(w_x)))
        assert abs(r2) <= RTOL * s2
        defect, scale = _balance(M2, B2, K2, ybar, x0, v0, T, f, x1, v1, stiff_extra=extra)
        assert abs(defect) <= RTOL * scale


@settings(max_examples=300, deadline=None)
@given(seeds, st.floats(1e2, 1e5), st.floats(0.0, 20.0), st.sampled_from([1.0, -1.0]))
def test_wall_passive_in_discrete_time(seed, w_K, w_B, side):
    """sum_k f_w,k vhat_k T_k <= U(x_0) - U(x_N) for any T_k; equality if w_B = 0."""
    for B in (w_B, 0.0):
        rec, (_, _, _, w_x) = _drive(seed, w_K, B, side)
        work, scale, entered, left = 0.0, 0.0, False, False
        for ybar, x0, v0, T, f_ext, f, x1, v1 in rec:
            f_w = f - f_ext
            vhat = 0.5 * (v1 + v0)
            work += f_w * vhat * T
            U0, U1 = _U(x0, side, w_x, w_K), _U(x1, side, w_x, w_K)
            scale += abs(f_w * vhat * T) + U0 + U1 + w_K * (abs(x0) + abs(x1) + abs(w_x)) * abs(x1 - x0)
            entered |= U0 == 0.0 and U1 > 0.0
            left |= U0 > 0.0 and U1 == 0.0
        assert entered and left        # the trajectory does exercise the crossing modes
        stored = _U(rec[0][1], side, w_x, w_K) - _U(rec[-1][6], side, w_x, w_K)
        assert work <= stored + RTOL * scale
        if B == 0.0:
            assert abs(work - stored) <= RTOL * scale


def _reference_root(M2, B2, K2, ybar, x0, v0, T, f_ext, side, w_x, w_K, w_B):
    """The step's x1 by bisection, in exact rational arithmetic, on the residual of (7) with
    the wall force written out plainly: discrete gradient (U(x1) - U(x0)) / (x1 - x0), damping
    -w_B phi vhat with phi the fraction of the displacement inside the wall, never pulling.
    Exact arithmetic keeps the reference free of the cancellation of U(x1) - U(x0) near x0.
    Returns the float root and the (float-valued) force function."""
    M2, B2, K2, ybar, x0, v0, T, f_ext, s, w_x, w_K, w_B = map(
        Fraction, (M2, B2, K2, ybar, x0, v0, T, f_ext, side, w_x, w_K, w_B))
    a = 2 * (M2 + B2 * T / 2 + K2 * T**2 / 4) / T**2
    b = 2 * M2 * v0 / T + f_ext - K2 * (x0 - ybar)

    def U(x):
        p = s * (x - w_x)
        return w_K * p * p / 2 if p > 0 else Fraction(0)

    def wall(x1):
        p0, p1 = s * (x0 - w_x), s * (x1 - w_x)
        if x1 == x0:
            grad, frac = w_K * max(p0, 0), (1 if p0 > 0 else 0)
        else:
            grad = (U(x1) - U(x0)) / (p1 - p0)
            frac = (max(p1, 0) - max(p0, 0)) / (p1 - p0)
        return -s * max(grad + w_B * frac * (p1 - p0) / T, 0)

    def h(x1):
        return a * (x1 - x0) - b - wall(x1)

    R = Fraction(1)
    while not (h(x0 - R) < 0 < h(x0 + R)):
        R *= 2
    lo, hi = x0 - R, x0 + R
    for _ in range(140):
        mid = (lo + hi) / 2
        if h(mid) < 0:
            lo = mid
        else:
            hi = mid
    return float((lo + hi) / 2), lambda x1: float(wall(Fraction(x1)))


@pytest.mark.parametrize("side", [1.0, -1.0])
@pytest.mark.parametrize("x0, v0, ybar, expect", [
    (-0.010, 2.0, 0.0, "enter"),      # free -> contact
    (0.004, -1.0, -0.02, "leave"),    # contact -> free
    (0.0015, 0.05, 0.02, "stay"),     # contact -> contact
    (-0.010, 0.1, -0.02, "free"),     # free -> free
])
@pytest.mark.parametrize("w_B", [0.0, 5.0])
def test_mode_crossing_lands_on_the_solution(x0, v0, ybar, expect, side, w_B):
    M2, B2, K2, T, w_x, w_K = 1e-3, 5.0, 500.0, 0.03, 0.001, 2e4
    # Mirror the scene for the other side so the same modes are exercised.
    x0, v0, ybar = w_x + side * (x0 - w_x), side * v0, w_x + side * (ybar - w_x)
    x1, v1, f = proxy_step_wall(M2, B2, K2, ybar, x0, v0, T, 0.0, side, w_x, w_K, w_B)
    p0, p1 = side * (x0 - w_x), side * (x1 - w_x)
    mode = {(False, True): "enter", (True, False): "leave", (True, True): "stay",
            (False, False): "free"}[(p0 > 0.0, p1 > 0.0)]
    assert mode == expect
    x_ref, f_wall = _reference_root(M2, B2, K2, ybar, x0, v0, T, 0.0, side, w_x, w_K, w_B)
    assert abs(x1 - x_ref) <= 1e-13
    # (7) holds with the plainly written discrete-gradient force at the returned x1.
    assert abs(f - f_wall(x1)) <= 1e-9 * (w_K * 0.05)
    r1, s1, r2, s2 = _residuals(M2, B2, K2, ybar, x0, v0, T, f_wall(x1), x1, v1)
    assert abs(r1) <= RTOL * (s1 + (w_K + w_B / T) * (abs(x0) + abs(x1)))
    assert abs(r2) <= RTOL * s2


@settings(max_examples=300, deadline=None)
@given(st.floats(1e-4, 1.0), damp, stiff, pos, pos, vel, st.floats(1e-3, 0.1), force,
       st.sampled_from([1.0, -1.0]), st.floats(-0.02, 0.02), st.floats(0.0, 1e5), st.floats(0.0, 20.0))
def test_wall_step_is_the_unique_root(M2, B2, K2, ybar, x0, v0, T, f_ext, side, w_x, w_K, w_B):
    x1, _, _ = proxy_step_wall(M2, B2, K2, ybar, x0, v0, T, f_ext, side, w_x, w_K, w_B)
    x_ref, _ = _reference_root(M2, B2, K2, ybar, x0, v0, T, f_ext, side, w_x, w_K, w_B)
    # The root's sensitivity to round-off in h is eps * (stiffnesses * |x|) / a.
    a = 2.0 * M2 / T**2 + B2 / T + K2
    tol = 1e-12 * (1.0 + (w_K + w_B / T) / a) * (abs(x0) + abs(x_ref) + abs(w_x) + abs(ybar) + 1e-9)
    assert abs(x1 - x_ref) <= tol


def test_wall_at_rest_in_contact_gives_minus_gradient():
    # x1 == x0 inside the wall: f_w = -U'(x0).
    M2, B2, K2, T, w_x, w_K, ybar = 1e-3, 5.0, 500.0, 0.02, 0.0, 1e4, 0.0
    x0 = 0.002
    f_ext = w_K * x0 + K2 * (x0 - ybar)     # balances the wall and the spring exactly
    x1, v1, f = proxy_step_wall(M2, B2, K2, ybar, x0, 0.0, T, f_ext, 1.0, w_x, w_K, 0.0)
    assert abs(x1 - x0) <= 1e-17 and abs(v1) <= 1e-15
    assert f - f_ext == pytest.approx(-w_K * x0, rel=1e-12)


# --------------------------------------------------------------------------- boundedness


def _energy(M2, K2, ybar, x, v, w_K, w_x):
    return 0.5 * M2 * v * v + 0.5 * K2 * (x - ybar) ** 2 + _U(x, 1.0, w_x, w_K)


@pytest.mark.parametrize("B2", [5.0, 0.0])
@pytest.mark.parametrize("variable_rate", [False, True])
def test_light_proxy_stiff_wall_bounded_explicit_penalty_explodes(B2, variable_rate):
    """A 1 g proxy pulled by K2 = 500 N/m toward ybar 20 mm inside a 2e4 N/m wall, 50 ms steps.

    With the discrete-gradient wall the energy H = 1/2 M2 v^2 + 1/2 K2 (x - ybar)^2 + U(x) can
    only fall (no external work: ybar is fixed and f_ext = 0), so H_k <= H_0 bounds x, v and
    the penetration.  The explicit penalty f_k = -w_K p(x_k) fed to the same (otherwise passive)
    integrator has w T = sqrt(w_K / M2) T ~ 220 >> 2: every contact step launches the proxy with
    more energy than it brought, and it diverges within a few dozen steps.
    """
    M2, K2, w_K, w_x = 1e-3, 500.0, 2e4, 0.0
    ybar = w_x + 0.020
    x0, v0 = -0.050, 0.0
    rng = np.random.default_rng(7)
    Ts = rng.uniform(0.01, 0.05, 2000) if variable_rate else np.full(2000, 0.05)
    H0 = _energy(M2, K2, ybar, x0, v0, w_K, w_x)
    work = 0.0        # no external force: the bound is H0 + work = H0
    x_bound = abs(ybar) + np.sqrt(2.0 * (H0 + work) / K2)
    v_bound = np.sqrt(2.0 * (H0 + work) / M2)
    p_bound = np.sqrt(2.0 * (H0 + work) / w_K)

    x, v = x0, v0
    H_prev = H0
    for T in Ts:
        x, v, f = proxy_step_wall(M2, B2, K2, ybar, x, v, T, 0.0, 1.0, w_x, w_K, 0.0)
        H = _energy(M2, K2, ybar, x, v, w_K, w_x)
        assert H <= H_prev + 1e-12 * H0          # never generates energy
        assert abs(x) <= x_bound and abs(v) <= v_bound and x - w_x <= p_bound
        H_prev = H
    if B2 > 0.0:
        assert H < 0.1 * H0                      # and damping settles it

    xe, ve = x0, v0
    for k, T in enumerate(Ts):
        f = -w_K * max(xe - w_x, 0.0)            # explicit penalty at x_k
        xe, ve = proxy_step(M2, B2, K2, ybar, xe, ve, T, f)
        if not (abs(xe) <= 1e3 * x_bound):
            break
    assert not (abs(xe) <= 1e3 * x_bound), "explicit penalty unexpectedly stayed bounded"
    assert k < 200


# --------------------------------------------------------------------------- n-DOF


@SETTINGS
@given(seeds, st.booleans(), st.integers(0, 2))
def test_ve_step_matches_scalar_calls_and_dissipation(seed, w_on, wall_axis):
    rng = np.random.default_rng(seed)
    n = 3
    M2 = rng.uniform(1e-3, 1.0, n)
    B2 = rng.uniform(0.0, 10.0, n)
    K2 = rng.uniform(0.0, 1e3, n)
    ybar, x, v = rng.uniform(-0.05, 0.05, n), rng.uniform(-0.05, 0.05, n), rng.uniform(-1, 1, n)
    f_ext = rng.uniform(-5.0, 5.0, n)
    T = rng.uniform(0.01, 0.05)
    w_side, w_x, w_K, w_B = 1.0, 0.0, 3e4, 2.0
    xn, vn, fo = np.empty(n), np.empty(n), np.empty(n)
    ve_step(M2, B2, K2, ybar, x, v, T, f_ext, wall_axis, w_on, w_side, w_x, w_K, w_B, xn, vn, fo)
    for i in range(n):
        if w_on and i == wall_axis:
            ref = proxy_step_wall(M2[i], B2[i], K2[i], ybar[i], x[i], v[i], T, f_ext[i],
                                  w_side, w_x, w_K, w_B)
        else:
            ref = (*proxy_step(M2[i], B2[i], K2[i], ybar[i], x[i], v[i], T, f_ext[i]), f_ext[i])
        assert (xn[i], vn[i], fo[i]) == ref
    # sum of the per-axis balances: dH = sum f vhat T - D, D = step_dissipation.
    vhat = 0.5 * (v + vn)
    dH = 0.5 * np.sum(M2 * (vn**2 - v**2)) + 0.5 * np.sum(K2 * ((xn - ybar) ** 2 - (x - ybar) ** 2))
    D = step_dissipation(B2, v, vn, T)
    assert D == pytest.approx(np.sum(B2 * vhat**2) * T, rel=1e-14, abs=0.0)
    scale = sum(_step_scale(M2[i], B2[i], K2[i], ybar[i], x[i], v[i], T, fo[i], xn[i], vn[i],
                            w_K + w_B / T) for i in range(n))
    assert abs(dH - (np.sum(fo * vhat) * T - D)) <= RTOL * scale


def test_wall_potential():
    assert wall_potential(0.01, 1.0, 0.0, 1e4) == pytest.approx(0.5)
    assert wall_potential(-0.01, 1.0, 0.0, 1e4) == 0.0
    assert wall_potential(-0.01, -1.0, 0.0, 1e4) == pytest.approx(0.5)
    assert wall_potential(0.01, -1.0, 0.0, 1e4) == 0.0
