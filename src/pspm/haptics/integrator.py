"""Virtual proxy of the slow, varying-rate VE: the passive integrator (7) and a passive wall.

Notation as in the paper, per axis (M2, B2, K2 diagonal, so the axes decouple): ``x0``, ``v0``
the proxy state at t_k, ``x1``, ``v1`` at t_{k+1} = t_k + T, ``ybar`` the modulated
set-position ybar(k) held over the step, ``f`` the environment force f_k of the step,
``vhat = (v1 + v0) / 2``.  Eq. (7):

    M2 (v1 - v0)/T + B2 vhat + K2 ((x1 + x0)/2 - ybar) = f,      vhat = (x1 - x0)/T.

Multiplying the first equation by vhat T = x1 - x0 gives the exact discrete energy balance

    1/2 M2 (v1^2 - v0^2) + 1/2 K2 [(x1 - ybar)^2 - (x0 - ybar)^2] = f vhat T - B2 vhat^2 T,

so the proxy is passive in discrete time for any T_k > 0, which is what the hybrid passivity (8)
needs from the VE side.

The virtual wall has the potential U(x) = 1/2 w_K max(0, p)^2 with penetration
p = w_side (x - w_x) (w_side = +1: the wall blocks x > w_x; -1: it blocks x < w_x).  Its force
over a step is the discrete gradient f_w = -(U(x1) - U(x0)) / (x1 - x0) (-U'(x0) if x1 = x0),
so f_w vhat T = U(x0) - U(x1) exactly: the wall stores and returns energy but never makes any,
whatever the step sizes.  f_w depends on x1, so it is solved together with (7), in closed form
(see ``proxy_step_wall``).  An explicit penalty force -w_K p(x0) has no such property and
explodes for a light proxy at slow rates (1 g, 50 ms, w_K = 2e4 N/m: w T ~ 200).

Units: positions [m], velocities [m/s], forces [N], M2 [kg], B2 and w_B [N s/m], K2 and w_K
[N/m], T [s], energies [J].
"""
from numba import njit

from pspm.dynamics.wall import wall_potential, wall_step  # noqa: F401  (wall_potential: re-exported)


@njit(cache=True)
def proxy_step(M2, B2, K2, ybar, x0, v0, T, f):
    """One step of (7) on one axis for a given environment force f held over the step.

    (7) is linear in (x1, v1).  With d = x1 - x0 and v1 = 2 d / T - v0 (second equation), the
    first one reads (2 A / T^2) d = 2 M2 v0 / T + f - K2 (x0 - ybar), with the effective mass
    A = M2 + B2 T/2 + K2 T^2/4 > 0.

    Parameters
    ----------
    M2 : float
        Proxy mass [kg], > 0.
    B2 : float
        Damping to the set-position [N s/m], >= 0.
    K2 : float
        Spring to the set-position [N/m], >= 0.
    ybar : float
        Modulated set-position ybar(k) held over the step [m].
    x0, v0 : float
        Proxy position [m] and velocity [m/s] at t_k.
    T : float
        Step T_k = t_{k+1} - t_k [s], > 0.
    f : float
        Environment force f_k of the step [N].

    Returns
    -------
    x1, v1 : float
        Proxy position [m] and velocity [m/s] at t_{k+1}.
    """
    A = M2 + 0.5 * B2 * T + 0.25 * K2 * T * T
    d = (M2 * v0 * T + 0.5 * T * T * (f - K2 * (x0 - ybar))) / A      # eq. (7)
    x1 = x0 + d
    v1 = 2.0 * (x1 - x0) / T - v0                                     # eq. (7), 2nd line
    return x1, v1


#: one step of (7) with the discrete-gradient wall (``pspm.dynamics.wall.wall_step``)
proxy_step_wall = wall_step


@njit(cache=True)
def ve_step(M2, B2, K2, ybar, x, v, T, f_ext, wall_axis, w_on, w_side, w_x, w_K, w_B,
            x_next, v_next, f_out):
    """One VE update of the n-DOF proxy with (7), axis by axis, the wall on ``wall_axis``.

    Parameters
    ----------
    M2, B2, K2 : ndarray, shape (n,)
        Diagonal proxy mass [kg], damping [N s/m] and spring [N/m] gains of (7).
    ybar : ndarray, shape (n,)
        Modulated set-position ybar(k) [m].
    x, v : ndarray, shape (n,)
        Proxy position [m] and velocity [m/s] at t_k.
    T : float
        Step T_k [s], > 0.
    f_ext : ndarray, shape (n,)
        Environment force other than the wall, held over the step [N].
    wall_axis : int
        Axis the wall acts on.
    w_on : bool
        Whether the wall exists.
    w_side, w_x, w_K, w_B : float
        Wall side (+1/-1), surface [m], stiffness [N/m], damping [N s/m]
        (see ``proxy_step_wall``).
    x_next, v_next : ndarray, shape (n,)
        Filled with the state at t_{k+1} [m], [m/s].
    f_out : ndarray, shape (n,)
        Filled with the total environment force f_k of (7) per axis [N].
    """
    for i in range(x.shape[0]):
        if w_on and i == wall_axis:
            x1, v1, f = proxy_step_wall(M2[i], B2[i], K2[i], ybar[i], x[i], v[i], T, f_ext[i],
                                        w_side, w_x, w_K, w_B)
        else:
            f = f_ext[i]
            x1, v1 = proxy_step(M2[i], B2[i], K2[i], ybar[i], x[i], v[i], T, f)
        x_next[i] = x1
        v_next[i] = v1
        f_out[i] = f


@njit(cache=True)
def step_dissipation(B2, v0, v1, T):
    """Exact dissipation of one step of (7) by the damper B2: sum_i B2_i vhat_i^2 T [J].

    Parameters
    ----------
    B2 : ndarray, shape (n,)
        Diagonal damping gains [N s/m].
    v0, v1 : ndarray, shape (n,)
        Velocities at t_k and t_{k+1} [m/s].
    T : float
        Step T_k [s].
    """
    s = 0.0
    for i in range(B2.shape[0]):
        vh = 0.5 * (v0[i] + v1[i])
        s += B2[i] * vh * vh
    return s * T
