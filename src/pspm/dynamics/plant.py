"""One servo tick of a robot: the applied control held (zero-order hold), the plant (1)
integrated over physics substeps with the operator and the wall, and the exact port work.

Shared by the simulator's compiled loop and the real-time runtime's simulated device, so both
integrate the same physics.  Each substep is ``robots.substep``, whose kinetic energy balance is
exact; the operator's impedance enters it at the substep's midpoint (implicitly, so that stiff
hands stay stable for any step) and, for a point mass, the wall as its discrete gradient
(``wall.wall_step``: it never makes energy, for any step; on an arm's joint at the midpoint),
and the work of the external forces f on the robot over each substep, f . (x1 - x0), is summed
into the port work W.  So over a
tick, exactly:

    ke(t + Ts) - ke(t) = tau . dx + W_tick - friction losses (>= 0).
"""
import numpy as np
from numba import njit

from pspm.dynamics.interaction import operator_force, wall_force
from pspm.dynamics.robots import substep
from pspm.dynamics.wall import wall_step


@njit(cache=True, inline="always")
def _axis_substep(m, F0, b, kh, bh, xhi, vhi, inv_free, wall, w_side, w_x, w_K, w_B, xi, vi, dt):
    """One point-mass axis over one substep (``robots.substep`` in closed form): the implicit
    midpoint rule with the hand's impedance at the midpoint, and on the wall's axis the wall's
    discrete-gradient force solved with the step (``wall.wall_step``: the wall never makes
    energy, for any step).  ``inv_free``: 1 / the free step's effective mass term.  Returns
    (x1, v1, the external force over the substep without the push)."""
    # m (v1 - v) = dt [F0 + kh (xh - xm) + bh (vh - vm) - b vm + f_wall], xm = x + dt vm / 2
    if wall:
        # the same step as (7) with M = m, B = b + bh, K = kh, ybar = xh, f = F0 + bh vh
        fa = F0 + bh * vhi
        x1, v1, f = wall_step(m, b + bh, kh, xhi, xi, vi, dt, fa, w_side, w_x, w_K, w_B)
        vm = 0.5 * (v1 + vi)
        return x1, v1, kh * (xhi - 0.5 * (xi + x1)) + bh * (vhi - vm) + (f - fa)
    vm = (2.0 * m * vi + dt * (F0 + kh * (xhi - xi) + bh * vhi)) * inv_free
    xm = xi + 0.5 * dt * vm
    return xi + dt * vm, 2.0 * vm - vi, kh * (xhi - xm) + bh * (vhi - vm)


@njit(cache=True, inline="always")
def _axis_setup(s, i, mp, fric, tau, push, hand, Kh, Bh, dt):
    """The per-tick constants of axis i of a point mass s: (m, b, F, kh, bh, 1 / the free step's
    effective mass term)."""
    mi, bi, Fi = mp[s, i], fric[s, i], tau[s, i] + push[i]
    kh, bh = (Kh[i], Bh[i]) if hand else (0.0, 0.0)
    inv_free = 1.0 / (2.0 * mi + dt * (bi + bh) + 0.5 * dt * dt * kh)
    return mi, bi, Fi, kh, bh, inv_free


@njit(cache=True, inline="always")
def _axis_step(k, i, mi, bi, Fi, kh, bh, inv_free, hand, xh_sub, vh_sub, on_wall, w_side, w_x, w_K, w_B, pushi,
               xi, vi, wk, dd, dt):
    """Substep k of a point-mass axis: (x1, v1, the port work and the sum of squared mean
    velocities so far)."""
    v_old, x_old = vi, xi
    xhk, vhk = (xh_sub[k, i], vh_sub[k, i]) if hand else (0.0, 0.0)
    xi, vi, fe = _axis_substep(mi, Fi, bi, kh, bh, xhk, vhk, inv_free, on_wall, w_side, w_x, w_K, w_B, xi, vi, dt)
    wk += (fe + pushi) * (xi - x_old)
    vmid = 0.5 * (v_old + vi)                    # the substep's (x1 - x0) / dt
    dd += vmid * vmid
    return xi, vi, wk, dd


@njit(cache=True, error_model="numpy", _nrt=False)
def plant_pair_tick(mp, fric, B, x, v, tau, hand, Kh, Bh, xh_sub, vh_sub, push, nopush, op_side,
                    w_on, w_axis, w_side, w_x, w_K, w_B, nsub, dt):
    """``plant_tick`` of both robots of a pair of 1-DOF point masses, their substeps interleaved
    (two independent dependency chains in one loop, which the processor overlaps): the same
    arithmetic, so the same results bit for bit as two ``plant_tick`` calls (tested).

    ``op_side`` is the robot the operator holds (``hand``: grasping; ``push`` its open-loop
    force; ``nopush`` zeros for the other); ``w_*`` (2,) the walls of both robots.  Returns
    (port_work, dissipation) of robot 0, then of robot 1 [J].
    """
    h0, h1 = hand and op_side == 0, hand and op_side == 1
    p0, p1 = (push, nopush) if op_side == 0 else (nopush, push)
    m0, b0, F0, kh0, bh0, inv0 = _axis_setup(0, 0, mp, fric, tau, p0, h0, Kh, Bh, dt)
    m1, b1, F1, kh1, bh1, inv1 = _axis_setup(1, 0, mp, fric, tau, p1, h1, Kh, Bh, dt)
    wall0, wall1 = w_on[0] and w_axis[0] == 0, w_on[1] and w_axis[1] == 0
    xa, va, xb, vb = x[0, 0], v[0, 0], x[1, 0], v[1, 0]
    wka, dda, wkb, ddb = 0.0, 0.0, 0.0, 0.0
    for k in range(nsub):
        xa, va, wka, dda = _axis_step(k, 0, m0, b0, F0, kh0, bh0, inv0, h0, xh_sub, vh_sub, wall0, w_side[0], w_x[0],
                                      w_K[0], w_B[0], p0[0], xa, va, wka, dda, dt)
        xb, vb, wkb, ddb = _axis_step(k, 0, m1, b1, F1, kh1, bh1, inv1, h1, xh_sub, vh_sub, wall1, w_side[1], w_x[1],
                                      w_K[1], w_B[1], p1[0], xb, vb, wkb, ddb, dt)
    x[0, 0], v[0, 0], x[1, 0], v[1, 0] = xa, va, xb, vb
    # as plant_tick sums its axes (from 0.0)
    d0 = 0.0
    d0 += B[0, 0] * dda * dt
    w0 = 0.0
    w0 += wka
    d1 = 0.0
    d1 += B[1, 0] * ddb * dt
    w1 = 0.0
    w1 += wkb
    return w0, d0, w1, d1


@njit(cache=True, error_model="numpy", _nrt=False)
def plant_tick(s, model, mp, fric, B, x, v, tau, hand, Kh, Bh, xh_sub, vh_sub, push,
               wall, w_axis, w_side, w_x, w_K, w_B, nsub, dt, F0, Cd, vm, x0, v0, M):
    """Advance robot s: x[s], v[s] (in place) over nsub substeps of dt [s] with tau[s] held.

    The per-robot arrays ``mp, fric, B, x, v, tau`` are indexed by robot (first axis), so a
    caller with one robot passes arrays of shape (1, .) and s = 0 (no views on the hot path).

    Parameters
    ----------
    model, mp, fric : int, ndarray, ndarray
        Robot model code, its parameters and internal viscous friction [N s/m] (see ``robots``).
    B : ndarray, shape (n,)
        Damping gains of (2) [N s/m] (for the continuous damping dissipation int xd^T B xd dt).
    tau : ndarray, shape (n,)
        The control force applied [N] (saturated by the caller), held over the tick.
    hand : bool
        Operator grasping: impedance K_h (x_h - x) + B_h (v_h - v).
    xh_sub, vh_sub : ndarray, shape (nsub, n)
        The hand's reference position [m] and velocity [m/s] at the midpoint of each substep
        (``interaction.hand_over_tick``): the hand moves on through the tick.
    push : ndarray, shape (n,)
        Open-loop operator force [N] (zeros for none).
    wall : bool
        Rigid wall on coordinate ``w_axis`` (see ``interaction.wall_force``).
    F0, Cd, vm, x0, v0, M : ndarray
        Scratch space, shapes (n,) x 5 and (n, n).

    Returns
    -------
    port_work : float
        Work of the external forces (operator, push, wall) on the robot over the tick [J],
        exact with the plant's integrator: sum over substeps of f(x_mid, v_mid) . dx.
    dissipation : float
        int xd^T B xd dt over the tick [J] along the substeps' path (each at its mean velocity
        (x1 - x0) / dt): what the damping of (2) would dissipate if it acted continuously.  D_min
        (5) and the samples bound are below it (Cauchy-Schwarz), per interval, exactly.
    """
    n = x.shape[1]
    diss = 0.0
    work = 0.0
    if model == 0:        # point mass: per axis, scalars only (the hot path)
        for i in range(n):
            xi, vi = x[s, i], v[s, i]
            mi, bi, Fi, kh, bh, inv_free = _axis_setup(s, i, mp, fric, tau, push, hand, Kh, Bh, dt)
            on_wall = wall and i == w_axis
            dd = 0.0
            wk = 0.0
            for k in range(nsub):
                xi, vi, wk, dd = _axis_step(k, i, mi, bi, Fi, kh, bh, inv_free, hand, xh_sub, vh_sub, on_wall, w_side,
                                            w_x, w_K, w_B, push[i], xi, vi, wk, dd, dt)
            x[s, i], v[s, i] = xi, vi
            diss += B[s, i] * dd * dt
            work += wk
        return work, diss
    for k in range(nsub):
        # the hand's impedance and the wall implicitly, at the midpoint (see robots.substep)
        for i in range(n):
            x0[i] = x[s, i]
            v0[i] = v[s, i]
            F0[i] = tau[s, i] + push[i]
            Cd[i] = fric[s, i]
            if hand:
                F0[i] += Kh[i] * (xh_sub[k, i] - x0[i]) + Bh[i] * vh_sub[k, i]
                Cd[i] += Bh[i] + 0.5 * dt * Kh[i]
        a = w_axis
        contact = False
        substep(model, mp[s], F0, Cd, x[s], v[s], dt, M, vm)
        if wall and w_side * (x0[a] + 0.5 * dt * vm[a] - w_x) > 0.0:
            for i in range(n):          # (loops: the simulator's tick loop runs without an allocator)
                x[s, i] = x0[i]
                v[s, i] = v0[i]
            F0[a] -= w_K * (x0[a] - w_x)
            Cd[a] += w_B + 0.5 * dt * w_K
            substep(model, mp[s], F0, Cd, x[s], v[s], dt, M, vm)
            p = w_side * (x0[a] + 0.5 * dt * vm[a] - w_x)
            contact = p > 0.0 and w_K * p + w_B * w_side * vm[a] > 0.0
            if not contact:         # no consistent contact at this resolution: the free step
                for i in range(n):
                    x[s, i] = x0[i]
                    v[s, i] = v0[i]
                F0[a] += w_K * (x0[a] - w_x)
                Cd[a] -= w_B + 0.5 * dt * w_K
                substep(model, mp[s], F0, Cd, x[s], v[s], dt, M, vm)
        for i in range(n):
            xm = x0[i] + 0.5 * dt * vm[i]
            fe = push[i]
            if hand:
                fe += operator_force(Kh[i], Bh[i], xh_sub[k, i], vh_sub[k, i], xm, vm[i])
            if contact and i == a:
                fe += wall_force(w_side, w_x, w_K, w_B, xm, vm[i])
            work += fe * (x[s, i] - x0[i])
            diss += B[s, i] * vm[i] * vm[i] * dt
    return work, diss


def plant_scratch(n):
    """Scratch arrays of ``plant_tick`` for n coordinates: (F0, Cd, vm, x0, v0, M)."""
    return (np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((n, n)))
