"""One servo tick of a robot: the control held (zero-order hold), saturated by the actuator,
the plant (1) integrated over physics substeps with the operator and the wall.

Shared by the simulator's compiled loop and the real-time runtime's simulated device, so both
integrate the same physics.
"""
from numba import njit

from pspm.dynamics.interaction import operator_force, wall_force
from pspm.dynamics.robots import step


@njit(cache=True, inline="always")
def plant_tick(s, model, mp, fric, flim, B, x, v, tau, hand, Kh, Bh, xh, vh, push,
               wall, w_axis, w_side, w_x, w_K, w_B, nsub, dt, u, M, C, tau_cmd, x_start):
    """Advance robot s: x[s], v[s] (in place) over nsub substeps of dt [s] with tau[s] held.

    The per-robot arrays ``mp, fric, B, x, v, tau`` are indexed by robot (first axis), so a
    caller with one robot passes arrays of shape (1, .) and s = 0 (no views on the hot path).

    Parameters
    ----------
    model, mp, fric : int, ndarray, ndarray
        Robot model code, its parameters and internal viscous friction [N s/m] (see ``robots``).
    flim : float
        Actuator saturation |tau_i| <= flim [N]; tau is clipped in place.
    B : ndarray, shape (n,)
        Damping gains of (2) [N s/m] (for the true dissipation int xd^T B xd dt).
    tau : ndarray, shape (n,)
        Commanded control (2) [N], held over the tick; clipped in place.
    hand : bool
        Operator grasping: impedance K_h (x_h - x) + B_h (v_h - v) with xh, vh held.
    push : ndarray, shape (n,)
        Open-loop operator force [N] (zeros for none).
    wall : bool
        Rigid wall on coordinate ``w_axis`` (see ``interaction.wall_force``).
    u, M, C, tau_cmd, x_start : ndarray
        Scratch space, shapes (n,), (n, n), (n, n), (n,), (n,).

    Returns
    -------
    clipped : bool
        Whether the actuator saturated.
    sat_work : float
        Energy the saturated actuator put in beyond the commanded control,
        max(0, (tau_sat - tau) . dx) [J]: the reservoir pays for it at the next event.
    dissipation : float
        int xd^T B xd dt over the tick [J] (trapezoid on the substeps).
    """
    n = x.shape[1]
    clipped = False
    for i in range(n):
        tau_cmd[i] = tau[s, i]
        x_start[i] = x[s, i]
        if tau[s, i] > flim:
            tau[s, i] = flim
            clipped = True
        elif tau[s, i] < -flim:
            tau[s, i] = -flim
            clipped = True
    diss = 0.0
    if model == 0:        # point mass: per axis, scalars only (the hot path)
        for i in range(n):
            xi, vi = x[s, i], v[s, i]
            inv_m, bi, ui = 1.0 / mp[s, i], fric[s, i], tau[s, i] + push[i]
            kh, bh, xhi, vhi = (Kh[i], Bh[i], xh[i], vh[i]) if hand else (0.0, 0.0, 0.0, 0.0)
            on_wall = wall and i == w_axis
            dd = 0.0
            for _ in range(nsub):
                fi = kh * (xhi - xi) + bh * (vhi - vi)
                if on_wall:
                    fi += wall_force(w_side, w_x, w_K, w_B, xi, vi)
                v_old = vi
                vi += dt * (ui + fi - bi * vi) * inv_m
                xi += dt * vi
                dd += v_old * v_old + vi * vi
            x[s, i], v[s, i] = xi, vi
            diss += 0.5 * B[s, i] * dd * dt
    else:
        for _ in range(nsub):
            dv = 0.0
            for i in range(n):
                fi = push[i]
                if hand:
                    fi += operator_force(Kh[i], Bh[i], xh[i], vh[i], x[s, i], v[s, i])
                if wall and i == w_axis:
                    fi += wall_force(w_side, w_x, w_K, w_B, x[s, i], v[s, i])
                u[i] = tau[s, i] + fi
                dv += B[s, i] * v[s, i] * v[s, i]
            step(model, mp[s], fric[s], x[s], v[s], u, dt, M, C)
            for i in range(n):
                dv += B[s, i] * v[s, i] * v[s, i]
            diss += 0.5 * dv * dt
    w = 0.0
    if clipped:
        for i in range(n):
            w += (tau[s, i] - tau_cmd[i]) * (x[s, i] - x_start[i])
    return clipped, max(w, 0.0), diss
