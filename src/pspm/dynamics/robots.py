"""Robot models of eq. (1): M(x) xdd + C(x, xd) xd = tau + f (plus internal viscous friction).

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


@njit(cache=True)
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


@njit(cache=True)
def kinetic_energy(model, mp, x, v, M):
    """Kinetic energy 1/2 xd^T M(x) xd [J]; ``M`` is scratch space (n, n)."""
    mass_matrix(model, mp, x, M)
    n = x.shape[0]
    s = 0.0
    for i in range(n):
        for j in range(n):
            s += v[i] * M[i, j] * v[j]
    return 0.5 * s


@njit(cache=True)
def _solve_spd(M, b):
    """Solve M a = b in place of b for a small symmetric positive definite M (Cholesky, no
    BLAS: numba's linear algebra would need scipy)."""
    n = b.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = np.sqrt(s) if i == j else s / L[j, j]
    for i in range(n):                 # L z = b
        s = b[i]
        for k in range(i):
            s -= L[i, k] * b[k]
        b[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):     # L^T a = z
        s = b[i]
        for k in range(i + 1, n):
            s -= L[k, i] * b[k]
        b[i] = s / L[i, i]


@njit(cache=True)
def step(model, mp, friction, x, v, u, dt, M, C):
    """Advance (1) by dt [s] with the total generalised force u = tau + f held (in place).

    Semi-implicit (symplectic) Euler: xd += dt M^-1 (u - C xd - b xd), then x += dt xd, with
    ``friction`` b (n,) the device's small internal viscous friction [N s/m].
    """
    n = x.shape[0]
    mass_matrix(model, mp, x, M)
    if model == 0:
        for i in range(n):
            v[i] += dt * (u[i] - friction[i] * v[i]) / mp[i]
    else:
        coriolis_matrix(model, mp, x, v, C)
        a = np.empty(n)
        for i in range(n):
            s = u[i] - friction[i] * v[i]
            for j in range(n):
                s -= C[i, j] * v[j]
            a[i] = s
        _solve_spd(M, a)
        for i in range(n):
            v[i] += dt * a[i]
    for i in range(n):
        x[i] += dt * v[i]
