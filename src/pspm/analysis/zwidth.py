"""The Z-width of a sampled virtual wall (Colgate & Brown 1994) as data: Colgate's bound, the
impedance a run displays at the device, the boundary of the passive region of a grid.

Pure numpy, no simulation: ``pspm.sweep.zwidth`` runs the points and calls these.

- ``colgate_bound``: the largest wall stiffness K [N/m] a device of viscous damping b [N s/m]
  renders passively at a servo period T [s] with a wall damping B [N s/m] estimated by a
  backward difference: b > K T / 2 + |B| (Colgate & Schenkel 1997).
- ``fit_displayed``: the stiffness and damping the device feels, a least-squares fit of the wall
  force against penetration and velocity over the in-contact ticks, in the energy-consistent
  form (see its docstring): a zero-order-hold wall of stiffness K shows K and a damping near
  B - K T / 2, so b + B_displayed >= 0 is the passivity of the device and wall together.
- ``passive_boundary``: per wall damping B, the largest K of a grid up to which every run is
  passive (and the first K that is not); ``bisect_next``: the next K of a bisection between them.
"""
import math
from dataclasses import dataclass

import numpy as np


def colgate_bound(b, T, B=0.0):
    """Colgate's sampled-wall bound: the largest passive wall stiffness [N/m].

    A device of viscous damping ``b`` against a wall ``tau = -K x - B v``, ``v`` the backward
    difference of the readings, computed and held each servo period ``T``, is passive iff
    ``b > K T / 2 + |B|`` (Colgate & Schenkel 1997): ``K < 2 (b - |B|) / T``.

    Parameters
    ----------
    b : float or ndarray
        The device's viscous damping [N s/m] (>= 0).
    T : float
        The servo period [s] (> 0).
    B : float or ndarray
        The wall's damping [N s/m] (any sign).

    Returns
    -------
    float or ndarray
        ``2 (b - |B|) / T`` [N/m]; <= 0: no stiffness at all is passive.
    """
    out = 2.0 * (np.asarray(b, float) - np.abs(np.asarray(B, float))) / float(T)
    return float(out) if out.ndim == 0 else out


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
