"""The haptic device (side 1 of Sec. IV) as a compiled loop that runs in chunks of servo ticks.

``device_ticks`` advances the device tick by tick, as the device side of ``engine.run_loop``
does, from a Python driver that owns the virtual environment (``pspm.sim.mujoco``): between two
VE updates the driver runs the device's ticks in one compiled call, then steps its VE.  Each
tick: sense (``read_encoder``), take the VE's packets that arrived (``receive``: the receiver
rule of ``pspm.network``), a PSPM event on an accepted packet or a due charge (the core's
``event`` through ``log_event``, harvesting min(D_min, held dissipation), ``pspm.core.sampled``),
a packet every network period, the control (2) saturated and held, the operator
(``hand_over_tick``) and the plant over the tick (``plant_tick``).  No second copy of
Algorithm 1: every event is ``pspm.core.event``.

Parameters and state are two named records (``DeviceModel``, ``DeviceData``: numba accepts
namedtuples of arrays); scalars of the state live in small arrays (``S_*``, ``I_*`` index them)
so the compiled call updates them in place.  May import: numpy, numba, pspm.core,
pspm.dynamics, pspm.network.
"""
from collections import namedtuple

import numpy as np
from numba import njit

from pspm.core.pspm import DMIN_SAMPLES, dmin_range, interval_reset, interval_track
from pspm.core.pspm import event as pspm_event
from pspm.core.sampled import SAMPLING_HELD, charge_due, force_change_bound, harvest, held_dissipation
from pspm.dynamics.interaction import (
    PUSH,
    RELEASE,
    hand_over_tick,
    hand_reference,
    operator_force,
    phase_advance,
    wall_force,
)
from pspm.dynamics.plant import plant_tick
from pspm.dynamics.robots import kinetic_energy
from pspm.dynamics.sensor import read_encoder
from pspm.network.channel import ACCEPT, DUPLICATE, classify

# per-event float log (one row per event)
(EV_T, EV_EPREV, EV_DEY, EV_DMIN, EV_DP, EV_E, EV_DEX, EV_DED, EV_DR, EV_DS, EV_DTRUE, EV_DH, EV_CHARGE,
 EV_DEBT) = range(14)
N_EVF = 14
EVX_X, EVX_Y, EVX_YBP, EVX_YB = range(4)
# receiver counters of one direction (int64 array)
C_PTR, C_NEWEST, C_ARRIVED, C_ACCEPTED, C_STALE, C_DUP, C_FIRST, C_LAST, C_NEV = range(9)
N_C = 9
# a side's float scalars: reservoir, pending energy, interval accounting, sums
(S_E, S_PEND_IN, S_PEND_OUT, S_ACC, S_DTRUE, S_TPREV, S_HELD, S_BUDGET, S_DEBT, S_W, S_T0, S_HELD_SUM,
 S_PAID_SUM, S_DEBT_MAX, S_DR_SUM, S_DS_SUM, S_D_SUM) = range(17)
N_S = 17
# the device's int scalars
I_STARTED, I_PH, I_GRASP, I_SAT = range(4)
N_I = 4
# the device's vectors (rows of an (N_V, n) array)
(V_R, V_VR, V_RPREV, V_RFIRST, V_YBAR, V_Y, V_YLATEST, V_XMAX, V_XMIN, V_TAU, V_U, V_PUSH, V_START, V_XH,
 V_VH, V_YNEW, V_XS0) = range(17)
N_V = 17

#: parameters of the device and its controller (fixed during a run)
DeviceModel = namedtuple("DeviceModel", (
    "model", "mp", "fric", "flim", "K", "B", "enabled", "dmin_mode", "echo", "Ebar", "sampling", "enc",
    "valpha", "Kh", "Bh", "ph_t1", "ph_kind", "ph_target", "ph_amp", "ph_freq", "ph_force", "w_on", "w_axis",
    "w_side", "w_x", "w_K", "w_B", "nsub", "Ts", "period_ticks", "n_sent"))
#: the device's state, its channel and its logs (mutated in place by ``device_ticks``)
DeviceData = namedtuple("DeviceData", (
    "x", "v", "tau_app", "vec", "sc", "si", "cnt", "arr_tick", "arr_seq", "seen", "peer_x", "peer_dE",
    "sent_x", "sent_dE", "xh_sub", "vh_sub", "memo", "scratch_n", "Msc",
    "sx", "sv", "sf", "stau", "sy", "syb", "sxr", "svr", "sE", "ske", "sW", "evf", "evx"))


@njit(cache=True)
def receive(limit, it, arr_tick, arr_seq, n_arr, seen, peer_dE, cnt, sc):
    """Take the peer's packets that arrived by tick ``limit`` (receiver rule, ``classify``).

    Every distinct packet's dE is credited once into ``sc[S_PEND_IN]``; returns True if one
    newer than the newest accepted came (``cnt[C_NEWEST]``: its sequence number, the new y).

    Parameters
    ----------
    limit, it : int
        Last servo tick whose arrivals are taken; the tick logged as first/last acceptance.
    arr_tick, arr_seq : ndarray, shape (m,)
        Arrival tick and sequence number of each copy, in arrival order.
    n_arr : int
        Number of copies.
    seen : ndarray of bool, shape (n_sent,)
        Sequence numbers already received (updated).
    peer_dE : ndarray, shape (n_sent,)
        Energy dE_x each packet of the peer carried [J].
    cnt : ndarray of int64, shape (N_C,)
        Receiver counters (``C_*``; updated).
    sc : ndarray, shape (N_S,)
        The receiving side's float scalars (``S_PEND_IN`` updated).
    """
    got = False
    while cnt[C_PTR] < n_arr and arr_tick[cnt[C_PTR]] <= limit:
        q = arr_seq[cnt[C_PTR]]
        cnt[C_PTR] += 1
        cnt[C_ARRIVED] += 1
        c = classify(q, cnt[C_NEWEST], seen[q])
        if c == DUPLICATE:
            cnt[C_DUP] += 1
            continue
        seen[q] = True
        sc[S_PEND_IN] += peer_dE[q]          # dE of every distinct packet, exactly once
        if c == ACCEPT:
            if got:
                cnt[C_STALE] += 1
            cnt[C_NEWEST] = q
            got = True
        else:
            cnt[C_STALE] += 1
    if got:
        if cnt[C_ACCEPTED] == 0:
            cnt[C_FIRST] = it
        cnt[C_ACCEPTED] += 1
        cnt[C_LAST] = it
    return got


@njit(cache=True)
def log_event(t, ynew, xs, Dmin, charge, Dr, Ds, Dtrue, Dh, enabled, echo, K, Ebar, ybar, y, sc, cnt, log, evf,
              evx):
    """One PSPM event at time t [s] (the core's ``event``: Algorithm 1 with the charge), logged.

    ``ybar``, ``y`` (n,) and the reservoir ``sc[S_E]`` are updated, ``sc[S_PEND_IN]`` is spent,
    the overflow dE_x is queued in ``sc[S_PEND_OUT]``.  Returns the charge paid [J].
    """
    j = cnt[C_NEV]
    if log:
        evx[j, EVX_X] = xs; evx[j, EVX_Y] = ynew; evx[j, EVX_YBP] = ybar
        evf[j, EV_T] = t; evf[j, EV_EPREV] = sc[S_E] if enabled else 0.0
    dEy = sc[S_PEND_IN] if enabled else 0.0
    Enew, dEx, dEd, dP, Dused, paid = pspm_event(enabled, ynew, xs, ybar, K, sc[S_E], dEy, Dmin, charge, Ebar,
                                                 echo, ybar)
    sc[S_E] = Enew
    sc[S_PEND_IN] = 0.0
    sc[S_PEND_OUT] += dEx
    y[:] = ynew
    sc[S_DR_SUM] += Dr; sc[S_DS_SUM] += Ds; sc[S_D_SUM] += Dtrue
    if log:
        evf[j, EV_DEY] = dEy; evf[j, EV_DMIN] = Dused; evf[j, EV_DP] = dP
        evf[j, EV_E] = Enew; evf[j, EV_DEX] = dEx; evf[j, EV_DED] = dEd
        evf[j, EV_DR] = Dr; evf[j, EV_DS] = Ds; evf[j, EV_DTRUE] = Dtrue
        evf[j, EV_DH] = Dh; evf[j, EV_CHARGE] = charge; evf[j, EV_DEBT] = charge - paid
        evx[j, EVX_YB] = ybar
        cnt[C_NEV] = j + 1
    return paid


@njit(cache=True)
def device_ticks(it0, it1, P, D, n_arr, log):
    """Run the device's servo ticks it0 .. it1 - 1 (each: sense, receive, event, send, control,
    log, plant over the tick), updating the state ``D`` (``DeviceData``) in place.

    Parameters
    ----------
    it0, it1 : int
        First tick and one past the last.
    P : DeviceModel
        Device, controller and operator parameters (``Ts`` [s] the servo period).
    D : DeviceData
        State: ``x, v, tau_app`` (1, n) [m, m/s, N]; ``vec`` (N_V, n) vectors, ``sc`` (N_S,)
        and ``si`` (N_I,) scalars, ``cnt`` (N_C,) the receiver of the VE's packets; the VE's
        packets ``peer_x`` (m, n) [m], ``peer_dE`` (m,) [J] (filled by the driver before they
        can arrive); the device's own ``sent_x``, ``sent_dE``; logs per tick and per event.
    n_arr : int
        Number of arrival records in ``D.arr_tick``.
    log : bool
        Store per-tick and per-event logs.
    """
    Ts = P.Ts
    n = D.x.shape[1]
    dt = Ts / P.nsub
    vec, sc, si = D.vec, D.sc, D.si
    r, vr, r_prev = vec[V_R], vec[V_VR], vec[V_RPREV]
    ybar, y, ylatest = vec[V_YBAR], vec[V_Y], vec[V_YLATEST]
    xmax, xmin, tau, u, push = vec[V_XMAX], vec[V_XMIN], vec[V_TAU], vec[V_U], vec[V_PUSH]
    start, xh, vh, ynew, xs0 = vec[V_START], vec[V_XH], vec[V_VH], vec[V_YNEW], vec[V_XS0]
    F0, Cd, vm, xb, vb = D.scratch_n[0], D.scratch_n[1], D.scratch_n[2], D.scratch_n[3], D.scratch_n[4]
    has_enc = False
    for i in range(n):
        if P.enc[i] > 0.0:
            has_enc = True
    x, v, tau_app = D.x, D.v, D.tau_app
    for it in range(it0, it1):
        t = it * Ts
        # -- sense: the controller reads its robot (an encoder, or the exact state)
        read_encoder(x[0], v[0], P.enc, P.valpha, Ts, it == 0, r, vr)
        if it == 0:
            # Algorithm 1, line 1: ybar(0) = x(0) as read
            vec[V_RFIRST] = r; ybar[:] = r; y[:] = r; ylatest[:] = r
            interval_reset(r, xmax, xmin)
        else:
            sc[S_ACC] += interval_track(r, r_prev, P.B[0], Ts, xmax, xmin, P.enc)
            sc[S_HELD] += held_dissipation(tau_app[0], r_prev, r, ybar, P.K)
        r_prev[:] = r
        # -- receive the VE's packets that arrived by this tick
        got = False
        if D.cnt[C_PTR] < n_arr and D.arr_tick[D.cnt[C_PTR]] <= it:
            got = receive(it, it, D.arr_tick, D.arr_seq, n_arr, D.seen, D.peer_dE, D.cnt, sc)
        if got:
            ylatest[:] = D.peer_x[D.cnt[C_NEWEST]]
            si[I_STARTED] = 1
        event = False
        if got:
            ynew[:] = ylatest
            event = True
        Hnet = sc[S_HELD] - sc[S_BUDGET]
        if not event and P.enabled and charge_due(P.sampling, Hnet, sc[S_DEBT]):
            ynew[:] = y                  # a charge is due: an event now, same y
            event = True
        if event:
            Dr = dmin_range(P.B[0], xmax, xmin, t - sc[S_TPREV], P.enc) if it > 0 else 0.0   # eq. (5)
            Ds = sc[S_ACC]
            Dmin, charge = harvest(P.sampling, Ds if P.dmin_mode == DMIN_SAMPLES else Dr, Hnet, sc[S_DEBT])
            paid = log_event(t, ynew, r, Dmin, charge, Dr, Ds, sc[S_DTRUE], Hnet, P.enabled, P.echo, P.K, P.Ebar,
                             ybar, y, sc, D.cnt, log, D.evf, D.evx)
            sc[S_DEBT] = charge - paid if P.enabled else 0.0
            sc[S_HELD_SUM] += sc[S_HELD]; sc[S_PAID_SUM] += paid
            if sc[S_DEBT] > sc[S_DEBT_MAX]:
                sc[S_DEBT_MAX] = sc[S_DEBT]
            interval_reset(r, xmax, xmin)
            sc[S_ACC] = 0.0; sc[S_DTRUE] = 0.0; sc[S_TPREV] = t; sc[S_HELD] = 0.0; sc[S_BUDGET] = 0.0
        # -- a packet every network period (it carries the pending dE_x once)
        if it % P.period_ticks == 0:
            q = it // P.period_ticks
            if q < P.n_sent:
                D.sent_x[q] = r
                D.sent_dE[q] = sc[S_PEND_OUT]
                sc[S_PEND_OUT] = 0.0
        # -- control (2) from the readings, saturated by the actuator, held until the next tick
        clipped = False
        for i in range(n):
            tau[i] = -P.B[0, i] * vr[i] - P.K[i] * (r[i] - ybar[i])
            ti = tau[i]
            if ti > P.flim:
                ti = P.flim; clipped = True
            elif ti < -P.flim:
                ti = -P.flim; clipped = True
            u[i] = ti
        if it > 0 and has_enc:
            sc[S_BUDGET] += force_change_bound(u, tau_app[0], P.enc)
        tau_app[0, :] = u
        if clipped:
            si[I_SAT] += 1
        # -- the operator: the hand at the tick and through it
        ph = si[I_PH]
        ph, t0 = phase_advance(t, ph, P.ph_t1, P.ph_kind, P.ph_target, P.ph_amp, P.ph_freq, sc[S_T0], start,
                               x[0], xh, vh)
        si[I_PH] = ph; sc[S_T0] = t0
        k = P.ph_kind[ph]
        hand_reference(k, t0, P.ph_t1[ph], start, P.ph_target[ph], P.ph_amp[ph], P.ph_freq[ph], t, xh, vh)
        grasp = k != RELEASE and k != PUSH
        if grasp:
            hand_over_tick(k, t0, P.ph_t1[ph], start, P.ph_target[ph], P.ph_amp[ph], P.ph_freq[ph], t, dt,
                           D.xh_sub, D.vh_sub, D.memo)
        si[I_GRASP] = 1 if grasp else 0
        for i in range(n):
            push[i] = P.ph_force[ph, i] if k == PUSH else 0.0
        if log:
            for i in range(n):
                fi = push[i]
                if grasp:
                    fi += operator_force(P.Kh[i], P.Bh[i], xh[i], vh[i], x[0, i], v[0, i])
                if P.w_on and i == P.w_axis:
                    fi += wall_force(P.w_side, P.w_x, P.w_K, P.w_B, x[0, i], v[0, i])
                D.sf[it, i] = fi
            D.sx[it] = x[0]; D.sv[it] = v[0]; D.stau[it] = tau
            D.sy[it] = y; D.syb[it] = ybar; D.sE[it] = sc[S_E]; D.sW[it] = sc[S_W]
            D.sxr[it] = r; D.svr[it] = vr
            D.ske[it] = kinetic_energy(P.model, P.mp[0], x[0], v[0], D.Msc)
        # -- the plant over the tick, the applied control held (zero-order hold)
        for i in range(n):
            xs0[i] = x[0, i]
        w, diss = plant_tick(0, P.model, P.mp, P.fric, P.B, x, v, tau_app, grasp, P.Kh, P.Bh, D.xh_sub, D.vh_sub,
                             push, P.w_on, P.w_axis, P.w_side, P.w_x, P.w_K, P.w_B, P.nsub, dt, F0, Cd, vm, xb, vb,
                             D.Msc)
        sc[S_W] += w
        sc[S_DTRUE] += diss
        if P.sampling != SAMPLING_HELD and P.enabled:
            ws = 0.0
            for i in range(n):
                ws += (tau_app[0, i] - tau[i]) * (x[0, i] - xs0[i])
            if ws > 0.0:
                sc[S_DEBT] += ws


def new_data(n, n_ticks, n_sent, peer_n_sent, arr_tick, arr_seq, x0, nsub, log, max_ev):
    """A fresh ``DeviceData`` for n axes, n_ticks servo ticks (logs sized by ``log``)."""
    N = n_ticks if log else 1
    E = max_ev if log else 1
    z = lambda *s: np.zeros(s)
    vec = np.zeros((N_V, n))
    vec[V_START] = x0
    cnt = np.zeros(N_C, np.int64)
    cnt[C_NEWEST] = -1
    m = max(1, len(arr_tick))
    at = np.full(m, np.iinfo(np.int64).max, np.int64)
    aq = np.zeros(m, np.int64)
    at[:len(arr_tick)] = arr_tick
    aq[:len(arr_seq)] = arr_seq
    return DeviceData(
        x=np.array([x0], float), v=z(1, n), tau_app=z(1, n), vec=vec, sc=z(N_S), si=np.zeros(N_I, np.int64),
        cnt=cnt, arr_tick=at, arr_seq=aq, seen=np.zeros(peer_n_sent + 1, np.bool_), peer_x=z(peer_n_sent + 1, n),
        peer_dE=z(peer_n_sent + 1), sent_x=z(n_sent + 1, n), sent_dE=z(n_sent + 1), xh_sub=z(nsub, n),
        vh_sub=z(nsub, n), memo=np.full(6, np.nan), scratch_n=z(5, n), Msc=z(n, n),
        sx=z(N, n), sv=z(N, n), sf=z(N, n), stau=z(N, n), sy=z(N, n), syb=z(N, n), sxr=z(N, n), svr=z(N, n),
        sE=z(N), ske=z(N), sW=z(N), evf=z(E, N_EVF), evx=z(E, 4, n))
