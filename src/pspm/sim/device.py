"""The haptic device (side 1 of Sec. IV) as a compiled loop that runs in chunks of servo ticks.

``device_ticks`` advances the device tick by tick, as the device side of ``engine.run_loop``
does, from a Python driver that owns the virtual environment (``pspm.sim.mujoco``): between two
VE updates the driver runs the device's ticks in one compiled call, then steps its VE.  Each
tick: sense (``read_encoder``), take the VE's packets that arrived (``receive``: the receiver
rule of ``pspm.network``), the side controller (``pspm.core.side``: book the tick, an event on
an accepted packet or a due charge, the control (2)), a packet every network period, the
control saturated and held, the operator (``hand_tick``) and the plant over the tick
(``plant_tick``).  No second copy of the side rule: every step of it is ``core.side``'s.

With ``rkh`` (``tdpa.kind = "rkh"``, the side controller plain: PSPM off) the control (2) then
gets Ryu, Kwon & Hannaford's passivity observer and controller at the device port, the one copy
of the rule (``coupling.rkh``), as ``coupling.rkh_haptic`` and the servo-rate wall
(``sim.wall``) run it: the PO books what the force applied over the tick just ended put into
everything behind the port, -u . (x^(k+1) - x^(k)) from the readings (``rkh_observe``), and in
the same tick the PC adds the damper -alpha v^ when that energy plus this tick's f v T would be
negative (``rkh_force``).  Without it not one operation of the tick changes.

Parameters and state are two named records (``DeviceModel``, ``DeviceData``: numba accepts
namedtuples of arrays), each holding the side controller's record (``side``: ``SideParams``,
``SideState``); the device's own scalars live in small arrays (``D_*``, ``I_*`` index them) so
the compiled call updates them in place.  May import: numpy, numba, pspm.core,
pspm.dynamics, pspm.network, pspm.coupling.
"""
from collections import namedtuple

import numpy as np
from numba import njit

from pspm.core import side
from pspm.core.sampled import force_change_bound
from pspm.coupling.rkh import rkh_force, rkh_observe
from pspm.dynamics.interaction import hand_tick, operator_force, wall_force
from pspm.dynamics.plant import plant_tick
from pspm.dynamics.robots import kinetic_energy
from pspm.dynamics.sensor import read_encoder
from pspm.network.channel import ACCEPT, DUPLICATE, classify

# receiver counters of one direction (int64 array)
C_PTR, C_NEWEST, C_ARRIVED, C_ACCEPTED, C_STALE, C_DUP, C_FIRST, C_LAST = range(8)
N_C = 8
# the device's own float scalars: its port work, the operator phase's start; with ``rkh`` the
# PO's energy of the ticks done (E_port) and what the PC's damper took (sum alpha v^2 T, its own
# estimate)
D_W, D_T0, D_EPORT, D_TAKEN = range(4)
N_D = 4
# the device's int scalars: the operator phase, grasping, saturated ticks, ticks the PC acted
I_PH, I_GRASP, I_SAT, I_PC = range(4)
N_I = 4
# the device's vectors (rows of an (N_V, n) array)
V_R, V_VR, V_RPREV, V_TAU, V_U, V_PUSH, V_START, V_XH, V_VH, V_XS0 = range(10)
N_V = 10

#: parameters of the device and its controller (fixed during a run); ``side`` the controller's
#: ``core.side.SideParams`` (``sim.model.side_params``); ``rkh`` : bool, RKH's PO/PC at the
#: device port after (2) (``coupling.rkh``; ``side`` then plain, PSPM off)
DeviceModel = namedtuple("DeviceModel", (
    "model", "mp", "fric", "flim", "B", "enc", "side", "rkh",
    "valpha", "Kh", "Bh", "ph_t1", "ph_kind", "ph_target", "ph_amp", "ph_freq", "ph_force", "w_on", "w_axis",
    "w_side", "w_x", "w_K", "w_B", "nsub", "Ts", "period_ticks", "n_sent"))
#: the device's state, its channel and its logs (mutated in place by ``device_ticks``); ``side``
#: the controller's ``core.side.SideState``; with ``rkh`` the per-tick logs (N,) sEo RKH's
#: E_obs(n) (the ticks done and this tick's f v T, f the force applied) [J], sEp the ticks done
#: only (E_port) [J], sal the PC's damping alpha [N s/m]
DeviceData = namedtuple("DeviceData", (
    "x", "v", "tau_app", "vec", "dsc", "si", "cnt", "side", "arr_tick", "arr_seq", "seen", "peer_x", "peer_dE",
    "sent_x", "sent_dE", "xh_sub", "vh_sub", "memo", "scratch_n", "Msc",
    "sx", "sv", "sf", "stau", "sy", "syb", "sxr", "svr", "sE", "ske", "sW", "sEo", "sEp", "sal"))


@njit(cache=True)
def receive(limit, it, arr_tick, arr_seq, n_arr, seen, peer_dE, cnt, st):
    """Take the peer's packets that arrived by tick ``limit`` (receiver rule, ``classify``).

    Every distinct packet's dE is credited once to the side (``core.side.receive``); returns True if one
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
    st : core.side.SideState
        The receiving side's controller.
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
        side.receive(st, peer_dE[q])          # dE of every distinct packet, exactly once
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
def device_ticks(it0, it1, P, D, n_arr, log):
    """Run the device's servo ticks it0 .. it1 - 1 (each: sense, receive, event, send, control,
    with ``P.rkh`` RKH's PO/PC, log, plant over the tick), updating the state ``D``
    (``DeviceData``) in place.

    Parameters
    ----------
    it0, it1 : int
        First tick and one past the last.
    P : DeviceModel
        Device, controller and operator parameters (``Ts`` [s] the servo period; ``rkh`` RKH's
        PO/PC at the device port).
    D : DeviceData
        State: ``x, v, tau_app`` (1, n) [m, m/s, N]; ``vec`` (N_V, n) vectors, ``dsc`` (N_D,)
        and ``si`` (N_I,) scalars, ``cnt`` (N_C,) the receiver of the VE's packets, ``side`` the
        controller's state (its event log inside); the VE's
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
    vec, dsc, si = D.vec, D.dsc, D.si
    p, st = P.side, D.side
    r, vr, r_prev = vec[V_R], vec[V_VR], vec[V_RPREV]
    tau, u, push = vec[V_TAU], vec[V_U], vec[V_PUSH]
    start, xh, vh, xs0 = vec[V_START], vec[V_XH], vec[V_VH], vec[V_XS0]
    ybar, y = st.vec[side.V_YBAR], st.vec[side.V_Y]
    F0, Cd, vm, xb, vb = D.scratch_n[0], D.scratch_n[1], D.scratch_n[2], D.scratch_n[3], D.scratch_n[4]
    x, v, tau_app = D.x, D.v, D.tau_app
    for it in range(it0, it1):
        t = it * Ts
        # -- sense: the controller reads its robot (an encoder, or the exact state)
        read_encoder(x[0], v[0], P.enc, P.valpha, Ts, it == 0, r, vr)
        if it == 0:
            side.begin(st, r, t)              # Algorithm 1, line 1: ybar(0) = x(0) as read
        else:
            side.book_tick(p, st, r_prev, r, tau_app[0], tau, Ts)
            if P.rkh:                         # the PO: the force applied over the tick just ended
                rkh_observe(dsc, D_EPORT, tau_app[0], r_prev, r)
        r_prev[:] = r
        # -- receive the VE's packets that arrived by this tick
        got = False
        if D.cnt[C_PTR] < n_arr and D.arr_tick[D.cnt[C_PTR]] <= it:
            got = receive(it, it, D.arr_tick, D.arr_seq, n_arr, D.seen, D.peer_dE, D.cnt, st)
        if got:
            side.accept(p, st, D.peer_x[D.cnt[C_NEWEST]])
        if side.event_due(p, st, it, got):
            side.run_event(p, st, t, r, log)
        # -- a packet every network period (it carries the pending dE_x once)
        if it % P.period_ticks == 0:
            q = it // P.period_ticks
            if q < P.n_sent:
                D.sent_x[q] = r
                D.sent_dE[q] = side.take_dEx(st)
        # -- control (2) from the readings, saturated by the actuator, held until the next tick
        side.control(p, st, r, vr, tau)
        al = 0.0
        if P.rkh:                             # the PC, in the same tick: E_obs(n) >= 0
            al = rkh_force(dsc, D_EPORT, tau, vr, Ts)
            if al > 0.0:
                si[I_PC] += 1
                v2 = 0.0
                for i in range(n):
                    v2 += vr[i] * vr[i]
                dsc[D_TAKEN] += al * v2 * Ts
        clipped = False
        for i in range(n):
            ti = tau[i]
            if ti > P.flim:
                ti = P.flim; clipped = True
            elif ti < -P.flim:
                ti = -P.flim; clipped = True
            u[i] = ti
        if it > 0 and p.has_enc:
            side.book_budget(st, force_change_bound(u, tau_app[0], P.enc))
        if P.rkh and log:                     # E_obs(n): the ticks done and this one's f v T, f applied
            eo = dsc[D_EPORT]
            for i in range(n):
                eo -= u[i] * vr[i] * Ts
            D.sEo[it] = eo; D.sEp[it] = dsc[D_EPORT]; D.sal[it] = al
        tau_app[0, :] = u
        if clipped:
            si[I_SAT] += 1
        # -- the operator: the hand at the tick and through it
        ph, t0, grasp = hand_tick(t, si[I_PH], dsc[D_T0], P.ph_t1, P.ph_kind, P.ph_target, P.ph_amp, P.ph_freq,
                                  P.ph_force, start, x[0], dt, xh, vh, D.xh_sub, D.vh_sub, D.memo, push)
        si[I_PH] = ph; dsc[D_T0] = t0
        si[I_GRASP] = 1 if grasp else 0
        if log:
            for i in range(n):
                fi = push[i]
                if grasp:
                    fi += operator_force(P.Kh[i], P.Bh[i], xh[i], vh[i], x[0, i], v[0, i])
                if P.w_on and i == P.w_axis:
                    fi += wall_force(P.w_side, P.w_x, P.w_K, P.w_B, x[0, i], v[0, i])
                D.sf[it, i] = fi
            D.sx[it] = x[0]; D.sv[it] = v[0]; D.stau[it] = tau
            D.sy[it] = y; D.syb[it] = ybar; D.sE[it] = st.sc[side.S_E]; D.sW[it] = dsc[D_W]
            D.sxr[it] = r; D.svr[it] = vr
            D.ske[it] = kinetic_energy(P.model, P.mp[0], x[0], v[0], D.Msc)
        # -- the plant over the tick, the applied control held (zero-order hold)
        for i in range(n):
            xs0[i] = x[0, i]
        w, diss = plant_tick(0, P.model, P.mp, P.fric, P.B, x, v, tau_app, grasp, P.Kh, P.Bh, D.xh_sub, D.vh_sub,
                             push, P.w_on, P.w_axis, P.w_side, P.w_x, P.w_K, P.w_B, P.nsub, dt, F0, Cd, vm, xb, vb,
                             D.Msc)
        dsc[D_W] += w
        side.book_dissipation(st, diss)


def new_data(p, n, n_ticks, n_sent, peer_n_sent, arr_tick, arr_seq, x0, nsub, log, max_ev, rkh=False):
    """A fresh ``DeviceData`` for n axes, n_ticks servo ticks (logs sized by ``log``; RKH's by
    ``log`` and ``rkh``); ``p`` the controller's ``SideParams``."""
    N = n_ticks if log else 1
    Nr = N if rkh else 1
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
        x=np.array([x0], float), v=z(1, n), tau_app=z(1, n), vec=vec, dsc=z(N_D), si=np.zeros(N_I, np.int64),
        cnt=cnt, side=side.new_state(p, np.asarray(x0, float), E), arr_tick=at, arr_seq=aq,
        seen=np.zeros(peer_n_sent + 1, np.bool_), peer_x=z(peer_n_sent + 1, n),
        peer_dE=z(peer_n_sent + 1), sent_x=z(n_sent + 1, n), sent_dE=z(n_sent + 1), xh_sub=z(nsub, n),
        vh_sub=z(nsub, n), memo=np.full(6, np.nan), scratch_n=z(5, n), Msc=z(n, n),
        sx=z(N, n), sv=z(N, n), sf=z(N, n), stau=z(N, n), sy=z(N, n), syb=z(N, n), sxr=z(N, n), svr=z(N, n),
        sE=z(N), ske=z(N), sW=z(N), sEo=z(Nr), sEp=z(Nr), sal=z(Nr))
