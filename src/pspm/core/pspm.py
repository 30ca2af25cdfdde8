"""Passive set-position modulation, Algorithm 1 and eqs. (3)-(5) of the paper.

Notation as in the paper: ``x`` robot position at the event time t_k, ``y`` received
set-position y(k), ``ybar`` modulated set-position ybar(k), ``K``/``B`` the diagonal spring and
damping gains of the local controller (2), ``E`` the energy reservoir, ``Ebar`` its ceiling,
``dEy``/``dEx`` the energy received with / to be sent with packets, ``D_min`` the harvested
damping dissipation (5).

Units: positions [m] (or [rad] in joint space), K [N/m], B [N s/m], energies [J].
"""
import numpy as np
from numba import njit

#: D_min (5) from the per-axis range of x over the interval (the paper's bound).
DMIN_RANGE = 0
#: D_min as sum_j B dx_j^2 / dt_j over the servo samples of the interval (tighter, still a
#: lower bound of the true dissipation by Cauchy-Schwarz).
DMIN_SAMPLES = 1


@njit(cache=True, inline="always")
def spring_energy(x, ybar, K):
    """Spring energy 1/2 |x - ybar|_K^2 [J] of the coupling (2).

    Parameters
    ----------
    x, ybar : ndarray, shape (n,)
        Position and set-position [m].
    K : ndarray, shape (n,)
        Diagonal spring gains [N/m].
    """
    s = 0.0
    for i in range(x.shape[0]):
        d = x[i] - ybar[i]
        s += K[i] * d * d
    return 0.5 * s


@njit(cache=True)
def project_closed_form(y, x, K, c, out):
    """Nearest point to ``y`` in {z : 1/2 |z - x|_K^2 <= c} for isotropic K (and 1-DOF).

    With K = k I the ellipsoid is a ball centred on x, so the projection scales y - x by
    sqrt(c / Q), Q = 1/2 k |y - x|^2.  Assumes y infeasible (Q > c) and c >= 0.
    """
    Q = spring_energy(y, x, K)
    s = np.sqrt(c / Q) if Q > 0.0 else 0.0
    for i in range(y.shape[0]):
        out[i] = x[i] + s * (y[i] - x[i])


@njit(cache=True)
def project_rootfind(y, x, K, c, out):
    """Nearest point to ``y`` in {z : 1/2 |z - x|_K^2 <= c} for any positive diagonal K.

    KKT of (4): y - ybar = lam K (ybar - x), lam >= 0, so ybar_i - x_i = d_i / (1 + lam K_i)
    with d = y - x, and lam solves g(lam) = 1/2 sum K_i d_i^2 / (1 + lam K_i)^2 - c = 0.
    g is convex and decreasing, so Newton's method started left of the root climbs to it
    monotonically; it is bracketed by the isotropic bounds from K_max and K_min and falls back
    to bisection if a step ever leaves the bracket.  Assumes y infeasible and c > 0.
    """
    n = y.shape[0]
    Q0 = spring_energy(y, x, K)
    kmin, kmax = K[0], K[0]
    for i in range(n):
        kmin = min(kmin, K[i])
        kmax = max(kmax, K[i])
    r = np.sqrt(Q0 / c) - 1.0
    lo, hi = r / kmax, r / kmin
    lam = lo
    for _ in range(200):
        g, dg = -c, 0.0
        for i in range(n):
            d = y[i] - x[i]
            s = 1.0 / (1.0 + lam * K[i])
            g += 0.5 * K[i] * d * d * s * s
            dg -= K[i] * K[i] * d * d * s * s * s
        if g > 0.0:
            lo = lam
        else:
            hi = lam
        # Newton step; bisection where it leaves the bracket or the derivative underflows
        # (a budget c tiny against Q(y) makes (1 + lam K)^-3 underflow)
        new = lam - g / dg if dg != 0.0 else 0.5 * (lo + hi)
        if not (lo <= new <= hi):
            new = 0.5 * (lo + hi)
        if abs(new - lam) <= 1e-15 * max(abs(new), 1e-300) or hi - lo <= 1e-15 * hi:
            lam = new
            break
        lam = new
    for i in range(n):
        out[i] = x[i] + (y[i] - x[i]) / (1.0 + lam * K[i])


@njit(cache=True)
def project(y, x, K, c, out):
    """Solve (4): ybar = argmin |y - ybar| s.t. 1/2 |x - ybar|_K^2 <= c.

    Parameters
    ----------
    y : ndarray, shape (n,)
        Received set-position y(k) [m].
    x : ndarray, shape (n,)
        Robot position x(t_k) [m].
    K : ndarray, shape (n,)
        Diagonal spring gains [N/m], all > 0.
    c : float
        Energy the new spring may hold [J], c = E(k-1) + dEy(k) + D_min(k-1) + 1/2|x - ybar(k-1)|_K^2.
    out : ndarray, shape (n,)
        Filled with ybar(k).  If y is feasible, ybar = y exactly.

    Returns
    -------
    bool
        True if y was feasible (no modulation).
    """
    n = y.shape[0]
    if spring_energy(x, y, K) <= c:
        for i in range(n):
            out[i] = y[i]
        return True
    if c <= 0.0:
        for i in range(n):
            out[i] = x[i]
        return False
    iso = True
    for i in range(1, n):
        if K[i] != K[0]:
            iso = False
    if iso:
        project_closed_form(y, x, K, c, out)
    else:
        project_rootfind(y, x, K, c, out)
    return False


@njit(cache=True)
def modulate(y, x, ybar_prev, K, E_prev, dEy, Dmin_prev, Ebar, echo, ybar):
    """One PSPM event (Algorithm 1, lines 3-12): modulate y(k) and update the reservoir.

    Parameters
    ----------
    y : ndarray, shape (n,)
        Received set-position y(k) [m].
    x : ndarray, shape (n,)
        Robot position x(t_k) [m] (continuous robot: x(t_k^-) = x(t_k)).
    ybar_prev : ndarray, shape (n,)
        Previous modulated set-position ybar(k-1) [m].
    K : ndarray, shape (n,)
        Diagonal spring gains [N/m].
    E_prev : float
        Reservoir E(k-1) [J].
    dEy : float
        Energy received with packets since the previous event [J], >= 0.
    Dmin_prev : float
        Harvested dissipation D_min(k-1) over the previous interval (5) [J], >= 0.
    Ebar : float
        Reservoir ceiling [J].
    echo : bool
        True (the paper): overflow over Ebar is all sent back as dEx.  False: the part of the
        overflow due to the energy just received (dEy) is dissipated (dEd) instead of echoed.
    ybar : ndarray, shape (n,)
        Filled with the modulated set-position ybar(k) [m].

    Returns
    -------
    E, dEx, dEd, dP : float
        New reservoir E(k) [J]; energy to send with the next packet [J]; energy discarded [J];
        modulated spring jump dPbar(k) = 1/2|x - ybar(k)|_K^2 - 1/2|x - ybar(k-1)|_K^2 [J].
        E(k) = E(k-1) + dEy + D_min(k-1) - dP - dEx - dEd, 0 <= E(k) <= Ebar.
    """
    P_prev = spring_energy(x, ybar_prev, K)
    avail = E_prev + dEy + Dmin_prev
    project(y, x, K, avail + P_prev, ybar)          # eq. (4)
    dP = spring_energy(x, ybar, K) - P_prev          # dPbar(k), cf. eq. (3)
    E = avail - dP
    if E < 0.0:      # only round-off of the projection's boundary (|E| ~ 1e-16 J)
        E = 0.0
    dEx, dEd = 0.0, 0.0
    if E > Ebar:     # Algorithm 1, lines 8-9: excess leaves with the next packet
        over = E - Ebar
        if not echo:
            dEd = min(over, dEy)
        dEx = over - dEd
        E = Ebar
    return E, dEx, dEd, dP


@njit(cache=True)
def pay_charge(charge, E_prev, dEy, Dmin_prev, x, ybar_prev, K):
    """The part of an energy charge [J] that an event can pay (Algorithm 1 with a debt).

    A charge is energy the drivers know was put into the system outside (2), e.g. by a
    saturated actuator.  The event pays it out of D_min: at most what the reservoir, the
    energy received and the coupling spring hold together, so that (4) stays feasible
    (ybar = x at worst) and E(k) >= 0; the rest stays a debt for the next events.

    Returns
    -------
    float
        The amount paid, 0 <= paid <= charge [J]; the event then uses D_min(k-1) - paid.
    """
    if charge <= 0.0:
        return 0.0
    avail = E_prev + dEy + Dmin_prev + spring_energy(x, ybar_prev, K)
    return min(charge, max(avail, 0.0))


@njit(cache=True)
def event(enabled, y, x, ybar_prev, K, E_prev, dEy, Dmin_prev, charge, Ebar, echo, ybar):
    """One event of a driver (simulator or runtime): pay a charge, then Algorithm 1.

    With PSPM enabled: the part of ``charge`` [J] (e.g. saturation work) that the event can pay
    (``pay_charge``) comes out of D_min(k-1), then ``modulate``.  Disabled (plain coupling):
    ybar = y and no energy bookkeeping (E = 0).

    Returns
    -------
    E, dEx, dEd, dP, Dmin_used, paid : float
        As ``modulate``, with the D_min actually used (to log as Dmin_prev) and the charge paid.
    """
    if not enabled:
        P_prev = spring_energy(x, ybar_prev, K)
        for i in range(y.shape[0]):
            ybar[i] = y[i]
        return 0.0, 0.0, 0.0, spring_energy(x, ybar, K) - P_prev, 0.0, 0.0
    paid = pay_charge(charge, E_prev, dEy, Dmin_prev, x, ybar_prev, K)
    E, dEx, dEd, dP = modulate(y, x, ybar_prev, K, E_prev, dEy, Dmin_prev - paid, Ebar, echo, ybar)
    return E, dEx, dEd, dP, Dmin_prev - paid, paid


@njit(cache=True, inline="always")
def interval_reset(x, xmax, xmin):
    """Start a new inter-event interval I_k at position x (per-axis max/min of (5))."""
    for i in range(x.shape[0]):
        xmax[i] = x[i]
        xmin[i] = x[i]


@njit(cache=True, inline="always")
def interval_track(x, x_prev, B, dt, xmax, xmin, eps):
    """Track a new servo sample x inside the current interval.

    Updates the per-axis max/min of (5) in place and returns the sample bound
    sum_i B_i (|x_i - x_prev_i| - 2 eps_i)_+^2 / dt [J] of this sample step (for
    ``DMIN_SAMPLES``): with readings off by at most eps_i [m] (an encoder count; 0 for exact
    readings) the true displacement is at least |dx| - 2 eps, so the bound holds for the true
    motion whatever the reading errors.
    """
    s = 0.0
    for i in range(x.shape[0]):
        if x[i] > xmax[i]:
            xmax[i] = x[i]
        if x[i] < xmin[i]:
            xmin[i] = x[i]
        d = abs(x[i] - x_prev[i]) - 2.0 * eps[i]
        if d > 0.0:
            s += B[i] * d * d
    return s / dt


@njit(cache=True, inline="always")
def dmin_range(B, xmax, xmin, dt, eps):
    """D_min of eq. (5): sum_i b_ii (x_i^max - x_i^min)^2 / (t_{k+1} - t_k) [J].

    Parameters
    ----------
    B : ndarray, shape (n,)
        Diagonal damping gains [N s/m].
    xmax, xmin : ndarray, shape (n,)
        Per-axis max and min of x over the interval [m] (of the positions read).
    dt : float
        Interval length t_{k+1} - t_k [s], > 0.
    eps : ndarray, shape (n,)
        Bound of the reading error per axis [m] (0: exact readings).  The true range is at least
        the range read less 2 eps, which is what (5) then uses: a lower bound of the true
        dissipation whatever the reading errors.
    """
    s = 0.0
    for i in range(B.shape[0]):
        d = xmax[i] - xmin[i] - 2.0 * eps[i]
        if d > 0.0:
            s += B[i] * d * d
    return s / dt
