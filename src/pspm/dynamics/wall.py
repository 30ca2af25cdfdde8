"""The rigid wall as a discrete gradient: passive in discrete time for any step.

The wall has the potential U(x) = 1/2 w_K max(0, p)^2 with penetration p = w_side (x - w_x)
(w_side = +1: the wall blocks x > w_x; -1: it blocks x < w_x).  Its force over a step is the
discrete gradient f_w = -(U(x1) - U(x0)) / (x1 - x0) (-U'(x0) if x1 = x0), so f_w vhat T =
U(x0) - U(x1) exactly: the wall stores and returns energy but never makes any, whatever the step.
f_w depends on x1, so it is solved together with the implicit-midpoint step of the body it
stops, in closed form (``wall_step``).  Used by the virtual proxy of Sec. IV (eq. (7),
``pspm.haptics``) and by the robots' physics substeps (``plant``).  May import numpy, numba.
"""
import numpy as np
from numba import njit


@njit(cache=True)
def wall_potential(x, w_side, w_x, w_K):
    """Wall potential U(x) = 1/2 w_K max(0, w_side (x - w_x))^2 [J].

    Parameters
    ----------
    x : float
        Proxy position on the wall's axis [m].
    w_side : float
        +1: the wall blocks x > w_x; -1: it blocks x < w_x.
    w_x : float
        Wall surface position [m].
    w_K : float
        Wall stiffness [N/m], >= 0.
    """
    s = 1.0 if w_side > 0.0 else -1.0
    p = s * (x - w_x)
    if p > 0.0:
        return 0.5 * w_K * p * p
    return 0.0


@njit(cache=True, inline="always")
def _wall_push(p0, p1, e, w_K, c):
    """Unclamped outward push W [N] of the wall over a step, in penetration coordinates.

    W = r + c l with r = (U(p1) - U(p0)) / e the secant slope of U (e = p1 - p0, the step's
    displacement into the wall; r = U'(p0) if e = 0) and l = max(p1, 0) - max(p0, 0) the part of
    that displacement inside the wall; c = w_B / T.  Each contact mode uses the form that has
    no cancellation.
    """
    if p0 <= 0.0:
        if p1 <= 0.0:
            return 0.0                                       # free -> free
        return 0.5 * w_K * p1 * p1 / e + c * p1              # free -> contact (e >= p1 > 0)
    if p1 > 0.0:
        return 0.5 * w_K * (p0 + p1) + c * e                 # contact -> contact
    return 0.5 * w_K * p0 * p0 / (-e) - c * p0               # contact -> free (-e >= p0 > 0)


@njit(cache=True, error_model="numpy", _nrt=False)
def wall_step(M2, B2, K2, ybar, x0, v0, T, f_ext, w_side, w_x, w_K, w_B):
    """One step of (7) on the wall's axis, with the wall force solved exactly with the step.

    The environment force is f = f_ext + f_wall, f_wall = -w_side W, where the outward push
    W = max(0, r + c l) >= 0 (the wall never pulls) with

    - r = (U(x1) - U(x0)) / (p1 - p0): the discrete gradient of U (U'(x0) if x1 = x0);
    - c l: the wall damping, c = w_B / T and l = max(p1, 0) - max(p0, 0) the part of the
      step's penetration displacement e = p1 - p0 that lies inside the wall.  In x coordinates
      this is -w_B phi vhat with phi = l / e in [0, 1] the fraction of the step's displacement
      inside the wall: full damping for a step wholly in contact, none for a free step, the
      inside fraction for a crossing step.  Its work, -w_B phi vhat^2 T <= 0, only dissipates.

    So f_wall vhat T <= U(x0) - U(x1) for every step and any T > 0 (equality if w_B = 0): over
    any sequence the wall returns at most the energy it stored.

    Mode resolution (closed form, no iteration).  In penetration coordinates (e = s d,
    s = w_side) the step is h(e) = 0 with
        h(e) = a e - beta + max(0, r(e) + c l(e)),
        a = 2 (M2 + B2 T/2 + K2 T^2/4) / T^2 > 0,  beta = s (2 M2 v0/T + f_ext - K2 (x0 - ybar)).
    U is convex and C^1, so its secant slope from the fixed point p0, r(e), is continuous and
    non-decreasing in e; l(e) is continuous and non-decreasing; hence h is continuous and
    strictly increasing (slope >= a), h -> -inf / +inf at e -> -inf / +inf: EXACTLY ONE root.
    The only breakpoint is e* = -p0 (p1 = 0), and the sign of h(e*) says on which side the
    root lies.  On each side e h(e) is linear or quadratic (unclamped):
    - p0 <= 0 (free start): h(e*) = -a p0 - beta >= 0: free root e = beta / a.  Otherwise the
      step enters the wall: p1 > 0 solves (a + w_K/2 + c) p1^2 - (2 a p0 + beta + c p0) p1
      + p0 (a p0 + beta) = 0, whose constant term is <= 0, so it has exactly one positive root
      (the other, <= 0, belongs to the wrong mode and is discarded);
    - p0 > 0 (contact start): h(e*) = (w_K/2 - a - c) p0 - beta <= 0: stays in contact, linear
      e = (beta - w_K p0) / (a + w_K/2 + c).  Otherwise the step leaves the wall: e solves
      a e^2 - (beta + c p0) e - w_K p0^2 / 2 = 0, roots of opposite signs, take the negative one.
    Then the no-pull clamp: max(0, .) is non-decreasing too, so if the unclamped root has
    r + c l >= 0 it is the root; else (possible only with w_B > 0, moving outward) the root is
    the force-free e = beta / a.  The quadratics are solved with the cancellation-free root
    formula.  The wall force returned is then evaluated from the final positions (so it is the
    exact secant of the positions returned, to round-off), and v1 from the 2nd line of (7).

    Parameters
    ----------
    M2, B2, K2, ybar, x0, v0, T :
        As in ``proxy_step`` [kg], [N s/m], [N/m], [m], [m], [m/s], [s].
    f_ext : float
        Environment force other than the wall, held over the step [N].
    w_side : float
        +1: the wall blocks x > w_x; -1: it blocks x < w_x.
    w_x : float
        Wall surface position [m].
    w_K : float
        Wall stiffness [N/m], >= 0.
    w_B : float
        Wall damping [N s/m], >= 0.

    Returns
    -------
    x1, v1 : float
        Proxy position [m] and velocity [m/s] at t_{k+1}.
    f : float
        Total environment force f_k = f_ext + f_wall of the step [N] (the f of (7) and (8)).
    """
    s = 1.0 if w_side > 0.0 else -1.0
    a = 2.0 * (M2 + 0.5 * B2 * T + 0.25 * K2 * T * T) / (T * T)
    beta = s * (2.0 * M2 * v0 / T + f_ext - K2 * (x0 - ybar))
    c = w_B / T
    k = w_K
    p0 = s * (x0 - w_x)
    if p0 <= 0.0:
        if -a * p0 - beta >= 0.0:                 # h(e*) >= 0: free -> free
            e = beta / a
            p1 = p0 + e
        else:                                     # free -> contact
            qa = a + 0.5 * k + c
            qb = -(2.0 * a * p0 + beta + c * p0)
            qc = p0 * (a * p0 + beta)             # <= 0 in this branch
            sq = np.sqrt(qb * qb - 4.0 * qa * qc)
            if qb <= 0.0:
                p1 = (-qb + sq) / (2.0 * qa)
            else:
                p1 = -2.0 * qc / (qb + sq)
            e = p1 - p0
    else:
        if (0.5 * k - a - c) * p0 - beta <= 0.0:  # h(e*) <= 0: contact -> contact
            e = (beta - k * p0) / (a + 0.5 * k + c)
            p1 = p0 + e
        else:                                     # contact -> free
            qb = -(beta + c * p0)
            qc = -0.5 * k * p0 * p0               # < 0 unless w_K = 0 (then qb > 0)
            sq = np.sqrt(qb * qb - 4.0 * a * qc)
            if qb >= 0.0:
                e = (-qb - sq) / (2.0 * a)
            else:
                e = 2.0 * qc / (-qb + sq)
            p1 = p0 + e
    if _wall_push(p0, p1, e, k, c) < 0.0:         # the wall would pull: force-free step
        e = beta / a
        p1 = p0 + e
    # The crossing modes land on the surface side given by p1; build x1 from whichever of
    # x0 + d or the surface offset is the better-conditioned sum.
    if (p0 <= 0.0) != (p1 <= 0.0):
        x1 = w_x + s * p1
    else:
        x1 = x0 + s * e
    # Evaluate the wall force from the positions actually returned: exact discrete gradient.
    e1 = s * (x1 - x0)
    p1 = s * (x1 - w_x)
    W = max(_wall_push(p0, p1, e1, k, c), 0.0)     # the wall never pulls
    f = f_ext - s * W
    v1 = 2.0 * (x1 - x0) / T - v0                 # eq. (7), 2nd line
    return x1, v1, f
