"""Robot models of (1): the 2-link arm's M(x) (symmetric positive definite) and C(x, xd)
(Mdot - 2C skew-symmetric, C xd the Christoffel Coriolis vector), and the integrator ``step``
(energy conserved to O(dt), first order, for a point mass on a spring and the free arm)."""
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.dynamics import MODELS, coriolis_matrix, kinetic_energy, mass_matrix, step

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


def spring_mass_energy_error(dt, T=2.0, m=0.6, k=100.0):
    """Point mass on a spring (force -k x added as u), by ``step``: max |H - H0| over [0, T]."""
    mp, fr = np.array([m]), np.zeros(1)
    x, v = np.array([0.05]), np.array([0.0])
    M, C = np.zeros((1, 1)), np.zeros((1, 1))
    H0 = 0.5 * k * x[0] ** 2
    err = 0.0
    for _ in range(round(T / dt)):
        step(POINT, mp, fr, x, v, np.array([-k * x[0]]), dt, M, C)
        err = max(err, abs(0.5 * m * v[0] ** 2 + 0.5 * k * x[0] ** 2 - H0))
    return err / H0


def arm_energy_error(dt, T=0.5):
    """Free arm (zero torque, no friction) by ``step``: relative max |KE - KE0| over [0, T]."""
    mp, fr = arm_params(), np.zeros(2)
    x, v = np.array([0.3, 0.8]), np.array([2.0, -3.0])
    M, C = np.zeros((2, 2)), np.zeros((2, 2))
    ke0 = kinetic_energy(ARM, mp, x, v, M)
    err = 0.0
    for _ in range(round(T / dt)):
        step(ARM, mp, fr, x, v, np.zeros(2), dt, M, C)
        err = max(err, abs(kinetic_energy(ARM, mp, x, v, M) - ke0))
    return err / ke0


@pytest.mark.parametrize("energy_error", [spring_mass_energy_error, arm_energy_error], ids=["spring-mass", "arm"])
def test_step_energy_first_order(energy_error):
    dts = [1e-3, 5e-4, 2.5e-4]
    errs = [energy_error(dt) for dt in dts]
    # O(dt): small at the simulator's physics step (1e-4 s) and halving with dt
    assert errs[-1] < 0.05
    for a, b in itertools.pairwise(errs):
        assert 1.6 < a / b < 2.5, errs


def test_step_friction_dissipates():
    mp, fr = arm_params(), np.array([0.1, 0.1])
    x, v = np.array([0.3, 0.8]), np.array([2.0, -3.0])
    M, C = np.zeros((2, 2)), np.zeros((2, 2))
    ke = [kinetic_energy(ARM, mp, x, v, M)]
    for _ in range(2000):
        step(ARM, mp, fr, x, v, np.zeros(2), 1e-4, M, C)
        ke.append(kinetic_energy(ARM, mp, x, v, M))
    assert ke[-1] < ke[0]
