"""The compiled simulation loop: two robots, one coupling method, the channel model.

``run_loop(md, ch, P, log)`` advances both sides tick by tick at the servo rate, along
the paper's timeline.  Each servo tick of a continuous side (the robots of Sec. III, the haptic
device of Sec. IV):

1. sense: the controller reads its robot (``dynamics.sensor``);
2. receive: the packets of the other side that arrived by this tick, through the receiver rule
   of ``network.channel`` (duplicates ignored; a packet newer than the newest accepted is
   accepted) -- the method's ``on_packet`` for every distinct copy;
3. the method's ``on_tick``: it books what its force held over the last tick did, runs its
   events (PSPM: Algorithm 1 of ``core``) and returns the force it commands;
4. send, every network period: the method's ``send`` fills the packet;
5. actuate: the force saturated by the actuator, held over the tick (zero-order hold);
6. log; then each plant is integrated over the tick with the operator and the wall
   (``dynamics.plant``), and the method's ``after_tick`` sees the tick's outcome.

In haptic mode side 2 is instead the virtual proxy of a slow, varying-rate virtual environment
(Sec. IV, PSPM only): at each of its updates t_k it receives, runs a PSPM event (harvesting its
exact discrete dissipation), sends one packet and takes one step of the passive integrator (7).

Parameters are records (``sim.model.Model``, ``Channel``; the methods' ``coupling`` params), the
state is allocated here; the type of the method's parameters selects it (``coupling.interface``).
"""
from collections import namedtuple

import numpy as np
from numba import njit, types
from numba.extending import overload

from pspm.core.inlining import INTERNAL
from pspm.core.sampled import force_change_bound
from pspm.coupling import interface as method
from pspm.coupling._util import copy
from pspm.dynamics.interaction import (
    PUSH,
    RELEASE,
    hand_over_tick,
    hand_reference,
    operator_force,
    phase_advance,
    wall_force,
)
from pspm.dynamics.plant import plant_pair_tick, plant_tick
from pspm.dynamics.robots import kinetic_energy
from pspm.dynamics.sensor import read_encoder
from pspm.haptics.integrator import step_dissipation, ve_step
from pspm.network.channel import ACCEPT, DUPLICATE, classify
from pspm.sim import jitcache
from pspm.sim.model import ModelH, ModelP
from pspm.sim.online import (
    F_EMIN,
    F_EXCESS,
    F_FINAL_D,
    F_FLIGHT,
    F_FLIGHT_MAX,
    F_KE,
    F_LOST,
    F_MARGIN,
    F_TRACK,
    F_V0,
    F_VMAX,
    F_WEXCESS,
    F_WFLOOR,
    G_FINITE,
    G_ON,
    G_SPRING,
    H_EPS,
    H_C0,
    H_C1,
    H_F0,
    H_F1,
    H_IT,
    H_LOST1,
    H_PEND,
    H_TROW,
    H_TV0,
    H_V2,
    H_W0,
    H_W2,
    H_W2ACC,
    H_WMIN,
    AccH,
    AccOff,
    make_acc,
    push_row,
)

# per-direction counters
ST_ARRIVED, ST_ACCEPTED, ST_STALE, ST_DUP, ST_FIRST, ST_LAST = range(6)
# per-step VE log: scalars and per-axis blocks
VE_T, VE_DT, VE_E = range(3)
VEX_X, VEX_V, VEX_XN, VEX_VN, VEX_F, VEX_YB = range(6)

#: The per-tick logs, shape (2, N, n) or (2, N): true state x, v; external force f; commanded tau;
#: the method's y, ybar, E; kinetic energy ke; cumulative port work W; readings xr, vr; the
#: controller storage S; energy credited from / handed to the network, cumulative, Nin, Nout.
Logs = namedtuple("Logs", ["x", "v", "f", "tau", "y", "ybar", "E", "ke", "W", "xr", "vr", "S", "Nin", "Nout",
                           "vef", "vex"])


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _ext(md, s, i, grasp, push, xh, vh, xi, vi):
    """External force [N] on axis i of side s: the operator (impedance or push) and the wall."""
    f = 0.0
    if s == md.op_side:
        f += push[i]
        if grasp:
            f += operator_force(md.Kh[i], md.Bh[i], xh[i], vh[i], xi, vi)
    if md.w_on[s] and i == md.w_axis[s]:
        f += wall_force(md.w_side[s], md.w_x[s], md.w_K[s], md.w_B[s], xi, vi)
    return f


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _receive(md, ch, P, S, s, limit, it, ptr, newest, seen, stats):
    """Take the packets sent by the other side that arrived by tick ``limit``; True if one
    newer than the newest accepted came (``newest[s]`` is then its sequence number).  ``it``
    is logged."""
    o = 1 - s
    got = False
    while ptr[o] < ch.n_arr[o] and ch.arr_tick[o, ptr[o]] <= limit:
        q = ch.arr_seq[o, ptr[o]]
        ptr[o] += 1
        stats[o, ST_ARRIVED] += 1
        c = classify(q, newest[s], seen[o, q])
        if c == DUPLICATE:
            stats[o, ST_DUP] += 1
            continue
        seen[o, q] = True
        method.on_packet(md, P, S, s, q, c == ACCEPT)     # every distinct packet, exactly once
        if c == ACCEPT:
            if got:                           # superseded within the same tick
                stats[o, ST_STALE] += 1
            newest[s] = q
            got = True
        else:
            stats[o, ST_STALE] += 1
    if got:
        if stats[o, ST_ACCEPTED] == 0:
            stats[o, ST_FIRST] = it
        stats[o, ST_ACCEPTED] += 1
        stats[o, ST_LAST] = it
    return got


#: The loop's own mutable state (MuJoCo's ``MjData``): the true state x, v and what the
#: controllers read r, vr (2, n); the force commanded and applied (2, n); the receiver's
#: counters; the cumulative port work Wc (2,); the virtual proxy's next state; scratch space.
Data = namedtuple("Data", [
    "seen", "stats", "sat", "x", "v", "r", "vr", "r_prev", "Wc", "has_enc", "newest", "ptr", "tau", "tau_app", "u",
    "f", "push", "nopush", "yl", "ybl", "yb1", "xs0", "F0", "Cd", "vm", "xb", "vb", "Msc", "xh", "vh", "xh_sub",
    "vh_sub", "start", "fcb", "M2", "xn", "vn", "fk", "zero", "memo", "xs2"])


# The records are allocated here, in Python: numpy's allocation compiles nothing (numba compiles
# each np.zeros of each shape and dtype, and a function to build each record), and a run's
# allocation is the same arrays either way.
def make_data(md, ch):
    """The loop's ``Data`` for a run of ``md`` over the channel ``ch`` (at rest at x0)."""
    n = md.x0.shape[1]
    has_enc = np.zeros(2, np.bool_)
    for s in range(2):
        for i in range(n):
            if md.enc[s, i] > 0.0:
                has_enc[s] = True
    return Data(
        seen=np.zeros((2, ch.n_sent.max() + 1), np.bool_), stats=np.zeros((2, 6), np.int64),
        sat=np.zeros(2, np.int64), x=md.x0.copy(), v=np.zeros((2, n)), r=md.x0.copy(), vr=np.zeros((2, n)),
        r_prev=md.x0.copy(), Wc=np.zeros(2), has_enc=has_enc, newest=-np.ones(2, np.int64),
        ptr=np.zeros(2, np.int64), tau=np.zeros((2, n)), tau_app=np.zeros((2, n)), u=np.zeros(n), f=np.zeros(n),
        push=np.zeros(n), nopush=np.zeros(n), yl=np.zeros(n), ybl=np.zeros(n), yb1=np.zeros(n), xs0=np.zeros(n),
        F0=np.zeros(n), Cd=np.zeros(n), vm=np.zeros(n), xb=np.zeros(n), vb=np.zeros(n), Msc=np.zeros((n, n)),
        xh=np.zeros(n), vh=np.zeros(n), xh_sub=np.zeros((md.nsub, n)), vh_sub=np.zeros((md.nsub, n)),
        start=md.x0[md.op_side].copy(), fcb=np.zeros(2), M2=md.mp[1, :n].copy(), xn=md.x0[1].copy(),
        vn=np.zeros(n), fk=np.zeros(n), zero=np.zeros(n), memo=np.full(6, np.nan), xs2=np.zeros((2, n)))


def make_logs(md, log):
    """The per-tick ``Logs`` of a run of ``md`` (``log`` False: one row, unused)."""
    n = md.x0.shape[1]
    N = md.n_ticks if log else 1
    nK = md.ve_t.shape[0] if (log and md.haptic) else 0
    return Logs(np.zeros((2, N, n)), np.zeros((2, N, n)), np.zeros((2, N, n)), np.zeros((2, N, n)),
                np.zeros((2, N, n)), np.zeros((2, N, n)), np.zeros((2, N)), np.zeros((2, N)), np.zeros((2, N)),
                np.zeros((2, N, n)), np.zeros((2, N, n)), np.zeros((2, N)), np.zeros((2, N)), np.zeros((2, N)),
                np.zeros((nK, 3)), np.zeros((nK, 6, n)))


def ve_tracked(A):
    """True if the accumulators ``A`` are a haptic run's (``sim.online.AccH``): a constant of its
    type, so the teleoperation loop compiles without the VE updates' bookkeeping."""
    raise NotImplementedError("compiled code only")


@overload(ve_tracked, inline="always", jit_options=INTERNAL)
def _ve_tracked(A):
    yes = isinstance(A, types.NamedTuple) and A.instance_class is AccH

    def impl(A):
        return yes
    return impl


@njit(cache=True, error_model="numpy", inline="always")
def _fold_energy(A, it, V, W, F, C):
    """Fold the stored energy V, port work W and energy in flight F [J] of row ``it``, and over
    every window with C [J] what the sides booked to harvest later (credited at a window's start)."""
    f = A.f
    g = V - W
    if g + C < f[F_WFLOOR]:
        f[F_WFLOOR] = g + C
    if g - f[F_WFLOOR] > f[F_WEXCESS]:
        f[F_WEXCESS] = g - f[F_WFLOOR]
    if it == 0:
        f[F_V0] = V
    m = f[F_V0] + W - V
    if m < f[F_MARGIN]:
        f[F_MARGIN] = m
    e = V - f[F_V0] - W
    if e > f[F_EXCESS]:
        f[F_EXCESS] = e
    if V > f[F_VMAX]:
        f[F_VMAX] = V
    if F > f[F_FLIGHT_MAX]:
        f[F_FLIGHT_MAX] = F
    f[F_FLIGHT] = F
    if W < A.h[H_WMIN]:
        A.h[H_WMIN] = W


@njit(cache=True, error_model="numpy", _nrt=False)
def _complete_row(A):
    """Haptic mode: complete the pending servo row with the proxy's storage and port work at its
    latest update by then (``passivity_series``: V = F + side 1's terms, then + V2; W = W1 + W2)."""
    h = A.h
    F = h[H_F0] + (h[H_F1] - h[H_LOST1])
    V = F
    V += h[H_TV0]
    V = V + h[H_V2]
    W = h[H_W0] + h[H_W2]
    _fold_energy(A, np.int64(h[H_IT]), V, W, F, h[H_C0] + h[H_C1])
    h[H_PEND] = 0.0


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _track_ve(md, P, S, A, kv, x1, v1, yb1, xn, vn, fk, Tk, y, ybar):
    """Haptic mode, after VE update ``kv``: the proxy's storage V2 at t_k (its state x1, v1 at
    t_k, the set-position yb1 of the step, E after the event), the port work W2 of the steps
    before, then this step's f_k vhat_k T_k; side 2's energy in flight."""
    h = A.h
    n = x1.shape[0]
    E, _, Ni, No = method.log_values(md, P, S, 1, x1, y, ybar)
    a = 0.0
    q = 0.0
    w = 0.0
    for i in range(n):
        a += md.mp[1, i] * (v1[i] * v1[i])
        d = x1[i] - yb1[i]
        q += md.K[1, i] * d * d
        w += fk[i] * (0.5 * (v1[i] + vn[i]))
    h[H_V2] = 0.5 * a + 0.5 * q + E
    h[H_W2] = h[H_W2ACC]
    h[H_W2ACC] += w * Tk
    h[H_F1] = No - Ni
    if A.lost[1, kv]:
        h[H_LOST1] += method.packet_energy(md, P, S, 1, kv)


@njit(cache=True, error_model="numpy", inline="always")
def _fold_side(md, A, s, it, t, x, v, E, ybar, ke, last, fin):
    """Fold side s's row (true state x, v (n,), E, ybar (n,), ke): finiteness, min E, the final
    ke, the positions' stacks; returns (fin, 1/2 |x - ybar|_K^2 summed as the logged metric's)."""
    f = A.f
    q = 0.0
    for i in range(x.shape[0]):
        d = x[i] - ybar[i]
        q += md.K[s, i] * d * d
        if not (np.isfinite(x[i]) and np.isfinite(v[i])):
            fin = False
    if not np.isfinite(E):
        fin = False
    if E < f[F_EMIN + s]:
        f[F_EMIN + s] = E
    if last:
        f[F_KE + s] = ke
    push_row(A, s, it, t, x, last)
    return fin, q


@njit(cache=True, error_model="numpy", inline="always")
def _fold_tracking(A, x, last):
    """Fold |x1 - x2|^2 of the row (x (2, n))."""
    f = A.f
    d2 = 0.0
    for i in range(x.shape[1]):
        d = x[0, i] - x[1, i]
        d2 += d * d
    f[F_TRACK] += d2
    if last:
        f[F_FINAL_D] = np.sqrt(d2)


# calls of their own (not inlined): the row's bookkeeping then leaves the tick loop's registers alone.
# (Written out, not with _fold_side: with the helpers this one ran 4 ms slower per 20 s run.)
@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _track(md, P, S, A, it, t, x, v, r, y, ybar, M, Wc):
    """Fold servo row ``it`` (t [s]) of both sides into the accumulators ``A`` (``sim.online``):
    the stored energy V, the port work W, the energy in flight, |x1 - x2|, finiteness, the
    positions' stacks and extremes; the same quantities, in the same order of operations per row,
    as ``analysis.metrics.passivity_series`` (pspm, pd) or ``analysis.compare.passivity``."""
    f = A.f
    n = x.shape[1]
    last = it == md.n_ticks - 1
    fin = A.flags[G_FINITE]
    net = 0.0
    tv0 = 0.0; tv1 = 0.0; ke0 = 0.0; ke1 = 0.0; st0 = 0.0; st1 = 0.0
    for s in range(2):
        E, Sv, Ni, No = method.log_values(md, P, S, s, r[s], y, ybar)
        ke = kinetic_energy(md.model[s], md.mp[s], x[s], v[s], M)
        q = 0.0
        for i in range(n):
            d = x[s, i] - ybar[i]
            q += md.K[s, i] * d * d
            if not (np.isfinite(x[s, i]) and np.isfinite(v[s, i])):
                fin = False
        if not np.isfinite(E):
            fin = False
        tv = ke + 0.5 * q + E
        if s == 0:
            tv0 = tv; ke0 = ke; st0 = Sv
        else:
            tv1 = tv; ke1 = ke; st1 = Sv
        net += No - Ni
        if E < f[F_EMIN + s]:
            f[F_EMIN + s] = E
        if last:
            f[F_KE + s] = ke
        push_row(A, s, it, t, x[s], last)
    A.flags[G_FINITE] = fin
    F = net - f[F_LOST]
    if A.flags[G_SPRING]:
        V = F
        V += tv0
        V += tv1
    else:
        V = (ke0 + ke1) + (st0 + st1) + F
    _fold_energy(A, it, V, Wc[0] + Wc[1], F, method.pending(md, P, S, 0) + method.pending(md, P, S, 1))
    d2 = 0.0
    for i in range(n):
        d = x[0, i] - x[1, i]
        d2 += d * d
    f[F_TRACK] += d2
    if last:
        f[F_FINAL_D] = np.sqrt(d2)


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _track_haptic(md, P, S, A, it, t, x, v, r, y, ybar, M, Wc):
    """``_track`` in haptic mode: the device's row and the proxy's (its state and 1/2 M2 v^2, as
    logged); the row's energy waits for the VE updates of the coming quarter servo period
    (``_complete_row``)."""
    last = it == md.n_ticks - 1
    fin = A.flags[G_FINITE]
    E0, _, Ni0, No0 = method.log_values(md, P, S, 0, r[0], y, ybar)
    ke0 = kinetic_energy(md.model[0], md.mp[0], x[0], v[0], M)
    fin, q0 = _fold_side(md, A, 0, it, t, x[0], v[0], E0, ybar, ke0, last, fin)
    E1, _, _, _ = method.log_values(md, P, S, 1, x[1], y, ybar)
    ke1 = 0.0
    for i in range(x.shape[1]):
        ke1 += 0.5 * md.mp[1, i] * v[1, i] * v[1, i]
    fin, _ = _fold_side(md, A, 1, it, t, x[1], v[1], E1, ybar, ke1, last, fin)
    A.flags[G_FINITE] = fin
    h = A.h
    h[H_PEND] = 1.0; h[H_IT] = it; h[H_TROW] = t; h[H_TV0] = ke0 + 0.5 * q0 + E0; h[H_W0] = Wc[0]
    h[H_F0] = (No0 - Ni0) - A.f[F_LOST]
    h[H_C0] = method.pending(md, P, S, 0)
    _fold_tracking(A, x, last)


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _ve_updates(md, ch, P, S, D, lg, log, A, it, t, kv, n_ve):
    """Haptic mode, servo tick ``it`` at t [s]: the VE's updates due by then from update ``kv`` on
    (one, or several if T_k < the servo period), then side 2's servo row; returns (kv, n_ve): the
    next update and the VE steps logged."""
    n = md.x0.shape[1]
    Ts = md.Ts
    nK = md.ve_t.shape[0]
    x, v, tau, yb1, xn, vn, fk, zero, M2 = D.x, D.v, D.tau, D.yb1, D.xn, D.vn, D.fk, D.zero, D.M2
    yl, ybl, ptr, newest, seen, stats = D.yl, D.ybl, D.ptr, D.newest, D.seen, D.stats
    K, B, w_axis, w_side, w_x, w_K, w_B, n_sent = md.K, md.B, md.w_axis, md.w_side, md.w_x, md.w_K, md.w_B, ch.n_sent
    vw = md.w_on[1]
    track = A.flags[G_ON]
    # -- VE updates due by this tick (one, or several if T_k < the servo period)
    while kv < nK and md.ve_t[kv] <= t + 1e-12:
        if ve_tracked(A) and track and A.h[H_PEND] > 0.0 and md.ve_t[kv] > A.h[H_TROW] + A.h[H_EPS]:
            _complete_row(A)          # the previous row's updates are all in
        tk = md.ve_t[kv]
        copy(x[1], xn); copy(v[1], vn)
        lim = np.int64(np.floor(tk / Ts + 1e-9))
        got = _receive(md, ch, P, S, np.int64(1), lim, it, ptr, newest, seen, stats)   # (int64: the side's own specialisation)
        method.ve_event(md, P, S, tk, got, newest[1], x[1], log)
        if ve_tracked(A) and track:   # the steps done since the proxy's last event, not harvested
            A.h[H_C1] = method.pending(md, P, S, 1)
        if kv < n_sent[1]:
            method.send(md, P, S, 1, kv, x[1])
        Tk = md.ve_T[kv]
        method.ve_ybar(md, P, S, yb1)
        ve_step(M2, B[1], K[1], yb1, x[1], v[1], Tk, zero, w_axis[1], vw, w_side[1],
                w_x[1], w_K[1], w_B[1], xn, vn, fk)                     # eq. (7)
        method.ve_dissipate(md, P, S, step_dissipation(B[1], v[1], vn, Tk))
        for i in range(n):
            tau[1, i] = -B[1, i] * 0.5 * (v[1, i] + vn[i]) - K[1, i] * (0.5 * (x[1, i] + xn[i]) - yb1[i])
        if ve_tracked(A) and track:
            _track_ve(md, P, S, A, kv, x[1], v[1], yb1, xn, vn, fk, Tk, yl, ybl)
        if log:
            E, _, _, _ = method.log_values(md, P, S, 1, x[1], yl, ybl)
            lg.vef[kv, VE_T] = tk; lg.vef[kv, VE_DT] = Tk; lg.vef[kv, VE_E] = E
            copy(lg.vex[kv, VEX_X], x[1]); copy(lg.vex[kv, VEX_V], v[1]); copy(lg.vex[kv, VEX_XN], xn)
            copy(lg.vex[kv, VEX_VN], vn); copy(lg.vex[kv, VEX_F], fk); copy(lg.vex[kv, VEX_YB], yb1)
            n_ve = kv + 1
        kv += 1
    if ve_tracked(A) and track and A.h[H_PEND] > 0.0:
        _complete_row(A)              # every update within its quarter period has run
    if log:
        copy(lg.x[1, it], x[1]); copy(lg.v[1, it], v[1]); copy(lg.f[1, it], fk); copy(lg.tau[1, it], tau[1])
        E, Sv, Ni, No = method.log_values(md, P, S, 1, x[1], yl, ybl)
        copy(lg.y[1, it], yl); copy(lg.ybar[1, it], ybl); lg.E[1, it] = E
        lg.S[1, it] = Sv; lg.Nin[1, it] = Ni; lg.Nout[1, it] = No
        ke = 0.0
        for i in range(n):
            ke += 0.5 * M2[i] * v[1, i] * v[1, i]
        lg.ke[1, it] = ke
    return kv, n_ve


def ve_updates(md, ch, P, S, D, lg, log, A, it, t, kv, n_ve):
    """``_ve_updates`` for a haptic run's model (``sim.model.ModelH``); nothing (and nothing
    compiled) for a teleoperation run's."""
    raise NotImplementedError("compiled code only")


@overload(ve_updates, inline="always", jit_options=INTERNAL)
def _ve_updates_of(md, ch, P, S, D, lg, log, A, it, t, kv, n_ve):
    if isinstance(md, types.NamedTuple) and md.instance_class is ModelH:
        def impl(md, ch, P, S, D, lg, log, A, it, t, kv, n_ve):
            return _ve_updates(md, ch, P, S, D, lg, log, A, it, t, kv, n_ve)
    else:
        def impl(md, ch, P, S, D, lg, log, A, it, t, kv, n_ve):
            return kv, n_ve
    return impl


def track_row(md, P, S, A, it, t, x, v, r, y, ybar, M, Wc):
    """Fold servo row ``it``: ``_track_haptic`` for a haptic run's accumulators (``AccH``),
    nothing for a run that folds nothing (``AccOff``), else ``_track`` (only the one the run uses
    compiles)."""
    raise NotImplementedError("compiled code only")


@overload(track_row, inline="always", jit_options=INTERNAL)
def _track_row(md, P, S, A, it, t, x, v, r, y, ybar, M, Wc):
    cls = A.instance_class if isinstance(A, types.NamedTuple) else None
    if cls is AccOff:                  # a run that folds nothing: no folding compiled

        def impl(md, P, S, A, it, t, x, v, r, y, ybar, M, Wc):
            return None
        return impl
    f = _track_haptic if cls is AccH else _track

    def impl(md, P, S, A, it, t, x, v, r, y, ybar, M, Wc):
        f(md, P, S, A, it, t, x, v, r, y, ybar, M, Wc)
    return impl


def run_loop(md, ch, P, log):
    """Simulate the two sides for ``md.n_ticks`` servo ticks of ``md.Ts`` [s] with a method.

    Parameters
    ----------
    md : sim.model.Model
        Plants, servo, operator, walls (haptic mode: the VE's update times ``ve_t`` and steps).
    ch : sim.model.Channel
        The channel's realisation: arrivals of the packets *sent by* each side, in arrival order.
    P : namedtuple
        The coupling method's parameters (a ``Params`` of one of ``pspm.coupling``'s modules: it
        selects the method, ``coupling.interface``).
    log : bool
        Keep the per-tick logs (False: benchmarks; only sums and counters).

    Returns
    -------
    logs : Logs
    S : namedtuple
        The method's final ``State`` (its own logs inside).
    stats : ndarray of int64, shape (2, 6)
        Per sending side: arrived, accepted, stale, duplicates, first and last accept tick.
    sat : ndarray of int64, shape (2,)
        Ticks at which each actuator saturated.
    n_ve : int
        Haptic mode: VE steps logged (``logs.vef``, ``logs.vex`` rows).
    """
    log = bool(log)
    lg = make_logs(md, log)
    S = method.MODULES[type(P)].make_state(md, P, ch.n_sent, log)
    D = make_data(md, ch)
    A = make_acc(md, np.zeros((2, 1), np.bool_), False, False, 0.0)
    _tell(md, ch, P, S, D, lg, log, A)
    n_ve = _ticks(md, ch, P, S, D, lg, log, A)
    return lg, S, D.stats, D.sat, n_ve


def run_metrics(md, ch, P, A):
    """Simulate like ``run_loop`` without logs, folding every servo row into the accumulators of
    ``sim.online`` (teleoperation mode).

    Parameters
    ----------
    md, ch, P :
        As ``run_loop``.
    A : sim.online.Acc or AccH
        The accumulators (``sim.online.accumulators``: the lost packets, which stored energy, a
        quarter servo period; ``AccH`` for a haptic run), filled in place.

    Returns
    -------
    S : namedtuple
        The method's final ``State``.
    stats, sat :
        As ``run_loop``.
    A : sim.online.Acc
    """
    lg = make_logs(md, False)
    S = method.MODULES[type(P)].make_state(md, P, ch.n_sent, False)
    D = make_data(md, ch)
    _tell(md, ch, P, S, D, lg, False, A)
    _ticks(md, ch, P, S, D, lg, False, A)
    if isinstance(A, AccH) and A.h[H_PEND] > 0.0:      # haptic mode: the last row
        _complete_row(A)
    return S, D.stats, D.sat, A


# Without the reference-counting runtime: every array here is owned by run_loop, and the hooks
# are compiled without it too; with it, numba counts a reference to each array of each record at
# each hook, and the loop spends most of its time doing so (see coupling._util).
@njit(cache=True, error_model="numpy", _nrt=False)
def _ticks(md, ch, P, S, D, lg, log, A):
    """The tick loop of ``run_loop`` on allocated state (``A``: the accumulators of ``run_metrics``,
    used if ``A.flags[G_ON]``); returns the VE steps logged."""
    n = md.x0.shape[1]
    n_ticks = md.n_ticks
    Ts = md.Ts
    nK = md.ve_t.shape[0] if md.haptic else 0
    n_ve = 0
    seen, stats, sat, x, v, r, vr, r_prev = D.seen, D.stats, D.sat, D.x, D.v, D.r, D.vr, D.r_prev
    Wc, has_enc, newest, ptr, tau, tau_app, u, f = D.Wc, D.has_enc, D.newest, D.ptr, D.tau, D.tau_app, D.u, D.f
    push, nopush, yl, ybl, yb1, xs0 = D.push, D.nopush, D.yl, D.ybl, D.yb1, D.xs0
    F0, Cd, vm, xb, vb, Msc, xh, vh = D.F0, D.Cd, D.vm, D.xb, D.vb, D.Msc, D.xh, D.vh
    xh_sub, vh_sub, start, fcb, memo = D.xh_sub, D.vh_sub, D.start, D.fcb, D.memo   # the hand through the tick
    # the virtual proxy: state at its latest update t_k (shown until t_{k+1}), and the next one
    M2, xn, vn, fk, zero = D.M2, D.xn, D.vn, D.fk, D.zero
    # (typed int64 and bool, not literals: numba would compile the hand and the plant once more
    # for Literal[int](0) and Literal[bool](False) before unifying them)
    ph = np.int64(0); t0 = 0.0; grasp = n < 0
    dt = Ts / md.nsub
    kv = 0
    vw = md.w_on[1]
    model, mpar, fric, flim_a, K, B, enc, valpha = md.model, md.mp, md.fric, md.flim, md.K, md.B, md.enc, md.valpha
    Kh, Bh, op_side, nsub, period_ticks, haptic = md.Kh, md.Bh, md.op_side, md.nsub, md.period_ticks, md.haptic
    ph_t1, ph_kind, ph_target, ph_amp, ph_freq, ph_force = (md.ph_t1, md.ph_kind, md.ph_target, md.ph_amp,
                                                             md.ph_freq, md.ph_force)
    w_on, w_axis, w_side, w_x, w_K, w_B = md.w_on, md.w_axis, md.w_side, md.w_x, md.w_K, md.w_B
    n_arr, arr_tick, n_sent = ch.n_arr, ch.arr_tick, ch.n_sent
    track = A.flags[G_ON]

    for it in range(n_ticks):
        t = it * Ts
        for s in range(2):
            if haptic and s == 1:
                # (checked here: the call, with every record, would cost more than the tick without an update)
                if log or track or (kv < nK and md.ve_t[kv] <= t + 1e-12):
                    kv, n_ve = ve_updates(md, ch, P, S, D, lg, log, A, it, t, kv, n_ve)
                continue
            # 1. sense: the controller reads its robot (an encoder, or the exact state)
            read_encoder(x[s], v[s], enc[s], valpha[s], Ts, it == 0, r[s], vr[s])
            if it == 0:
                method.init(md, P, S, s, r[s])
            # 2. receive the packets sent by the other side that arrived by this tick
            got = False
            # (checked here: a call per tick with nothing to take doubles the loop's cost)
            if ptr[1 - s] < n_arr[1 - s] and arr_tick[1 - s, ptr[1 - s]] <= it:
                got = _receive(md, ch, P, S, s, it, it, ptr, newest, seen, stats)
            # 3. the method's tick: book the last tick, its events, the force it commands
            method.on_tick(md, P, S, s, it, t, got, newest[s], r[s], vr[s], r_prev[s], tau_app[s], tau[s], log)
            copy(r_prev[s], r[s])
            # 4. send a packet every network period
            if it % period_ticks == 0:
                q = it // period_ticks
                if q < n_sent[s]:
                    method.send(md, P, S, s, q, r[s])
                    if track and A.lost[s, q]:
                        A.f[F_LOST] += method.packet_energy(md, P, S, s, q)
            # 5. actuate: saturated by the actuator, held until the next tick
            clipped = False
            flim = flim_a[s]
            for i in range(n):
                ti = tau[s, i]
                if ti > flim:
                    ti = flim; clipped = True
                elif ti < -flim:
                    ti = -flim; clipped = True
                u[i] = ti
            # worst error of the booked work from this change of force (an encoder's readings)
            fcb[s] = force_change_bound(u, tau_app[s], enc[s]) if (it > 0 and has_enc[s]) else 0.0
            copy(tau_app[s], u)
            if clipped:
                sat[s] += 1
            if s == op_side:
                # the hand at the tick (for the log) and through it, at each substep's midpoint
                ph, t0 = phase_advance(t, ph, ph_t1, ph_kind, ph_target, ph_amp, ph_freq, t0,
                                        start, x[s], xh, vh)
                kind = ph_kind[ph]
                if log:                   # the hand at the tick: for the logged force only
                    hand_reference(kind, t0, ph_t1[ph], start, ph_target[ph], ph_amp[ph], ph_freq[ph],
                                   t, xh, vh)
                if kind != RELEASE and kind != PUSH:
                    hand_over_tick(kind, t0, ph_t1[ph], start, ph_target[ph], ph_amp[ph],
                                   ph_freq[ph], t, dt, xh_sub, vh_sub, memo)
                grasp = kind != RELEASE and kind != PUSH
                for i in range(n):
                    push[i] = ph_force[ph, i] if kind == PUSH else 0.0
            # 6. log
            if log:
                for i in range(n):
                    f[i] = _ext(md, s, i, grasp, push, xh, vh, x[s, i], v[s, i])
                copy(lg.x[s, it], x[s]); copy(lg.v[s, it], v[s]); copy(lg.f[s, it], f); copy(lg.tau[s, it], tau[s])
                E, Sv, Ni, No = method.log_values(md, P, S, s, r[s], yl, ybl)
                copy(lg.y[s, it], yl); copy(lg.ybar[s, it], ybl); lg.E[s, it] = E; lg.W[s, it] = Wc[s]
                lg.S[s, it] = Sv; lg.Nin[s, it] = Ni; lg.Nout[s, it] = No
                copy(lg.xr[s, it], r[s]); copy(lg.vr[s, it], vr[s])
                lg.ke[s, it] = kinetic_energy(model[s], mpar[s], x[s], v[s], Msc)
        if track:
            track_row(md, P, S, A, it, t, x, v, r, yl, ybl, Msc, Wc)
        # -- plants over the tick, the applied control held (zero-order hold)
        plants_over_tick(md, P, S, D, grasp, dt)
    return n_ve


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _plants_pair(md, P, S, D, grasp, dt):
    """The plants over one tick (``_ticks``), two 1-DOF point masses (``ModelP``): their substeps
    interleaved, the same arithmetic as ``plant_tick``'s; then each side's ``after_tick``."""
    x, v, tau, tau_app, fcb, Wc, xs2 = D.x, D.v, D.tau, D.tau_app, D.fcb, D.Wc, D.xs2
    xs2[0, 0] = x[0, 0]
    xs2[1, 0] = x[1, 0]
    w0, d0, w1, d1 = plant_pair_tick(md.mp, md.fric, md.B, x, v, tau_app, grasp, md.Kh, md.Bh, D.xh_sub, D.vh_sub,
                                     D.push, D.nopush, md.op_side, md.w_on, md.w_axis, md.w_side, md.w_x, md.w_K,
                                     md.w_B, md.nsub, dt)
    Wc[0] += w0
    method.after_tick(md, P, S, 0, d0, xs2[0], x[0], tau[0], tau_app[0], fcb[0])
    Wc[1] += w1
    method.after_tick(md, P, S, 1, d1, xs2[1], x[1], tau[1], tau_app[1], fcb[1])


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _plants_general(md, P, S, D, grasp, dt):
    """The plants over one tick (``_ticks``), any robot models and axes (``plant_tick``; haptic
    mode: the device only, the proxy is the VE's); then each side's ``after_tick``."""
    x, v, tau, tau_app, fcb, Wc, xs0 = D.x, D.v, D.tau, D.tau_app, D.fcb, D.Wc, D.xs0
    n = md.x0.shape[1]
    op_side = md.op_side
    for s in range(2):
        if md.haptic and s == 1:
            continue
        for i in range(n):
            xs0[i] = x[s, i]
        w, diss = plant_tick(s, md.model[s], md.mp, md.fric, md.B, x, v, tau_app,
                             s == op_side and grasp, md.Kh, md.Bh, D.xh_sub, D.vh_sub,
                             D.push if s == op_side else D.nopush, md.w_on[s], md.w_axis[s], md.w_side[s],
                             md.w_x[s], md.w_K[s], md.w_B[s], md.nsub, dt, D.F0, D.Cd, D.vm, D.xb, D.vb, D.Msc)
        Wc[s] += w
        method.after_tick(md, P, S, s, diss, xs0, x[s], tau[s], tau_app[s], fcb[s])


def plants_over_tick(md, P, S, D, grasp, dt):
    """The plants over one servo tick of ``dt`` [s] substeps: ``_plants_pair`` for two 1-DOF
    point masses (``sim.model.ModelP``), else ``_plants_general`` (only the one the run's model
    type takes compiles)."""
    raise NotImplementedError("compiled code only")


@overload(plants_over_tick, inline="always", jit_options=INTERNAL)
def _plants_over_tick(md, P, S, D, grasp, dt):
    f = _plants_pair if (isinstance(md, types.NamedTuple) and md.instance_class is ModelP) else _plants_general

    def impl(md, P, S, D, grasp, dt):
        f(md, P, S, D, grasp, dt)
    return impl


def cache_misses():
    """How many specialisations of the compiled loop this process compiled instead of loading them
    from numba's cache."""
    return sum(_ticks.stats.cache_misses.values())


#: the record types (model, method, accumulators) whose specialisation was looked up in this process
_looked_up = set()


def _tell(*args):
    """Say so (once, ``sim.jitcache``) if the loop must compile for these arguments of ``_ticks``;
    looked up once per specialisation and process (the records' types select it)."""
    key = (type(args[0]), type(args[2]), type(args[7]))
    if key in _looked_up:
        return
    _looked_up.add(key)
    if not jitcache.told() and jitcache.must_compile(_ticks, args):
        jitcache.announce(jitcache.estimate(1))


def loop_args(md, ch, P, A=None):
    """The arguments of ``_ticks`` for a run without logs (``A`` None: untracked): what
    ``must_compile`` needs to tell whether a run of these records compiles."""
    S = method.MODULES[type(P)].make_state(md, P, ch.n_sent, False)
    if A is None:
        A = make_acc(md, np.zeros((2, 1), np.bool_), False, False, 0.0)
    return md, ch, P, S, make_data(md, ch), make_logs(md, False), False, A


def must_compile(md, ch, P, A=None):
    """True if a run of these records (``run_loop``; ``A``: ``run_metrics``'s) must compile the loop."""
    return jitcache.must_compile(_ticks, loop_args(md, ch, P, A))
