"""Robot models of eq. (1): M(x) xdd + C(x, xd) xd = tau + f (plus internal viscous friction).

Integration (``substep``) balances kinetic energy exactly against the work of the forces on the
robot, so that the port work of a run can be booked exactly (the sampled-data accounting).

A model is an integer code (``MODELS`` maps the TOML name to it) and a parameter vector ``mp``:

- ``point`` (code 0): Cartesian point mass, M = diag(mass), C = 0; ``mp = mass`` [kg], shape (n,).
  With n = 1 this is the PHANTOM-like device of Sec. III.
- ``arm2`` (code 1): planar 2-link arm in joint space (x = joint angles [rad]), no gravity;
  ``mp = (m1, m2, l1, l2, lc1, lc2, I1, I2)`` [kg, m, kg m^2].  M(x) and C(x, xd) are the
  textbook ones, with Mdot - 2C skew-symmetric.
"""
import numpy as np
from numba import njit

MODELS = {"point": 0, "arm2": 1}


def arm_params(link_mass, link_length):
    """The arm's ``mp`` (8,) from its links, uniform and slender: centre of mass at mid-length,
    I = m l^2 / 12 (``link_mass`` [kg], ``link_length`` [m], 2 each)."""
    m1, m2 = np.broadcast_to(np.asarray(link_mass, float), (2,))
    l1, l2 = np.broadcast_to(np.asarray(link_length, float), (2,))
    return np.array([m1, m2, l1, l2, l1 / 2, l2 / 2, m1 * l1 ** 2 / 12, m2 * l2 ** 2 / 12])


def mass_matrix_np(mp, q2):
    """The arm's M(q) (2, 2) [kg m^2] at elbow angle ``q2`` [rad] (as ``mass_matrix``; numpy,
    for the config checks)."""
    M = np.zeros((2, 2))
    mass_matrix.py_func(1, np.asarray(mp, float), np.array([0.0, q2]), M)
    return M


@njit(cache=True, inline="always")
def mass_matrix(model, mp, x, M):
    """Fill M (n, n) with the inertia matrix M(x) [kg] (arm: [kg m^2])."""
    n = x.shape[0]
    if model == 0:
        for i in range(n):
            for j in range(n):
                M[i, j] = 0.0
            M[i, i] = mp[i]
    else:
        m1, m2, l1, _, lc1, lc2, I1, I2 = mp[0], mp[1], mp[2], mp[3], mp[4], mp[5], mp[6], mp[7]
        c2 = np.cos(x[1])
        M[0, 0] = m1 * lc1 * lc1 + I1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + I2
        M[0, 1] = m2 * (lc2 * lc2 + l1 * lc2 * c2) + I2
        M[1, 0] = M[0, 1]
        M[1, 1] = m2 * lc2 * lc2 + I2


@njit(cache=True)
def coriolis_matrix(model, mp, x, v, C):
    """Fill C (n, n) with the Coriolis matrix C(x, xd) (zero for the point mass)."""
    n = x.shape[0]
    for i in range(n):
        for j in range(n):
            C[i, j] = 0.0
    if model == 1:
        h = mp[1] * mp[2] * mp[5] * np.sin(x[1])
        C[0, 0] = -h * v[1]
        C[0, 1] = -h * (v[0] + v[1])
        C[1, 0] = h * v[0]


@njit(cache=True, error_model="numpy", _nrt=False)
def kinetic_energy(model, mp, x, v, M):
    """Kinetic energy 1/2 xd^T M(x) xd [J]; ``M`` is scratch space (n, n)."""
    mass_matrix(model, mp, x, M)
    n = x.shape[0]
    s = 0.0
    for i in range(n):
        for j in range(n):
            s += v[i] * M[i, j] * v[j]
    return 0.5 * s


@njit(cache=True, inline="always")
def _arm_mass(mp, q2):
    """The arm's M(x) (it depends on q2 only) as scalars (M00, M01, M10, M11), as ``mass_matrix``."""
    m1, m2, l1, lc1, lc2, I1, I2 = mp[0], mp[1], mp[2], mp[4], mp[5], mp[6], mp[7]
    c2 = np.cos(q2)
    M01 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + I2
    return m1 * lc1 * lc1 + I1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + I2, M01, M01, m2 * lc2 * lc2 + I2


@njit(cache=True, inline="always")
def _inv2(M00, M01, M10, M11):
    """A = M^-1 for a 2x2 symmetric positive definite M, as scalars (A00, A01, A10, A11)."""
    det = M00 * M11 - M01 * M10
    return M11 / det, -M01 / det, -M10 / det, M00 / det


@njit(cache=True, inline="always")
def _arm_dA(mp, q2, A00, A01, A10, A11):
    """dA/dq2 = -A (dM/dq2) A for the arm (A = M^-1 at q2), as scalars."""
    h = mp[1] * mp[2] * mp[5] * np.sin(q2)
    d00, d01 = -2.0 * h, -h                  # dM/dq2 (dM11/dq2 = 0)
    t00 = d00 * A00 + d01 * A10
    t01 = d00 * A01 + d01 * A11
    t10 = d01 * A00
    t11 = d01 * A01
    return (-(A00 * t00 + A01 * t10), -(A00 * t01 + A01 * t11), -(A10 * t00 + A11 * t10),
            -(A10 * t01 + A11 * t11))


#: fixed-point iterations of the arm's implicit step (it converges in 3-6 at the usual steps)
ARM_ITERATIONS = 60


@njit(cache=True)
def substep(model, mp, F0, Cd, x, v, dt, M, vm):
    """Advance (1) by dt [s] with a step whose kinetic energy balance is exact (in place).

    The generalised force is ``F0 - Cd * vm``: a part ``F0`` (n,) [N] held over the step and a
    linear damping ``Cd`` (n,) >= 0 [N s/m] on the step's mean velocity ``vm`` (which also
    carries the implicit part of stiff springs: a spring k contributes k dt / 2 to Cd).  With
    p = M(x) xd, A = M^-1 and Abar = (A(x) + A(x1)) / 2, the step solves

        x1 - x = dt vm,   p1 - p = dt (F0 - Cd vm - g),   vm = Abar (p + p1) / 2,

    g the discrete gradient of the kinetic energy in x (zero for the point mass, where the step
    is the implicit midpoint rule in closed form; a fixed-point iteration for the arm).  Then

        1/2 xd1' M(x1) xd1 - 1/2 xd' M(x) xd = (F0 - Cd vm) . (x1 - x)

    to round-off, for any dt: every joule the robot gains is work of a force on it, which is what
    makes the port work W = int f.v dt exact.  ``vm`` (n,) is filled; ``M`` is scratch (n, n).
    Nothing is allocated (the simulator's tick loop runs without numba's allocator).
    """
    n = x.shape[0]
    if model == 0:
        for i in range(n):
            m2 = 2.0 * mp[i]
            vmi = (m2 * v[i] + dt * F0[i]) / (m2 + dt * Cd[i])
            vm[i] = vmi
            x[i] += dt * vmi
            v[i] = 2.0 * vmi - v[i]
        return
    # arm2: discrete gradient in (q, p); M depends on q2 only
    M00, M01, M10, M11 = _arm_mass(mp, x[1])
    p0 = M00 * v[0] + M01 * v[1]
    p1_ = M10 * v[0] + M11 * v[1]
    A00, A01, A10, A11 = _inv2(M00, M01, M10, M11)
    q0a, q0b = x[0], x[1]
    qa, qb = q0a + dt * v[0], q0b + dt * v[1]     # explicit first guess
    pa, pb = p0, p1_
    vma, vmb = v[0], v[1]
    for _ in range(ARM_ITERATIONS):
        M00, M01, M10, M11 = _arm_mass(mp, qb)
        C00, C01, C10, C11 = _inv2(M00, M01, M10, M11)                # A at the step's end
        b00 = 0.5 * (A00 + C00); b01 = 0.5 * (A01 + C01)
        b10 = 0.5 * (A10 + C10); b11 = 0.5 * (A11 + C11)
        d = qb - q0b
        if abs(d) > 1e-9 * (1.0 + abs(q0b)):
            e00 = C00 - A00; e01 = C01 - A01; e11 = C11 - A11
            g = 0.25 * ((pa * (e00 * pa + e01 * pb) + pb * (e01 * pa + e11 * pb))
                        + (p0 * (e00 * p0 + e01 * p1_) + p1_ * (e01 * p0 + e11 * p1_))) / d
        else:
            D00, D01, D10, D11 = _arm_dA(mp, 0.5 * (q0b + qb), A00, A01, A10, A11)
            ma, mb = 0.5 * (p0 + pa), 0.5 * (p1_ + pb)
            g = 0.5 * (ma * (D00 * ma + D01 * mb) + mb * (D10 * ma + D11 * mb))
        # (I + dt/2 Cd Abar) p1 = p + dt (F0 - g) - dt/2 Cd Abar p   (g acts on q2 only)
        h = 0.5 * dt
        r00 = 1.0 + h * Cd[0] * b00; r01 = h * Cd[0] * b01
        r10 = h * Cd[1] * b10; r11 = 1.0 + h * Cd[1] * b11
        s0 = p0 + dt * F0[0] - h * Cd[0] * (b00 * p0 + b01 * p1_)
        s1 = p1_ + dt * (F0[1] - g) - h * Cd[1] * (b10 * p0 + b11 * p1_)
        det = r00 * r11 - r01 * r10
        na = (r11 * s0 - r01 * s1) / det
        nb = (r00 * s1 - r10 * s0) / det
        ma, mb = 0.5 * (p0 + na), 0.5 * (p1_ + nb)
        vma = b00 * ma + b01 * mb
        vmb = b10 * ma + b11 * mb
        nqa, nqb = q0a + dt * vma, q0b + dt * vmb
        done = (abs(nqa - qa) <= 1e-15 * (1.0 + abs(nqa)) and abs(nqb - qb) <= 1e-15 * (1.0 + abs(nqb))
                and abs(na - pa) <= 1e-15 * (abs(na) + abs(nb) + 1e-300)
                and abs(nb - pb) <= 1e-15 * (abs(na) + abs(nb) + 1e-300))
        qa, qb, pa, pb = nqa, nqb, na, nb
        if done:
            break
    x[0], x[1] = qa, qb
    M00, M01, M10, M11 = _arm_mass(mp, x[1])
    C00, C01, C10, C11 = _inv2(M00, M01, M10, M11)
    v[0] = C00 * pa + C01 * pb
    v[1] = C10 * pa + C11 * pb
    vm[0], vm[1] = vma, vmb
