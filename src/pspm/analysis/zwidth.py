"""The analytic Z-width bound of a sampled virtual wall (Colgate & Schenkel 1997; Colgate & Brown 1994).

A wall tau = -K (x_k - x_w) - B v_k computed at the servo ticks t_k = k T and held over each
tick (zero-order hold), rendered on a device of mass m and viscous damping b, is passive iff

    b > K T / 2 + |B|        with the backward-difference velocity v_k = (x_k - x_(k-1)) / T

(Colgate & Schenkel, "Passivity of a class of sampled-data systems: application to haptic
interfaces", J. Robotic Systems 14(1), 1997; Colgate & Brown, "Factors affecting the Z-Width of a
haptic display", ICRA 1994), independent of m.  Derivation, per tick with dx_k = x_(k+1) - x_k:
the held spring releases 1/2 K dx_k^2 beyond its stored energy, the damper takes
(B / T) dx_(k-1) dx_k (>= -(|B| / 2T)(dx_(k-1)^2 + dx_k^2)), and the device's damping at least
(b / T) dx_k^2 (Cauchy-Schwarz); summed over any window, no energy is made iff
b / T > K / 2 + |B| / T, and an oscillation at the Nyquist rate (B > 0) or a steady motion (B < 0)
makes energy beyond it.  With the exact sampled velocity v_k = v(t_k) the damper's sample
is B v_k dx_k = B v^2 T + O(T^2), so to first order in T the condition is

    b + B > K T / 2          (exact velocity; for B = 0: K < 2 b / T exactly as above).

Units: b, B [N s/m], T [s], K [N/m].  ``colgate_bound`` lives with the sampled-data accounting
(``pspm.core.sampled``) so that the config's checks (``scenarios.conditions``, a lower layer) use
the same one; it is re-exported here.

The Z-width as data (``pspm zwidth``; ``pspm.sweep.zwidth`` runs the points and calls these):
``fit_displayed``, the stiffness and damping a run displays at the device, a least-squares fit
of the wall force against penetration and velocity over the in-contact ticks in the
energy-consistent form (a zero-order-hold wall of stiffness K shows K and a damping near
B - K T / 2, so b + B_displayed >= 0 is the passivity of the device and wall together);
``passive_boundary``, per wall damping B the largest K of a grid up to which every run is
passive, and ``bisect_next`` the next K of a bisection of its bracket; ``summarize``, the
boundary per method against ``colgate_bound``.  May import: numpy, pspm.core.
"""
import math
from dataclasses import dataclass

import numpy as np

from pspm.core.sampled import colgate_bound  # noqa: F401  (re-exported)


@dataclass(frozen=True)
class DisplayedImpedance:
    """The impedance a wall displays at the device (``fit_displayed``).

    Attributes
    ----------
    K : float
        Displayed stiffness [N/m] (NaN: too few in-contact ticks).
    B : float
        Displayed damping [N s/m] (b + B < 0: the device and wall together are active).
    r2 : float
        Coefficient of determination of the fit (1: the force is exactly -K p - B v).
    rms : float
        RMS residual of the force [N].
    n : int
        In-contact ticks fitted.
    """

    K: float
    B: float
    r2: float
    rms: float
    n: int


#: fewest in-contact ticks ``fit_displayed`` fits
MIN_TICKS = 8


def fit_displayed(t, p, f):
    """The stiffness and damping a one-sided wall displays at the device, by least squares.

    Tick k runs from ``t[k]`` to ``t[k+1]`` with the force ``f[k]`` held over it.  The force is
    regressed on the tick's mid-penetration and mean velocity::

        f[k] ~ -K_d (p[k] + p[k+1]) / 2 - B_d (p[k+1] - p[k]) / (t[k+1] - t[k])

    over the ticks in contact at both ends (p > 0).  This is the form whose work is exact: the
    work of the fitted force over the tick is minus the change of 1/2 K_d p^2 less B_d v^2 dt, so
    the device (damping b) and the wall are passive as they display iff b + B_d >= 0.  A wall
    held with exact sampled velocity shows K_d = K, B_d = B - K T / 2 + O((w T)^2).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Servo tick times [s].
    p : ndarray, shape (N,)
        Penetration into the wall at the ticks [m] (> 0: in contact).
    f : ndarray, shape (N,)
        The wall's force on the device along the penetration, held from ``t[k]`` to ``t[k+1]``
        [N] (pushing out: < 0).

    Returns
    -------
    DisplayedImpedance
        NaN values with fewer than ``MIN_TICKS`` in-contact ticks.
    """
    t, p, f = (np.asarray(a, float) for a in (t, p, f))
    dt = np.diff(t)
    inside = (p[:-1] > 0) & (p[1:] > 0) & np.isfinite(p[:-1]) & np.isfinite(p[1:]) & np.isfinite(f[:-1])
    n = int(inside.sum())
    if n < MIN_TICKS:
        return DisplayedImpedance(math.nan, math.nan, math.nan, math.nan, n)
    pm = 0.5 * (p[:-1] + p[1:])[inside]
    vm = (np.diff(p) / dt)[inside]
    y = f[:-1][inside]
    A = np.column_stack([-pm, -vm])
    # scale the columns so the solve does not depend on the units' magnitudes (mm against m/s)
    s = np.maximum(np.abs(A).max(axis=0), 1e-300)
    coef, *_ = np.linalg.lstsq(A / s, y, rcond=None)
    K, B = coef / s
    res = y - A @ np.array([K, B])
    ss_tot = float(((y - y.mean()) ** 2).sum())
    ss_res = float((res * res).sum())
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else math.nan
    return DisplayedImpedance(float(K), float(B), float(r2), float(math.sqrt(ss_res / n)), n)


@dataclass(frozen=True)
class Boundary:
    """The edge of the passive region along K at one wall damping B (``passive_boundary``).

    Attributes
    ----------
    B : float
        Wall damping [N s/m].
    K_passive : float
        The largest K [N/m] up to which every run tried is passive (NaN: not even the smallest).
    K_active : float
        The smallest K [N/m] above it that is not passive (NaN: every K tried is passive).
    """

    B: float
    K_passive: float
    K_active: float

    @property
    def K(self):
        """The boundary's estimate [N/m]: the geometric mean of the bracket (its ends when open)."""
        if math.isnan(self.K_passive) or math.isnan(self.K_active):
            return self.K_passive
        return math.sqrt(self.K_passive * self.K_active)

    @property
    def resolution(self):
        """K_active / K_passive - 1: the bracket's relative width (NaN when open)."""
        return self.K_active / self.K_passive - 1.0


def passive_boundary(K, B, ok):
    """Per wall damping, the largest stiffness up to which every run is passive.

    Parameters
    ----------
    K : ndarray, shape (n,)
        Wall stiffness of each run [N/m] (> 0).
    B : ndarray, shape (n,)
        Wall damping of each run [N s/m].
    ok : ndarray of bool, shape (n,)
        The run holds (``passive``, or ``passive and stable``).

    Returns
    -------
    list of Boundary
        One per distinct B, ascending: ``K_passive`` the largest K whose run and every run of
        smaller K at that B hold, ``K_active`` the smallest K that does not (NaN when none).
    """
    K, B, ok = np.asarray(K, float), np.asarray(B, float), np.asarray(ok, bool)
    out = []
    for b in np.unique(B):
        m = B == b
        k, o = K[m], ok[m]
        order = np.argsort(k, kind="stable")
        k, o = k[order], o[order]
        bad = np.flatnonzero(~o)
        first = int(bad[0]) if len(bad) else len(k)
        out.append(Boundary(float(b), float(k[first - 1]) if first > 0 else math.nan,
                            float(k[first]) if first < len(k) else math.nan))
    return out


def bisect_next(bound):
    """The next K [N/m] a bisection of ``bound``'s bracket tries (its geometric mid-point), or None
    when the bracket is open (nothing passive, or everything)."""
    if math.isnan(bound.K_passive) or math.isnan(bound.K_active):
        return None
    return math.sqrt(bound.K_passive * bound.K_active)


def agreement(found, analytic):
    """(found - analytic) / analytic [%] (NaN when the analytic bound is <= 0)."""
    return 100.0 * (found / analytic - 1.0) if analytic > 0 else math.nan


def wall_series(res):
    """Mode wall: the servo ticks' times [s], the device's penetration into the wall [m] (the true
    position, > 0 in contact) and the wall controller's force on the device along the
    penetration [N] (the command clipped at ``master.force_limit``, held over the tick), each
    shape (N,)."""
    cfg, sv = res.config, res.servo
    s, xw = float(cfg["wall"]["side"]), float(cfg["wall"]["x"])
    lim = float(cfg["master"]["force_limit"])
    p = s * (np.asarray(sv["x"][0])[:, 0] - xw)
    f = s * np.clip(np.asarray(sv["tau"][0])[:, 0], -lim, lim)
    return np.asarray(res.t, float), p, f


def damper_memory(res):
    """Mode wall: one tick of the wall damper's work [J], ``|B| max_k |v^_k dx_k|`` over the ticks in
    contact (v^_k the velocity estimate the force used, dx_k the change of the readings over the
    tick); 0 with B = 0.

    The damper's held force carries state that the windowed storage V (the device's kinetic
    energy, the wall spring's 1/2 K (x - ybar)^2) does not hold: the velocity of the tick's start
    held through the tick.  At the first impact, where the velocity falls within a tick, a window
    of one tick then shows energy made (1e-10 to 1e-6 J on ``haptic-wall``) although the run is
    passive from t = 0 and over every longer window, with every estimate (the backward
    difference's memory between ticks, 1/2 |B| T v^^2, is credited by the margin itself,
    ``analysis.metrics.velocity_memory``, but not this).  ``pspm zwidth`` allows one tick of the
    damper's work on top of the round-off, while a wall active by e makes e * int v^2 dt over the
    whole contact, hundreds of ticks: the price is a resolution of a few per cent at long servo
    periods.
    """
    cfg = res.config
    B = abs(float(cfg["wall"]["B"]))
    if B == 0.0:
        return 0.0
    s, xw = float(cfg["wall"]["side"]), float(cfg["wall"]["x"])
    xr = np.asarray(res.servo["xr"][0])[:, 0]
    vr = np.asarray(res.servo["vr"][0])[:, 0]
    inside = (s * (xr[:-1] - xw) > 0)
    w = np.abs(vr[:-1] * np.diff(xr))[inside]
    return float(B * w.max()) if len(w) else 0.0


#: the settling test of a wall run: the final window [s] and the band [m] (``wall_stable``)
STABLE_HOLD = 1.0
STABLE_BAND = 1.0e-4


def wall_stable(t, p, *, hold=STABLE_HOLD, band=STABLE_BAND):
    """True if the run stays finite and the penetration settles: within ``band`` [m] of its final
    value over the final ``hold`` [s] (the standard excitation ends with the hand holding the
    device still in contact, so a contact that is not self-excited comes to rest; a growing
    oscillation, or a limit cycle bouncing on the wall at the force limit, does not)."""
    t, p = np.asarray(t, float), np.asarray(p, float)
    if not np.isfinite(p).all():
        return False
    tail = t >= t[-1] - hold
    return bool(np.abs(p[tail] - p[-1]).max() <= band)


def summarize(rows, *, b, T, velocity):
    """The Z-width per method from its rows: the boundary per B and what the device displays.

    Parameters
    ----------
    rows : list of dict
        ``pspm.sweep.zwidth.run_zwidth``'s: ``method``, ``wall_K`` [N/m], ``wall_B`` [N s/m],
        ``passive``, ``stable``, ``K_displayed`` [N/m], ``B_displayed`` [N s/m].
    b : float
        The device's viscous damping [N s/m].
    T : float
        The servo period [s].
    velocity : str
        ``master.velocity``: ``"exact"`` compares with ``colgate_bound``'s exact-velocity bound,
        the others (a backward difference, filtered or not) with Colgate's.

    Returns
    -------
    dict
        Per method: ``boundary``, a list per B (ascending) of ``B``, ``K_passive``, ``K_active``,
        ``K`` (the bracket's geometric mean) [N/m], ``resolution`` (K_active / K_passive - 1),
        ``K_analytic`` [N/m], ``agreement_pct`` ((K - K_analytic) / K_analytic [%]),
        ``K_stable`` (the largest K up to which every run is stable), ``K_passive_stable``
        (... passive and stable) and, at K_passive,
        ``K_displayed`` [N/m] and ``B_displayed`` [N s/m]; and ``K_displayed_max`` [N/m], the
        stiffest wall displayed by a passive and stable run (the Z-width in what the user feels).
    """
    out = {}
    for m in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == m]
        K = np.array([r["wall_K"] for r in mine])
        B = np.array([r["wall_B"] for r in mine])
        pas = np.array([r["passive"] for r in mine])
        stab = np.array([r["stable"] for r in mine])
        st = {bd.B: bd for bd in passive_boundary(K, B, stab)}
        both = {bd.B: bd for bd in passive_boundary(K, B, pas & stab)}
        per_b = []
        for bd in passive_boundary(K, B, pas):
            ka = colgate_bound(b, bd.B, T, "exact" if velocity == "exact" else "backward")
            at = [r for r in mine if r["wall_B"] == bd.B and r["wall_K"] == bd.K_passive]
            per_b.append({"B": bd.B, "K_passive": bd.K_passive, "K_active": bd.K_active, "K": bd.K,
                          "resolution": bd.resolution, "K_analytic": ka,
                          "agreement_pct": agreement(bd.K, ka) if math.isfinite(bd.K) else math.nan,
                          "K_stable": st[bd.B].K_passive, "K_passive_stable": both[bd.B].K_passive,
                          "K_displayed": at[0]["K_displayed"] if at else math.nan,
                          "B_displayed": at[0]["B_displayed"] if at else math.nan})
        good = [r["K_displayed"] for r in mine if r["passive"] and r["stable"] and math.isfinite(r["K_displayed"])]
        out[m] = {"boundary": per_b, "K_displayed_max": max(good) if good else math.nan}
    return out
