"""One side's controller: the rule that keeps a side passive, written once for every driver.

A side (a robot of Sec. III, the haptic device or the virtual proxy of Sec. IV) couples its
position x to received set-positions through the spring-damper (2) and keeps itself passive by
Algorithm 1.  Around the event (``pspm.event``) the rule is, at each servo tick (or VE update):

1. ``book_tick``: what the control held over the last tick really dissipated
   (``sampled.held_dissipation``, from the positions read, the force applied), the samples bound
   of D_min and the per-axis range of (5), and with ``sampling = "continuous"`` the work a
   saturated actuator put in beyond (2); ``book_budget``: the reading-error bound of a change of
   force (an encoder); ``book_exact``: a VE's exactly known dissipation;
2. ``receive`` / ``accept``: the energy dE_y of every distinct packet (once) and the newest
   set-position;
3. ``event_due``: one event per accepted packet, or one per network period with the IIR, or
   one per VE update, or one at once when a charge is due (a debt, or a held control that gave
   energy), filling the set-position y(k) of the event;
4. ``run_event``: the harvest (``sampled.harvest``: D_min(k-1) and the charge), the charge paid,
   the projection (4), the reservoir and its overflow dE_x, one event row, a new interval;
5. ``take_dEx``: the energy a packet carries, once.

The drivers -- the simulator's PSPM coupling (``coupling.pspm``: the robots of Sec. III and the
proxy of the passive integrator (7)), the haptic device in compiled chunks (``sim.device``), the
real-time ``runtime.side.Side`` and the MuJoCo VE (``sim.mujoco_ve``, ``runtime.mujoco_side``)
-- own the clock, the sensor, the actuator and the network; they only feed this module readings,
packets and tick lengths.  Pure: no clock, no socket, no file.

Parameters and state are two records: ``SideParams`` (built from a resolved config by
``pspm.coupling.pspm.side_params``, the one place that does so) and ``SideState`` (arrays, mutated in
place; scalars in ``sc`` indexed by ``S_*``, vectors in ``vec`` by ``V_*``, counters in ``fl``
by ``F_*``, the event log ``evf`` (m, N_EVF) by ``EV_*`` and ``evx`` (m, 4, n) by ``EVX_*``).
``EVENT_COLUMNS`` and ``EVENT_AXES`` name the one event-row schema, used by every driver and by
``sim.output``.

With PSPM off (``enabled`` False: plain coupling) an event sets ybar = y and books no energy:
the reservoir keeps what it had (frozen), so switching PSPM off and on keeps it on every driver.

Units: positions [m] (or [rad]), forces [N] (or [N m]), K [N/m], B [N s/m], energies [J],
times [s].  May import: numpy, numba, pspm.core.
"""
from collections import namedtuple

import numpy as np
from numba import njit

from pspm.core.pspm import DMIN_SAMPLES, dmin_range, interval_reset, interval_track, spring_energy
from pspm.core.pspm import event as pspm_event
from pspm.core.sampled import SAMPLING_HELD, charge_due, clip_absorbed, harvest, held_dissipation, saturation_work

#: D_min of a side whose dissipation is known exactly (a VE: the discrete damper of (7), or the
#: coupling's held dissipation booked by ``book_exact``): the estimate is the held dissipation.
DMIN_EXACT = 2

#: One side's parameters (fixed during a run; the runtime replaces ``enabled`` when PSPM is
#: switched live).
#:
#: K, B : (n,) -- the spring and damper of (2) [N/m, N s/m]; enc : (n,) -- reading-error bound
#: [m] (an encoder count, 0: exact readings); has_enc : bool -- any enc > 0; E0, Ebar : float --
#: the reservoir's start and ceiling [J]; enabled, echo, iir : bool; alpha : float -- the IIR's
#: gain; period_ticks : int -- servo ticks per network period; dmin_mode : int
#: (``pspm.DMIN_RANGE``, ``DMIN_SAMPLES`` or ``DMIN_EXACT``); sampling : int (``sampled``);
#: every : bool -- an event at every call of ``event_due`` once started (a VE update).
SideParams = namedtuple("SideParams", [
    "K", "B", "enc", "has_enc", "E0", "Ebar", "enabled", "echo", "iir", "alpha", "period_ticks", "dmin_mode",
    "sampling", "every"])

#: One side's state: ``sc`` (N_S,) float scalars, ``vec`` (N_V, n) vectors, ``fl`` (N_F,) int64
#: counters, the event log ``evf`` (m, N_EVF) and ``evx`` (m, 4, n).
SideState = namedtuple("SideState", ["sc", "vec", "fl", "evf", "evx"])

# scalars: the reservoir E and the energy pending in and out; the interval's accounting (samples
# bound, true dissipation (log only), start time, held dissipation, reading-error budget) and the
# unpaid debt; sums over the run (held, paid, the largest debt, the D_min estimates, the energy
# credited and sent, the jump energy the modulation withheld)
(S_E, S_PEND_IN, S_PEND_OUT, S_ACC, S_DTRUE, S_TPREV, S_HELD, S_BUDGET, S_DEBT, S_HELD_SUM, S_PAID_SUM,
 S_DEBT_MAX, S_DR_SUM, S_DS_SUM, S_D_SUM, S_N_IN, S_N_OUT, S_WITHHELD) = range(18)
N_S = 18
# vectors: ybar, y of the last event, the newest accepted set-position, the IIR's state, the first
# reading, the next event's y, the interval's per-axis extremes of (5)
V_YBAR, V_Y, V_YLATEST, V_Z, V_RFIRST, V_YNEW, V_XMAX, V_XMIN = range(8)
N_V = 8
# counters: a packet was accepted (the IIR and a VE start then), events logged, events not logged
# (the log was full)
F_STARTED, F_NEV, F_NOLOG = range(3)
N_F = 3

#: the event row's scalar columns (``evf``), in order; ``k`` (1, 2, ...) is the row's index + 1
EVENT_COLUMNS = ("t", "E_prev", "dEy", "Dmin_prev", "dP", "E", "dEx", "dEd", "Dmin_range", "Dmin_samples", "D",
                 "Dmin_held", "charge", "debt", "dP_raw")
(EV_T, EV_EPREV, EV_DEY, EV_DMIN, EV_DP, EV_E, EV_DEX, EV_DED, EV_DR, EV_DS, EV_DTRUE, EV_DH, EV_CHARGE,
 EV_DEBT, EV_DPY) = range(15)
N_EVF = len(EVENT_COLUMNS)
#: the event row's per-axis blocks (``evx``): x(t_k), y(k), ybar(k-1), ybar(k)
EVENT_AXES = ("x", "y", "ybar_prev", "ybar")
EVX_X, EVX_Y, EVX_YBP, EVX_YB = range(4)


@njit(cache=True, error_model="numpy")
def init_state(p, sc, vec, x0):
    """Fill a side's scalars ``sc`` (N_S,) and vectors ``vec`` (N_V, n) with its state at
    position ``x0`` (n,) [m]: E(0) = E0 with PSPM on, 0 with it off (Algorithm 1, line 1), every
    set-position at x0, nothing pending."""
    for j in range(sc.shape[0]):
        sc[j] = 0.0
    sc[S_E] = p.E0 if p.enabled else 0.0
    for j in range(N_V):
        for i in range(x0.shape[0]):
            vec[j, i] = 0.0 if j == V_YNEW else x0[i]


def new_state(p, x0, max_ev):
    """A fresh ``SideState`` at position ``x0`` (n,) [m] (``init_state``), with room for
    ``max_ev`` event rows (at least 1)."""
    x0 = np.asarray(x0, float)
    n = x0.shape[0]
    sc, vec = np.zeros(N_S), np.zeros((N_V, n))
    init_state(p, sc, vec, x0)
    m = max(int(max_ev), 1)
    return SideState(sc, vec, np.zeros(N_F, np.int64), np.zeros((m, N_EVF)), np.zeros((m, 4, n)))


@njit(cache=True, error_model="numpy", inline="always")
def _copy(dst, src):
    for i in range(dst.shape[0]):
        dst[i] = src[i]


@njit(cache=True, error_model="numpy", inline="always")
def begin(st, r, t):
    """Algorithm 1, line 1: ybar(0) = x(0) as read (``r`` (n,) [m]) at t [s]; the IIR starts there."""
    vec = st.vec
    _copy(vec[V_RFIRST], r); _copy(vec[V_YBAR], r); _copy(vec[V_Y], r); _copy(vec[V_YLATEST], r)
    interval_reset(r, vec[V_XMAX], vec[V_XMIN])
    st.sc[S_TPREV] = t


@njit(cache=True, error_model="numpy", inline="always")
def book_tick(p, st, r_prev, r, tau_app, tau, dt):
    """Book the tick just ended: the readings went from ``r_prev`` to ``r`` (n,) [m] over ``dt``
    [s] under the force ``tau_app`` (n,) [N] held (applied, saturated), ``tau`` (n,) [N] the force
    (2) asked for.  Adds the samples bound of D_min and the per-axis range (5), the held
    control's exact dissipation (``sampled.held_dissipation``, at the ybar in force) less what a
    saturated actuator withheld from the motion (``sampled.clip_absorbed``: not damping, never
    harvested nor netted against a later tick's energy), and with
    continuous sampling (PSPM on) the saturation's work beyond (2) to the debt."""
    sc, vec = st.sc, st.vec
    sc[S_ACC] += interval_track(r, r_prev, p.B, dt, vec[V_XMAX], vec[V_XMIN], p.enc)
    sc[S_HELD] += held_dissipation(tau_app, r_prev, r, vec[V_YBAR], p.K) - clip_absorbed(tau_app, tau, r_prev, r)
    if p.sampling != SAMPLING_HELD and p.enabled:
        sc[S_DEBT] += saturation_work(tau_app, tau, r_prev, r)


@njit(cache=True, error_model="numpy", inline="always")
def book_tick_cut(p, st, r_prev, r_cut, r, tau_app, tau, dt):
    """``book_tick`` for a tick whose force a watchdog cut at the reading ``r_cut`` (n,) [m]:
    ``tau_app`` from r_prev to r_cut, no force from r_cut to r (two parts of one accounting)."""
    sc, vec = st.sc, st.vec
    sc[S_ACC] += interval_track(r, r_prev, p.B, dt, vec[V_XMAX], vec[V_XMIN], p.enc)
    ybar = vec[V_YBAR]
    h0 = held_dissipation(tau_app, r_prev, r_cut, ybar, p.K)
    h1 = 0.0
    for i in range(r.shape[0]):       # held_dissipation at zero force: only the spring's change
        d = r[i] - r_cut[i]
        h1 -= p.K[i] * (r_cut[i] - ybar[i]) * d + 0.5 * p.K[i] * d * d
    a = 0.0                           # clip_absorbed of the two parts together (the cut: tau_app = 0)
    for i in range(r.shape[0]):
        a += (tau[i] - tau_app[i]) * (r_cut[i] - r_prev[i]) + tau[i] * (r[i] - r_cut[i])
    sc[S_HELD] += h0 + h1 - (a if a > 0.0 else 0.0)
    if p.sampling != SAMPLING_HELD and p.enabled:
        w = 0.0
        for i in range(r.shape[0]):
            w += (tau_app[i] - tau[i]) * (r_cut[i] - r_prev[i]) - tau[i] * (r[i] - r_cut[i])
        if w > 0.0:
            sc[S_DEBT] += w


@njit(cache=True, error_model="numpy", inline="always")
def book_trusted(st, bt, r_prev, r, dt, enc):
    """Book the least the device's own viscous damping dissipated over the tick just ended, as
    the held control's dissipation (and the samples bound's): ``bt`` (n,) [N s/m] a trusted lower
    bound b_t of that damping, the readings from ``r_prev`` to ``r`` (n,) [m] over ``dt`` [s],
    ``enc`` (n,) their error bound [m].  Returns what it booked [J].

    Over the tick the device moves by dx = int v dt, and by Cauchy-Schwarz
    (int v dt)^2 <= dt int v^2 dt, so its damping b >= b_t dissipated at least

        int b v^2 dt >= b_t dx^2 / dt,

    and with readings off by at most eps the true |dx| is at least |dx read| - 2 eps.  Counting
    it lets PSPM hold a wall that is passive because of the hardware (Colgate's b > K T / 2).  It
    is only as true as b_t: on a device with less damping than trusted the booking harvests
    energy that was never dissipated, and the loop can be active by up to (b_t - b) dx^2 / dt a
    tick.  (The range bound (5) does not count it: a driver that trusts damping harvests the held
    dissipation, ``DMIN_EXACT``, or the samples bound.)
    """
    s = 0.0
    for i in range(r.shape[0]):
        d = abs(r[i] - r_prev[i]) - 2.0 * enc[i]
        if d > 0.0:
            s += bt[i] * d * d
    s = s / dt
    st.sc[S_HELD] += s
    st.sc[S_ACC] += s
    return s


@njit(cache=True, error_model="numpy", inline="always")
def book_budget(st, b):
    """The reading-error bound ``b`` [J] of a change of force (``sampled.force_change_bound``):
    booked against the held dissipation of the interval."""
    st.sc[S_BUDGET] += b


@njit(cache=True, error_model="numpy", inline="always")
def book_dissipation(st, d):
    """The plant's true damping dissipation ``d`` [J] over a tick (known to a simulator only; for
    the event log's ``D`` column, never harvested)."""
    st.sc[S_DTRUE] += d


@njit(cache=True, error_model="numpy", inline="always")
def book_exact(st, H, D):
    """A VE step: the coupling's exact held dissipation ``H`` [J] (harvested by ``DMIN_EXACT``)
    and the damper's ``D`` [J] (logged)."""
    st.sc[S_HELD] += H
    st.sc[S_DTRUE] += D


@njit(cache=True, error_model="numpy", inline="always")
def book_charge(st, c):
    """Energy ``c`` [J] >= 0 put in outside (2) (e.g. a MuJoCo world's audit): a debt."""
    st.sc[S_DEBT] += c


@njit(cache=True, error_model="numpy", inline="always")
def receive(st, dE):
    """A distinct packet's dE_y [J] (credited once, spent by the next event)."""
    st.sc[S_PEND_IN] += dE


@njit(cache=True, error_model="numpy", inline="always")
def accept(p, st, y):
    """A packet newer than any accepted carried ``y`` (n,) [m]: the newest set-position (the IIR
    starts from the first reading at the first one)."""
    vec = st.vec
    _copy(vec[V_YLATEST], y)
    if p.iir and st.fl[F_STARTED] == 0:
        _copy(vec[V_Z], vec[V_RFIRST])
    st.fl[F_STARTED] = 1


@njit(cache=True, error_model="numpy", inline="always")
def iir_step(z, u, alpha):
    """First-order IIR interpolation: z <- z + alpha (u - z) (one network period)."""
    for i in range(z.shape[0]):
        z[i] += alpha * (u[i] - z[i])


@njit(cache=True, error_model="numpy", inline="always")
def event_due(p, st, it, got):
    """Whether an event is due at servo tick ``it`` (``got``: a packet was accepted at it); fills
    its y(k) into ``st.vec[V_YNEW]``.  One per accepted packet; with the IIR one per network
    period once started; a VE (``every``) one per update once started; and whenever a charge is
    due (a debt, or a held control that gave energy), one at once at the same y."""
    vec = st.vec
    ynew = vec[V_YNEW]
    event = False
    if p.every:
        if st.fl[F_STARTED] != 0:
            _copy(ynew, vec[V_YLATEST])
            event = True
    elif p.iir:
        if st.fl[F_STARTED] != 0 and it % p.period_ticks == 0:
            iir_step(vec[V_Z], vec[V_YLATEST], p.alpha)
            _copy(ynew, vec[V_Z])
            event = True
    elif got:
        _copy(ynew, vec[V_YLATEST])
        event = True
    if not event and p.enabled and charge_due(p.sampling, st.sc[S_HELD] - st.sc[S_BUDGET], st.sc[S_DEBT]):
        _copy(ynew, vec[V_Y])
        event = True
    return event


@njit(cache=True, error_model="numpy")
def run_event(p, st, t, x, log):
    """Run the event at t [s] with the position read ``x`` (n,) [m] and y(k) = ``st.vec[V_YNEW]``.

    The interval's harvest (``sampled.harvest``: D_min(k-1) = min(estimate, held dissipation),
    a negative held dissipation and the unpaid debt as the charge), the core's ``event`` (the
    charge paid, then (4) with dE_y the energy pending in), the reservoir (frozen with PSPM off)
    and its overflow dE_x queued for the next packet, the debt left, one event row (if ``log``
    and there is room), and a new interval at x.  Returns the charge paid [J].
    """
    sc, vec, fl = st.sc, st.vec, st.fl
    K = p.K
    ybar = vec[V_YBAR]
    ynew = vec[V_YNEW]
    Hnet = sc[S_HELD] - sc[S_BUDGET]
    if p.dmin_mode == DMIN_EXACT:
        Dr = Hnet
        Ds = Hnet
        D_est = Hnet if Hnet > 0.0 else 0.0
    else:
        Dr = dmin_range(p.B, vec[V_XMAX], vec[V_XMIN], t - sc[S_TPREV], p.enc) if t > sc[S_TPREV] else 0.0  # (5)
        Ds = sc[S_ACC]
        D_est = Ds if p.dmin_mode == DMIN_SAMPLES else Dr
    Dmin, charge = harvest(p.sampling, D_est, Hnet, sc[S_DEBT])
    Dtrue = sc[S_DTRUE]
    j = fl[F_NEV]
    row = log and j < st.evf.shape[0]
    if row:
        F, X = st.evf[j], st.evx[j]
        _copy(X[EVX_X], x); _copy(X[EVX_Y], ynew); _copy(X[EVX_YBP], ybar)
        F[EV_T] = t; F[EV_EPREV] = sc[S_E]
    E_prev = sc[S_E]
    dEy = sc[S_PEND_IN] if p.enabled else 0.0
    dPy = spring_energy(x, ynew, K) - spring_energy(x, ybar, K) if p.enabled else 0.0   # the raw jump (3)
    Enew, dEx, dEd, dP, Dused, paid = pspm_event(p.enabled, ynew, x, ybar, K, E_prev, dEy, Dmin, charge, p.Ebar,
                                                 p.echo, ybar)
    if p.enabled:
        sc[S_E] = Enew                # with PSPM off the reservoir keeps what it had
    sc[S_PEND_IN] = 0.0
    sc[S_PEND_OUT] += dEx
    _copy(vec[V_Y], ynew)
    sc[S_DR_SUM] += Dr; sc[S_DS_SUM] += Ds; sc[S_D_SUM] += Dtrue
    sc[S_N_IN] += dEy; sc[S_N_OUT] += dEx
    if dPy > dP:                      # jump energy the modulation withheld
        sc[S_WITHHELD] += dPy - dP
    debt = charge - paid if p.enabled else 0.0      # what the event cannot pay stays a debt
    sc[S_DEBT] = debt
    sc[S_HELD_SUM] += sc[S_HELD]; sc[S_PAID_SUM] += paid
    if debt > sc[S_DEBT_MAX]:
        sc[S_DEBT_MAX] = debt
    if row:
        F[EV_DEY] = dEy; F[EV_DMIN] = Dused; F[EV_DP] = dP
        F[EV_E] = sc[S_E]; F[EV_DEX] = dEx; F[EV_DED] = dEd
        F[EV_DR] = Dr; F[EV_DS] = Ds; F[EV_DTRUE] = Dtrue
        F[EV_DH] = Hnet; F[EV_CHARGE] = charge; F[EV_DEBT] = debt      # 0 with PSPM off: nothing owed
        F[EV_DPY] = dPy
        _copy(X[EVX_YB], ybar)
        fl[F_NEV] = j + 1
    elif log:
        fl[F_NOLOG] += 1
    interval_reset(x, vec[V_XMAX], vec[V_XMIN])
    sc[S_ACC] = 0.0; sc[S_DTRUE] = 0.0; sc[S_TPREV] = t; sc[S_HELD] = 0.0; sc[S_BUDGET] = 0.0
    return paid


@njit(cache=True, error_model="numpy", inline="always")
def take_dEx(st):
    """The energy dE_x [J] the next packet carries (the overflow queued since the last packet), once."""
    e = st.sc[S_PEND_OUT]
    st.sc[S_PEND_OUT] = 0.0
    return e


@njit(cache=True, error_model="numpy", inline="always")
def control(p, st, r, vr, tau):
    """Fill ``tau`` (n,) [N] with the control (2), -B vr - K (r - ybar), from the readings r, vr."""
    ybar = st.vec[V_YBAR]
    for i in range(r.shape[0]):
        tau[i] = -p.B[i] * vr[i] - p.K[i] * (r[i] - ybar[i])


@njit(cache=True, error_model="numpy", inline="always")
def storage(p, st, r):
    """The controller's storage S = E + 1/2 |r - ybar|_K^2 [J]."""
    return st.sc[S_E] + spring_energy(r, st.vec[V_YBAR], p.K)


def event_log(st):
    """The logged event rows as a dict of arrays: ``k`` and ``EVENT_COLUMNS`` (m,), ``EVENT_AXES``
    (m, n) (``pspm.sim.run.Result.events``)."""
    m = int(st.fl[F_NEV])
    F, X = st.evf[:m], st.evx[:m]
    out = {"k": np.arange(1, m + 1)}
    for j, c in enumerate(EVENT_COLUMNS):
        out[c] = F[:, j]
    for j, c in enumerate(EVENT_AXES):
        out[c] = X[:, j]
    return out


def with_enabled(p, enabled):
    """``p`` with PSPM switched on or off (the runtime's live switch)."""
    return p._replace(enabled=bool(enabled))
