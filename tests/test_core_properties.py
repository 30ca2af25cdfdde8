"""Invariants of one PSPM event (Algorithm 1, eq. (4)) over random event sequences, and the
harvested dissipation D_min (5) (range and samples bounds) never above the true dissipation."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.core import dmin_range, interval_reset, interval_track, modulate

EPS = np.finfo(float).eps


def P(x, ybar, K):
    return 0.5 * float(np.sum(K * (x - ybar) ** 2))


def log_floats(lo, hi):
    return st.floats(lo, hi).map(lambda e: 10.0 ** e)


energy = st.one_of(st.just(0.0), log_floats(-7, 0))   # [J], often exactly zero


def not_tiny(strategy):
    """Exclude magnitudes below 1e-30 (other than 0): budgets c ~ 1e-200 J and below hit the
    root find's underflow (see test_projection.test_rootfind_tiny_budget), irrelevant here."""
    return strategy.filter(lambda v: v == 0.0 or abs(v) > 1e-30)


@st.composite
def event_sequence(draw):
    n = draw(st.integers(1, 3))
    K = np.array(draw(st.lists(log_floats(0, 3), min_size=n, max_size=n)))
    Ebar = draw(log_floats(-3, 0))
    E0 = draw(not_tiny(st.floats(0.0, 1.0))) * Ebar
    echo = draw(st.booleans())
    x0 = np.array(draw(st.lists(not_tiny(st.floats(-0.1, 0.1)), min_size=n, max_size=n)))
    vec = st.lists(not_tiny(st.floats(-0.1, 0.1)), min_size=n, max_size=n).map(np.array)
    events = draw(st.lists(st.tuples(vec, vec, energy, energy), min_size=1, max_size=30))
    return K, Ebar, E0, echo, x0, events


@settings(max_examples=300, deadline=None)
@given(event_sequence())
def test_event_invariants(seq):
    K, Ebar, E0, echo, x0, events = seq
    E_prev, ybar_prev = E0, x0.copy()
    for x, y, dEy, Dmin in events:
        ybar = np.full(len(x), np.nan)
        E, dEx, dEd, dP = modulate(y, x, ybar_prev, K, E_prev, dEy, Dmin, Ebar, echo, ybar)
        P_prev, P_new, Qy = P(x, ybar_prev, K), P(x, ybar, K), P(x, y, K)
        scale = E_prev + dEy + Dmin + P_prev + P_new + Qy + Ebar
        # rounding of a projected ybar's entries (a point on the boundary is not representable):
        # P_new may exceed the budget by this much, and modulate() then clamps E at 0
        rnd = 4 * EPS * float(np.sum(K * np.abs(ybar - x) * (np.abs(ybar) + np.abs(x))))
        # identity E = E_prev + dEy + Dmin - dP - dEx - dEd
        assert abs(E - (E_prev + dEy + Dmin - dP - dEx - dEd)) <= 1e-12 * scale + rnd
        # dP is the modulated spring jump (3)
        assert abs(dP - (P_new - P_prev)) <= 1e-12 * scale
        # reservoir range, overflow rules
        assert 0.0 <= E <= Ebar
        assert dEx >= 0.0 and dEd >= 0.0
        if dEx + dEd > 0.0:
            assert E == Ebar
        if echo:
            assert dEd == 0.0
        else:
            assert dEd <= dEy
        # optimality: y passes unmodulated iff it is affordable; otherwise the reservoir is emptied
        avail = E_prev + dEy + Dmin + P_prev
        if Qy <= avail * (1 - 1e-12):
            assert np.array_equal(ybar, y)
        elif Qy > avail * (1 + 1e-12) + 1e-300:
            assert E <= 1e-12 * scale and dEx == 0.0 and dEd == 0.0
            assert P_new <= avail * (1 + 1e-12) + rnd
        E_prev, ybar_prev = E, ybar


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 3), log_floats(-3, 0), st.floats(0.0, 1.0), log_floats(-3, 1))
def test_overflow_split_echo(n, Ebar, frac, dEy):
    """A feasible y with more energy than the ceiling: with echo all overflow is sent back
    (dEx), without echo the received part is discarded (dEd = min(overflow, dEy))."""
    K, x = np.full(n, 100.0), np.zeros(n)
    E_prev, Dmin = frac * Ebar, 0.5 * Ebar
    over = E_prev + dEy + Dmin - Ebar               # y = x = ybar_prev: dP = 0
    for echo in (True, False):
        ybar = np.empty(n)
        E, dEx, dEd, dP = modulate(x.copy(), x, x.copy(), K, E_prev, dEy, Dmin, Ebar, echo, ybar)
        assert dP == 0.0
        if over <= 0:
            assert (E, dEx, dEd) == (E_prev + dEy + Dmin, 0.0, 0.0)
            continue
        assert E == Ebar
        want_dEd = 0.0 if echo else min(over, dEy)
        assert abs(dEd - want_dEd) <= 1e-12 * (over + dEy)
        assert abs(dEx - (over - want_dEd)) <= 1e-12 * (over + dEy)


# --- D_min (5) <= true damping dissipation ----------------------------------------------------

def _I_cos(a, b, t0, t1):
    """int_t0^t1 cos(a t + b) dt, stable for a -> 0."""
    T = t1 - t0
    return T * np.cos(a * 0.5 * (t0 + t1) + b) * np.sinc(a * T / (2 * np.pi))


def _int_products(A, w, p, t0, t1, kind):
    """int of (sum_j A_j cos(w_j t + p_j))^2 (kind 'cos') or with sin, exactly; plus a scale."""
    sgn = 1.0 if kind == "cos" else -1.0
    wj, wk = w[:, None], w[None, :]
    pj, pk = p[:, None], p[None, :]
    terms = 0.5 * A[:, None] * A[None, :] * (_I_cos(wj - wk, pj - pk, t0, t1)
                                             + sgn * _I_cos(wj + wk, pj + pk, t0, t1))
    return float(terms.sum()), float(np.abs(terms).sum())


@st.composite
def smooth_trajectory(draw):
    n = draw(st.integers(1, 3))
    m = draw(st.integers(1, 4))                       # sinusoids per axis
    seed = draw(st.integers(0, 2 ** 32 - 1))
    rng = np.random.default_rng(seed)
    a = rng.uniform(-0.05, 0.05, (n, m))              # [m]
    w = 2 * np.pi * 10 ** rng.uniform(-1, 1.3, (n, m))  # 0.1 .. 20 Hz
    p = rng.uniform(0, 2 * np.pi, (n, m))
    B = 10 ** rng.uniform(-1, 1, n)
    t0 = draw(st.floats(0.0, 10.0))
    T = draw(log_floats(-3, 0.5))                     # interval length [s]
    N = draw(st.integers(1, 2000))                    # servo samples in the interval
    return a, w, p, B, t0, T, N


@settings(max_examples=300, deadline=None)
@given(smooth_trajectory())
def test_dmin_bounds_below_true_dissipation(traj):
    """Range bound (5) and samples bound sum B dx^2/dt are <= int B xdot^2 (analytic); the
    samples bound misses at most (dt/pi)^2 int B xddot^2 (Poincare-Wirtinger on each step)."""
    a, w, p, B, t0, T, N = traj
    n = len(B)
    ts = t0 + T * np.arange(N + 1) / N
    dt = T / N
    X = (a[:, :, None] * np.sin(w[:, :, None] * ts + p[:, :, None])).sum(axis=1).T   # (N+1, n)
    xmax, xmin = np.empty(n), np.empty(n)
    interval_reset(X[0], xmax, xmin)
    Ds = 0.0
    for j in range(1, N + 1):
        Ds += interval_track(X[j], X[j - 1], B, dt, xmax, xmin, np.zeros(n))
    assert np.array_equal(xmax, X.max(axis=0)) and np.array_equal(xmin, X.min(axis=0))
    Dr = dmin_range(B, xmax, xmin, T, np.zeros(n))
    D, Dsc, D2, D2sc = 0.0, 0.0, 0.0, 0.0
    for i in range(n):
        v, vs = _int_products(a[i] * w[i], w[i], p[i], ts[0], ts[-1], "cos")
        acc, accs = _int_products(a[i] * w[i] ** 2, w[i], p[i], ts[0], ts[-1], "sin")
        D, Dsc, D2, D2sc = D + B[i] * v, Dsc + B[i] * vs, D2 + B[i] * acc, D2sc + B[i] * accs
    tol = 1e-12 * Dsc + 1e-12 * Ds + 64 * EPS * float(np.sum(B * np.abs(X).max(axis=0) ** 2)) / dt
    assert Ds <= D + tol
    assert Dr <= D + tol
    assert D - Ds <= (dt / np.pi) ** 2 * (D2 + 1e-12 * D2sc) + tol
    assert Dr >= 0.0 and Ds >= 0.0


def test_dmin_linear_motion_is_exact():
    """Constant velocity: range bound = samples bound = true dissipation B v^2 T."""
    B, v, T, N = np.array([5.0, 2.0]), np.array([0.1, -0.3]), 0.05, 50
    xs = np.outer(np.arange(N + 1) * T / N, v)
    xmax, xmin = np.empty(2), np.empty(2)
    interval_reset(xs[0], xmax, xmin)
    Ds = sum(interval_track(xs[j], xs[j - 1], B, T / N, xmax, xmin, np.zeros(2)) for j in range(1, N + 1))
    D = float(np.sum(B * v * v)) * T
    assert abs(Ds - D) <= 1e-12 * D
    assert abs(dmin_range(B, xmax, xmin, T, np.zeros(2)) - D) <= 1e-12 * D
