"""Row metrics computed inside the compiled loop, without per-tick logs (``pspm sweep``).

A sweep keeps one row of metrics per run, so it has no use for the servo log; the loop instead
folds each servo row into a few sums (``Acc``) as it goes, and ``engine.run_metrics`` returns
them.  Each quantity is the one ``pspm.analysis`` computes from the logged ``Result`` (the same
stored energy, port work, energy in flight and positions, on the same servo rows), to round-off
(the sums run in time order, numpy's in pairs):

- the passivity margin min over t of V(0) + W(t) - V(t), the excess max V - V(0) - W and max V
  [J], and over every window the largest V(t2) - V(t1) - (W(t2) - W(t1)) - C(t1) (a running
  minimum of V - W + C; C what the methods booked to harvest later, ``pending``), with V as ``analysis.metrics.passivity_series`` for pspm and pd (kinetic + coupling
  spring 1/2|x - ybar|_K^2 on the true positions + reservoir E + energy in flight) and as
  ``analysis.compare.passivity`` for the other methods (kinetic + the method's storage S +
  energy in flight);
- the energy in flight [J], its max (from 0) and final value;
- sum over the rows of |x1 - x2|^2 [m^2] (tracking RMS), the final |x1 - x2| [m];
- per side: min E [J], kinetic energy at the last row [J], the peak to peak of each axis over
  the last 2 s [m];
- whether every x, v, E stayed finite;
- for the settling time, the exact last row at which some axis was farther than a band from its
  final position, for any band (``last_outside``): per axis, the stacks of the records from the
  right of x (the rows whose x exceeds every later one, and those below every later one), kept
  as the loop goes (amortised O(1) a row).

In haptic mode the proxy's storage and port work are those of (8) at its latest update (the
hybrid form of ``passivity_series``); a servo row is completed once the VE updates up to a
quarter servo period after it have run (a row and the update of its tick, as the logged metric
matches them), and min W gives the hybrid margin.  Nothing here changes what the loop computes.
"""
from collections import namedtuple

import numpy as np
from numba import njit

# scalars of ``Acc.f``
(F_V0, F_MARGIN, F_EXCESS, F_VMAX, F_LOST, F_FLIGHT, F_FLIGHT_MAX, F_TRACK, F_FINAL_D, F_EMIN, F_KE, F_WFLOOR,
 F_WEXCESS) = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 13, 14)
N_F = 15
# haptic mode (``Acc.h``): a servo row waits for the VE updates within a quarter servo period
# after it (the proxy's storage and the energy in flight are taken at its latest update by then,
# as ``analysis.metrics``): pending, its time, its side-1 storage and port work, its energy in
# flight of side 1 and lost; the proxy's storage V2 and port work W2 at its latest update, W2 so
# far; side 2's energy in flight and lost; min W; the quarter period; the row index
(H_PEND, H_TROW, H_TV0, H_W0, H_F0, H_V2, H_W2, H_W2ACC, H_F1, H_LOST1, H_WMIN, H_EPS, H_IT, H_C0,
 H_C1) = range(15)
N_H = 15
# flags of ``Acc.flags``: the loop tracks; the storage of pspm/pd (true-x spring + E); every
# state finite so far
G_ON, G_SPRING, G_FINITE = range(3)

#: The loop's accumulators: ``f`` (N_F,) scalars (above); ``lost`` (2, m) packet q of side s has
#: no copy that arrives; ``hi_t, hi_v, lo_t, lo_v`` (2, n, N) the stacks of records from the
#: right (row index, x) above and below, ``top`` (2, 2, n) their sizes; ``tmin, tmax`` (2, n)
#: the extremes of x over the last 2 s; ``xf`` (2, n) x at the last row; ``t_tail`` [s] the first
#: row time of the tail; ``flags`` (3,); ``h`` (N_H,) the haptic mode's pending row (above).
Acc = namedtuple("Acc", ["f", "lost", "hi_t", "hi_v", "lo_t", "lo_v", "top", "tmin", "tmax", "xf", "t_tail",
                         "flags", "h"])


def make_acc(md, lost, spring, track, eps):
    """Accumulators for a run of ``md.n_ticks`` rows (``track`` False: a 1-row dummy, unused, of
    type ``AccOff``).

    Parameters
    ----------
    md : sim.model.Model
    lost : ndarray of bool, shape (2, m)
        Packet q of side s is lost (no copy arrives, one after the end included); its energy
        leaves the channel when it is sent (per-packet methods: ``coupling.interface.packet_energy``).
    spring : bool
        V uses the coupling spring on the true positions and E (pspm, pd); else the method's S.
    track : bool
    eps : float
        A quarter servo period [s] (``0.25 / servo_rate``, as ``analysis.metrics``): haptic mode,
        the VE updates a row waits for.
    """
    n = md.x0.shape[1]
    N = md.n_ticks if track else 1
    f = np.zeros(N_F)
    f[F_MARGIN] = np.inf
    f[F_EXCESS] = -np.inf
    f[F_WFLOOR] = np.inf
    f[F_WEXCESS] = -np.inf
    f[F_VMAX] = -np.inf
    f[F_EMIN:F_EMIN + 2] = np.inf
    flags = np.zeros(3, np.bool_)
    flags[G_ON] = bool(track)
    flags[G_SPRING] = bool(spring)
    flags[G_FINITE] = True
    h = np.zeros(N_H)
    h[H_WMIN] = np.inf
    h[H_EPS] = eps
    return (Acc if track else AccOff)(h=h, f=f, lost=lost, hi_t=np.zeros((2, n, N), np.int64), hi_v=np.zeros((2, n, N)),
               lo_t=np.zeros((2, n, N), np.int64), lo_v=np.zeros((2, n, N)), top=np.zeros((2, 2, n), np.int64),
               tmin=np.full((2, n), np.inf), tmax=np.full((2, n), -np.inf), xf=np.zeros((2, n)),
               t_tail=float((md.n_ticks - 1) * md.Ts - 2.0), flags=flags)


#: ``Acc`` of a haptic run: the same fields; its own type compiles the loop with the VE updates'
#: bookkeeping, which the teleoperation loop (``Acc``) leaves out entirely (``engine.ve_tracked``)
AccH = namedtuple("AccH", Acc._fields)
#: ``Acc`` of a run that folds nothing (``engine.run_loop``: the 1-row dummy of ``make_acc(...,
#: track=False)``): its own type compiles the loop without the rows' folding (``engine.track_row``)
AccOff = namedtuple("AccOff", Acc._fields)


def accumulators(md, lost, spring, eps):
    """The accumulators of a run of ``md`` (``make_acc``), as ``AccH`` in haptic mode."""
    A = make_acc(md, np.asarray(lost, np.bool_), bool(spring), True, float(eps))
    return AccH(*A) if md.haptic else A


@njit(cache=True, error_model="numpy", _nrt=False)
def push_row(A, s, it, t, x, last):
    """Fold side s's true position x (n,) [m] at row ``it`` (time t [s]) into the stacks, the
    tail's extremes and, at the ``last`` row, the final position."""
    for i in range(x.shape[0]):
        xi = x[i]
        k = A.top[s, 0, i]
        while k > 0 and A.hi_v[s, i, k - 1] <= xi:
            k -= 1
        A.hi_v[s, i, k] = xi; A.hi_t[s, i, k] = it
        A.top[s, 0, i] = k + 1
        k = A.top[s, 1, i]
        while k > 0 and A.lo_v[s, i, k - 1] >= xi:
            k -= 1
        A.lo_v[s, i, k] = xi; A.lo_t[s, i, k] = it
        A.top[s, 1, i] = k + 1
        if t >= A.t_tail:
            if xi < A.tmin[s, i]:
                A.tmin[s, i] = xi
            if xi > A.tmax[s, i]:
                A.tmax[s, i] = xi
        if last:
            A.xf[s, i] = xi


@njit(cache=True)
def last_outside(A, band):
    """The last row at which some axis of some side was farther than ``band`` [m] from its
    final position (|x - x_final| > band), or -1 if none."""
    out = -1
    for s in range(2):
        for i in range(A.xf.shape[1]):
            xf = A.xf[s, i]
            for k in range(A.top[s, 0, i] - 1, -1, -1):        # latest first; x grows downwards
                if A.hi_v[s, i, k] - xf > band:
                    out = max(out, A.hi_t[s, i, k])
                    break
            for k in range(A.top[s, 1, i] - 1, -1, -1):
                if -(A.lo_v[s, i, k] - xf) > band:
                    out = max(out, A.lo_t[s, i, k])
                    break
    return out
