"""One servo tick of a robot: the applied control held (zero-order hold), the plant (1)
integrated over physics substeps with the operator and the wall, and the exact port work.

Shared by the simulator's compiled loop and the real-time runtime's simulated device, so both
integrate the same physics.  Each substep is ``robots.substep``, whose kinetic energy balance is
exact; the operator's impedance and the wall enter it at the substep's midpoint (implicitly, so
that stiff walls and hands stay stable and lossless for any step), and the work of the external
forces f on the robot, f(x_mid, v_mid) . (x1 - x0), is summed into the port work W.  So over a
tick, exactly:

    ke(t + Ts) - ke(t) = tau . dx + W_tick - friction losses (>= 0).
"""
import numpy as np
from numba import njit

from pspm.dynamics.interaction import operator_force, wall_force
from pspm.dynamics.robots import substep


@njit(cache=True, inline="always")
def _axis_substep(m2, F0, kh, bh, xhi, vhi, inv_free, wall, w_side, w_x, w_K, w_B, inv_contact, xi, vi, dt):
    """One point-mass axis over one substep (``robots.substep`` in closed form, the wall's mode
    solved at the midpoint).  ``inv_free``, ``inv_contact``: 1 / the effective mass terms of the
    two modes.  Returns (x1, v1, f_ext at the midpoint without the push)."""
    # implicit midpoint: m (v1 - v) = dt [F0 + kh (xh - xm) + bh (vh - vm) - b vm + f_wall(xm, vm)]
    num = m2 * vi + dt * (F0 + kh * (xhi - xi) + bh * vhi)
    vm = num * inv_free
    fw = 0.0
    if wall and w_side * (xi + 0.5 * dt * vm - w_x) > 0.0:
        # in contact at the midpoint: f_wall = -K_w (xm - x_w) - B_w vm, if it pushes
        vc = (num - dt * w_K * (xi - w_x)) * inv_contact
        p = w_side * (xi + 0.5 * dt * vc - w_x)
        push = w_K * p + w_B * w_side * vc
        if p > 0.0 and push > 0.0:
            vm = vc
            fw = -w_side * push
        # else no consistent contact at this step's resolution: the free step (f_wall = 0)
    xm = xi + 0.5 * dt * vm
    fh = kh * (xhi - xm) + bh * (vhi - vm)
    return xi + dt * vm, 2.0 * vm - vi, fh + fw


@njit(cache=True, inline="always")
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
        int xd^T B xd dt over the tick [J] (trapezoid on the substeps): what the damping of (2)
        would dissipate if it acted continuously.
    """
    n = x.shape[1]
    diss = 0.0
    work = 0.0
    if model == 0:        # point mass: per axis, scalars only (the hot path)
        for i in range(n):
            xi, vi = x[s, i], v[s, i]
            m2, bi, Fi = 2.0 * mp[s, i], fric[s, i], tau[s, i] + push[i]
            kh, bh = (Kh[i], Bh[i]) if hand else (0.0, 0.0)
            on_wall = wall and i == w_axis
            den = m2 + dt * (bi + bh) + 0.5 * dt * dt * kh
            inv_free = 1.0 / den
            inv_contact = 1.0 / (den + dt * w_B + 0.5 * dt * dt * w_K) if on_wall else 0.0
            dd = 0.0
            wk = 0.0
            for k in range(nsub):
                v_old, x_old = vi, xi
                xhk, vhk = (xh_sub[k, i], vh_sub[k, i]) if hand else (0.0, 0.0)
                xi, vi, fe = _axis_substep(m2, Fi, kh, bh, xhk, vhk, inv_free, on_wall, w_side, w_x, w_K, w_B,
                                           inv_contact, xi, vi, dt)
                wk += (fe + push[i]) * (xi - x_old)
                dd += v_old * v_old + vi * vi
            x[s, i], v[s, i] = xi, vi
            diss += 0.5 * B[s, i] * dd * dt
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
            diss += 0.5 * B[s, i] * (v0[i] * v0[i] + v[s, i] * v[s, i]) * dt
    return work, diss


def plant_scratch(n):
    """Scratch arrays of ``plant_tick`` for n coordinates: (F0, Cd, vm, x0, v0, M)."""
    return (np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros((n, n)))
