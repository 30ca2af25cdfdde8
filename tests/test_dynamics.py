"""Robot models of (1): the 2-link arm's M(x) (symmetric positive definite) and C(x, xd)
(Mdot - 2C skew-symmetric, C xd the Christoffel Coriolis vector), and the integrator ``substep``
(kinetic energy balanced exactly against the work of the forces, for any step)."""
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.dynamics import MODELS, coriolis_matrix, kinetic_energy, mass_matrix, substep

ARM, POINT = MODELS["arm2"], MODELS["point"]


def arm_params(m1=0.5, m2=0.4, l1=0.25, l2=0.2):
    """(m1, m2, l1, l2, lc1, lc2, I1, I2) of uniform slender links, as the simulator builds them."""
    return np.array([m1, m2, l1, l2, l1 / 2, l2 / 2, m1 * l1 ** 2 / 12, m2 * l2 ** 2 / 12])


def M_of(mp, q):
    M = np.zeros((2, 2))
    mass_matrix(ARM, mp, np.asarray(q, float), M)
    return M


def C_of(mp, q, qd):
    C = np.zeros((2, 2))
    coriolis_matrix(ARM, mp, np.asarray(q, float), np.asarray(qd, float), C)
    return C


arm_state = st.tuples(
    st.floats(0.1, 5.0), st.floats(0.1, 5.0), st.floats(0.05, 1.0), st.floats(0.05, 1.0),   # m1 m2 l1 l2
    st.lists(st.floats(-np.pi, np.pi), min_size=2, max_size=2),                              # q
    st.lists(st.floats(-10.0, 10.0), min_size=2, max_size=2),                                # qd
)


@settings(max_examples=200, deadline=None)
@given(arm_state)
def test_arm_mass_matrix_spd(state):
    m1, m2, l1, l2, q, _ = state
    M = M_of(arm_params(m1, m2, l1, l2), q)
    assert M[0, 1] == M[1, 0]
    w = np.linalg.eigvalsh(M)
    assert w.min() > 0.0
    # no configuration makes the arm lighter than its distal link about its own joint
    assert M[1, 1] == pytest.approx(m2 * (l2 / 2) ** 2 + m2 * l2 ** 2 / 12, rel=1e-14)


@settings(max_examples=200, deadline=None)
@given(arm_state)
def test_arm_mdot_minus_2c_skew_symmetric(state):
    m1, m2, l1, l2, q, qd = state
    mp, q, qd = arm_params(m1, m2, l1, l2), np.array(q), np.array(qd)
    h = 1e-6
    Mdot = (M_of(mp, q + h * qd) - M_of(mp, q - h * qd)) / (2 * h)    # d/dt M(q(t)), central difference
    N = Mdot - 2 * C_of(mp, q, qd)
    # central difference: O(h^2) truncation plus eps |M| / h round-off
    scale = np.abs(M_of(mp, q)).max() * (1.0 + np.abs(qd).max())
    assert np.abs(N + N.T).max() <= 1e-6 * scale


@settings(max_examples=200, deadline=None)
@given(arm_state)
def test_arm_coriolis_vector_from_christoffel(state):
    """C(q, qd) qd = Mdot qd - 1/2 d/dq (qd' M(q) qd): the Lagrangian's velocity terms."""
    m1, m2, l1, l2, q, qd = state
    mp, q, qd = arm_params(m1, m2, l1, l2), np.array(q), np.array(qd)
    h = 1e-6
    Mdot = (M_of(mp, q + h * qd) - M_of(mp, q - h * qd)) / (2 * h)
    dT = np.array([(qd @ M_of(mp, q + h * e) @ qd - qd @ M_of(mp, q - h * e) @ qd) / (2 * h) for e in np.eye(2)])
    want = Mdot @ qd - 0.5 * dT
    scale = np.abs(M_of(mp, q)).max() * (1.0 + np.abs(qd).max()) ** 2
    assert np.abs(C_of(mp, q, qd) @ qd - want).max() <= 1e-6 * scale


def test_checks_detect_a_wrong_coriolis_matrix():
    """The checks above can fail: half the Coriolis matrix breaks skew-symmetry, and its
    transpose (same symmetric part, so skew-symmetry holds) gives the wrong Coriolis vector."""
    mp, q, qd = arm_params(), np.array([0.3, 0.8]), np.array([1.0, 0.5])
    h = 1e-6
    Mdot = (M_of(mp, q + h * qd) - M_of(mp, q - h * qd)) / (2 * h)
    C = C_of(mp, q, qd)
    N = Mdot - 2 * (0.5 * C)
    assert np.abs(N + N.T).max() > 1e-2 * np.abs(Mdot).max()
    dT = np.array([(qd @ M_of(mp, q + h * e) @ qd - qd @ M_of(mp, q - h * e) @ qd) / (2 * h) for e in np.eye(2)])
    want = Mdot @ qd - 0.5 * dT
    assert np.abs(C @ qd - want).max() < 1e-8
    assert np.abs(C.T @ qd - want).max() > 1e-2 * np.abs(want).max()


def test_point_mass_matrices():
    mp = np.array([0.3, 0.5, 0.7])
    M, C = np.zeros((3, 3)), np.ones((3, 3))
    mass_matrix(POINT, mp, np.zeros(3), M)
    coriolis_matrix(POINT, mp, np.zeros(3), np.ones(3), C)
    assert np.array_equal(M, np.diag(mp))
    assert np.array_equal(C, np.zeros((3, 3)))
    v = np.array([1.0, -2.0, 0.5])
    assert kinetic_energy(POINT, mp, np.zeros(3), v, M) == pytest.approx(0.5 * float(mp @ v ** 2), rel=1e-15)


def substep_balance(model, mp, F0, Cd, x, v, dt):
    """One ``substep``: (kinetic energy change, (F0 - Cd vm) . dx, dx) [J, J, m]."""
    n = len(x)
    x, v = np.array(x, float), np.array(v, float)
    M, vm = np.zeros((n, n)), np.zeros(n)
    ke0 = kinetic_energy(model, mp, x, v, M)
    x_old = x.copy()
    substep(model, mp, np.asarray(F0, float), np.asarray(Cd, float), x, v, dt, M, vm)
    ke1 = kinetic_energy(model, mp, x, v, M)
    dx = x - x_old
    np.testing.assert_allclose(dx, dt * vm, rtol=1e-14, atol=4e-16 * (1.0 + np.abs(x).max()))   # x1 - x0 rounds
    return ke1 - ke0, float((np.asarray(F0) - np.asarray(Cd) * vm) @ dx), dx


@settings(max_examples=300, deadline=None)
@given(arm_state, st.lists(st.floats(-20.0, 20.0), min_size=2, max_size=2),
       st.lists(st.floats(0.0, 5.0), min_size=2, max_size=2), st.floats(1e-5, 4e-3))
def test_arm_substep_energy_balance_exact(state, F0, Cd, dt):
    """Kinetic energy change = work of the forces on the arm, to round-off, for any step: the
    discrete gradient of (q, p) and the implicit damping."""
    m1, m2, l1, l2, q, qd = state
    mp = arm_params(m1, m2, l1, l2)
    dke, work, _ = substep_balance(ARM, mp, F0, Cd, q, qd, dt)
    M = M_of(mp, q)
    scale = 0.5 * float(np.abs(qd) @ np.abs(M) @ np.abs(qd)) + abs(work) + 1e-12
    # round-off: of the energies, and of the positions (x1 - x0 of numbers near |q|)
    assert abs(dke - work) <= 1e-11 * scale + 1e-15 * np.abs(F0).max() * (1.0 + np.abs(q).max())


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.01, 5.0), min_size=1, max_size=3), st.data(), st.floats(1e-5, 1e-2))
def test_point_substep_energy_balance_exact(masses, data, dt):
    n = len(masses)
    v = data.draw(st.lists(st.floats(-5.0, 5.0), min_size=n, max_size=n))
    F0 = data.draw(st.lists(st.floats(-50.0, 50.0), min_size=n, max_size=n))
    Cd = data.draw(st.lists(st.floats(0.0, 50.0), min_size=n, max_size=n))
    dke, work, _ = substep_balance(POINT, np.array(masses), F0, Cd, np.zeros(n), v, dt)
    scale = 0.5 * float(np.array(masses) @ np.square(v)) + abs(work) + 1e-12
    assert abs(dke - work) <= 1e-12 * scale


def test_substep_damping_dissipates_and_balance_detects_a_wrong_step():
    """With damping only, kinetic energy falls by Cd vm^2 dt exactly; an explicit Euler step
    (the old scheme) does not balance: the check can fail."""
    mp = arm_params()
    dke, work, dx = substep_balance(ARM, mp, [0.0, 0.0], [0.1, 0.1], [0.3, 0.8], [2.0, -3.0], 1e-3)
    assert dke < 0 and work < 0 and dke == pytest.approx(work, rel=1e-10)
    # symplectic Euler on a point mass with a constant force: dke != F dx
    m, F, v0, dt = 0.6, 3.0, 0.2, 1e-3
    v1 = v0 + dt * F / m
    assert abs(0.5 * m * (v1 ** 2 - v0 ** 2) - F * dt * v1) > 1e-9


def spring_mass_error(dt, T=1.0, m=0.6, k=100.0):
    """Point mass on a spring (the spring as Cd = k dt / 2 plus F0 = -k x: the midpoint rule)
    by ``substep``: max relative energy error and position error against the exact solution."""
    mp = np.array([m])
    x, v = np.array([0.05]), np.array([0.0])
    M, vm = np.zeros((1, 1)), np.zeros(1)
    H0, w = 0.5 * k * x[0] ** 2, np.sqrt(k / m)
    eH = ex = 0.0
    for j in range(1, round(T / dt) + 1):
        substep(POINT, mp, np.array([-k * x[0]]), np.array([0.5 * k * dt]), x, v, dt, M, vm)
        eH = max(eH, abs(0.5 * m * v[0] ** 2 + 0.5 * k * x[0] ** 2 - H0) / H0)
        ex = max(ex, abs(x[0] - 0.05 * np.cos(w * j * dt)) / 0.05)
    return eH, ex


def test_substep_midpoint_conserves_a_spring_and_is_second_order():
    """The implicit midpoint rule keeps the energy of a linear spring-mass exactly and its phase
    error falls as dt^2."""
    errs = [spring_mass_error(dt) for dt in (2e-3, 1e-3, 5e-4)]
    for eH, _ in errs:
        assert eH < 1e-12
    for (_, a), (_, b) in itertools.pairwise(errs):
        assert 3.5 < a / b < 4.5, errs


def arm_energy_error(dt, T=0.5):
    """Free arm (zero torque, no friction) by ``substep``: relative max |KE - KE0| over [0, T]."""
    mp = arm_params()
    x, v = np.array([0.3, 0.8]), np.array([2.0, -3.0])
    M, vm = np.zeros((2, 2)), np.zeros(2)
    ke0 = kinetic_energy(ARM, mp, x, v, M)
    err = 0.0
    for _ in range(round(T / dt)):
        substep(ARM, mp, np.zeros(2), np.zeros(2), x, v, dt, M, vm)
        err = max(err, abs(kinetic_energy(ARM, mp, x, v, M) - ke0))
    return err / ke0


def test_free_arm_keeps_its_energy():
    assert arm_energy_error(1e-3) < 1e-12
    assert arm_energy_error(1e-4) < 1e-12


def test_substep_friction_dissipates():
    mp = arm_params()
    x, v = np.array([0.3, 0.8]), np.array([2.0, -3.0])
    M, vm = np.zeros((2, 2)), np.zeros(2)
    ke = [kinetic_energy(ARM, mp, x, v, M)]
    for _ in range(2000):
        substep(ARM, mp, np.zeros(2), np.array([0.1, 0.1]), x, v, 1e-4, M, vm)
        ke.append(kinetic_energy(ARM, mp, x, v, M))
    assert np.all(np.diff(ke) < 0)


@pytest.mark.parametrize("kind,t0,t1,t", [(1, 0.0, 2.0, 0.5), (1, 0.0, 2.0, 1.9995), (1, 0.3, 2.0, 0.2998),
                                          (3, 0.0, 9.0, 1.234), (0, 0.0, 1.0, 0.5), (0, 0.0, 1.0, 0.9995),
                                          (5, 0.0, 0.5, 0.2), (5, 0.0, 0.5, 0.4995), (5, 0.3, 2.0, 0.2998),
                                          (0, 0.0, 1.0, 0.05), (0, 0.0, 1.0, 0.9), (0, 0.0, 1.0, 0.1995),
                                          (5, 0.0, 1.0, 0.05), (5, 0.0, 1.0, 0.9), (5, 0.0, 1.0, 0.7995),
                                          (0, 0.0, 0.3, 0.1), (5, 0.0, 0.3, 0.2), (5, 0.0, 0.3, 0.1495)])
@pytest.mark.parametrize("freq", [7.0, 0.0])
def test_hand_over_tick_is_the_script_at_each_substep(kind, t0, t1, t, freq):
    """The fast recurrences of hand_over_tick give the script's own reference at every substep's
    midpoint (a move that starts or ends inside the tick included; hold (0) and minjerk (5) with and
    without the tremor amp, freq: in its envelope's rise, steady part and fall, and where the
    envelope changes form inside the tick)."""
    from pspm.dynamics import hand_over_tick, hand_reference
    from pspm.dynamics.interaction import hand_memo

    n, nsub, dt = 2, 10, 1e-4
    start, target, amp = np.array([0.01, -0.02]), np.array([0.05, 0.03]), np.array([0.02, 0.01])
    xs, vs = np.zeros((nsub, n)), np.zeros((nsub, n))
    hand_over_tick(kind, t0, t1, start, target, amp, freq, t, dt, xs, vs, hand_memo())
    for k in range(nsub):
        x, v = np.zeros(n), np.zeros(n)
        hand_reference(kind, t0, t1, start, target, amp, freq, t + (k + 0.5) * dt, x, v)
        np.testing.assert_allclose(xs[k], x, rtol=0, atol=1e-15)
        np.testing.assert_allclose(vs[k], v, rtol=1e-11, atol=1e-14)


def test_hand_over_tick_memo_changes_nothing():
    """The memo of the per-substep rotations: the same output, bit for bit, fresh, reused, or
    left by another phase (another frequency, kind or envelope)."""
    from pspm.dynamics import hand_over_tick
    from pspm.dynamics.interaction import hand_memo

    n, nsub, dt = 2, 10, 1e-4
    start, target, amp = np.array([0.01, -0.02]), np.array([0.05, 0.03]), np.array([0.02, 0.01])
    cases = [(0, 0.0, 1.0, 0.05, 7.0), (5, 0.0, 1.0, 0.5, 9.5), (1, 0.0, 2.0, 0.5, 0.0), (3, 0.0, 9.0, 1.2, 3.0),
             (5, 0.0, 0.3, 0.2, 11.0), (0, 0.0, 1.0, 0.9, 7.0)]
    memo = hand_memo()
    for _ in range(2):
        for kind, t0, t1, t, freq in cases:
            a = np.zeros((2, nsub, n))
            hand_over_tick(kind, t0, t1, start, target, amp, freq, t, dt, a[0], a[1], hand_memo())
            b = np.zeros((2, nsub, n))
            hand_over_tick(kind, t0, t1, start, target, amp, freq, t, dt, b[0], b[1], memo)
            np.testing.assert_array_equal(a, b)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), op_side=st.sampled_from([0, 1]), hand=st.booleans(),
       walls=st.sampled_from([(True, False), (False, True), (True, True), (False, False)]),
       nsub=st.integers(1, 12), near=st.booleans())
def test_plant_pair_tick_is_two_plant_ticks_bit_for_bit(seed, op_side, hand, walls, nsub, near):
    """The interleaved pair of 1-DOF point masses gives exactly what two plant_tick calls give:
    the same positions, velocities, port work and dissipation, bit for bit (with the hand on
    either robot or none, a push, walls in or out of contact, any substep count)."""
    from pspm.dynamics.plant import plant_pair_tick, plant_scratch, plant_tick

    rng = np.random.default_rng(seed)
    mp = np.zeros((2, 8))
    mp[:, 0] = rng.uniform(0.05, 2.0, 2)
    fric, B = rng.uniform(0, 2, (2, 1)), rng.uniform(0, 10, (2, 1))
    x0 = rng.uniform(-0.01, 0.01, (2, 1)) if near else rng.uniform(-0.2, 0.2, (2, 1))
    v0 = rng.normal(0, 0.3, (2, 1))
    tau = rng.normal(0, 5, (2, 1))
    Kh, Bh = rng.uniform(0, 500, 1), rng.uniform(0, 20, 1)
    dt = 1e-3 / nsub
    xh_sub, vh_sub = rng.normal(0, 0.05, (nsub, 1)), rng.normal(0, 0.2, (nsub, 1))
    push, nopush = rng.normal(0, 2, 1), np.zeros(1)
    w_on = np.array(walls)
    w_axis = np.zeros(2, np.int64)
    w_side, w_x = rng.choice([-1.0, 1.0], 2), rng.uniform(-0.005, 0.005, 2)
    w_K, w_B = rng.uniform(1e3, 5e4, 2), rng.uniform(0, 50, 2)
    xa, va = x0.copy(), v0.copy()
    out = []
    for s in range(2):
        out += plant_tick(s, 0, mp, fric, B, xa, va, tau, hand and s == op_side, Kh, Bh, xh_sub, vh_sub,
                          push if s == op_side else nopush, w_on[s], w_axis[s], w_side[s], w_x[s], w_K[s], w_B[s],
                          nsub, dt, *plant_scratch(1))
    xb, vb = x0.copy(), v0.copy()
    pair = plant_pair_tick(mp, fric, B, xb, vb, tau, hand, Kh, Bh, xh_sub, vh_sub, push, nopush, op_side, w_on,
                           w_axis, w_side, w_x, w_K, w_B, nsub, dt)
    np.testing.assert_array_equal(xb, xa)
    np.testing.assert_array_equal(vb, va)
    assert tuple(pair) == tuple(out)
