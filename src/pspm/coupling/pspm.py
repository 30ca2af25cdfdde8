"""``pspm`` (and ``pd``): the spring-damper coupling (2) fed by PSPM-modulated set-positions.

The coupling-method interface (see ``pspm.coupling``) around the one implementation of
Algorithm 1, ``pspm.core``: at each servo tick the side books what the force held over the last
tick really dissipated (``core.sampled``), runs a PSPM event when a newer packet was accepted
(or every network period with the IIR, or when a charge is due) and applies (2) with the
modulated ybar; every packet carries the position read and the pending dE_x; every distinct
packet's dE is credited once.  With ``enabled`` False it is ``pd``: plain delayed PD coupling
on the raw set-positions (ybar = y, no energy bookkeeping).

Storage of side s: S = E + 1/2 |x - ybar|_K^2 [J]; network: ``n_in`` the dE_y credited,
``n_out`` the dE_x sent (cumulative, at the events).
"""
from collections import namedtuple

import numpy as np

from pspm.core.pspm import DMIN_SAMPLES, dmin_range, interval_reset, interval_track, spring_energy
from pspm.core.pspm import event as pspm_event
from pspm.core.sampled import SAMPLING_HELD, charge_due, harvest, held_dissipation, saturation_work
from pspm.coupling._util import copy, hook, rare
from pspm.network.iir import iir_step

# columns of the per-event float log
(EV_T, EV_EPREV, EV_DEY, EV_DMIN, EV_DP, EV_E, EV_DEX, EV_DED, EV_DR, EV_DS, EV_DTRUE, EV_DH, EV_CHARGE,
 EV_DEBT, EV_DPY) = range(15)
N_EVF = 15
# per-axis event log blocks
EVX_X, EVX_Y, EVX_YBP, EVX_YB = range(4)

#: enabled, iir, echo : bool; alpha : IIR gain; dmin_mode, sampling : int (``core`` codes);
#: E0, Ebar : (2,) initial reservoir and ceiling [J]
Params = namedtuple("Params", ["enabled", "iir", "alpha", "dmin_mode", "echo", "E0", "Ebar", "sampling"])

State = namedtuple("State", [
    "ybar", "y", "z", "ylatest", "rfirst", "ynew", "E", "xmax", "xmin", "acc_s", "d_true", "t_prev", "held",
    "budget", "debt", "pend_in", "pend_out", "started", "evf", "evx", "n_ev", "evsum", "acct", "sent_x",
    "sent_dE", "n_in", "n_out", "withheld"])


def params(cfg, md):
    """``Params`` of a resolved config (``pd``: ``pspm.enabled`` False)."""
    from pspm.core.pspm import DMIN_RANGE
    from pspm.core.sampled import SAMPLINGS
    from pspm.network.iir import iir_alpha

    p = cfg["pspm"]
    sides = (cfg["master"], cfg["slave"])
    return Params(enabled=bool(p["enabled"]), iir=bool(p["iir"]), alpha=iir_alpha(p["iir_cutoff"],
                  cfg["network"]["period"]), dmin_mode=DMIN_SAMPLES if p["dmin"] == "samples" else DMIN_RANGE,
                  echo=bool(p["echo"]),
                  E0=np.array([s["E0"] for s in sides]) if p["enabled"] else np.zeros(2),
                  Ebar=np.array([s["Ebar"] for s in sides]), sampling=SAMPLINGS[p["sampling"]])


@rare
def make_state(md, P, n_sent, log):
    n = md.x0.shape[1]
    nK = md.ve_t.shape[0] if md.haptic else 0
    # at most an event per tick on a device, per VE update on the proxy (updates may be faster)
    max_ev = max(md.n_ticks, nK) if log else 1
    m = n_sent.max() + 1
    x0 = md.x0
    return State(
        ybar=x0.copy(), y=x0.copy(), z=x0.copy(), ylatest=x0.copy(), rfirst=x0.copy(), ynew=np.zeros(n),
        E=P.E0.copy(), xmax=x0.copy(), xmin=x0.copy(), acc_s=np.zeros(2), d_true=np.zeros(2), t_prev=np.zeros(2),
        held=np.zeros(2), budget=np.zeros(2), debt=np.zeros(2), pend_in=np.zeros(2), pend_out=np.zeros(2),
        started=np.zeros(2, np.bool_), evf=np.zeros((2, max_ev, N_EVF)), evx=np.zeros((2, max_ev, 4, n)),
        n_ev=np.zeros(2, np.int64), evsum=np.zeros((2, 3)), acct=np.zeros((2, 4)), sent_x=np.zeros((2, m, n)),
        sent_dE=np.zeros((2, m)), n_in=np.zeros(2), n_out=np.zeros(2), withheld=np.zeros(2))


@rare
def _event(md, P, S, s, t, ynew, xs, Dmin, charge, Dr, Ds, Dtrue, Dh, log):
    """One PSPM event of side s at time t (the core's ``event``: Algorithm 1 with the charge),
    logged; returns the charge paid."""
    j = S.n_ev[s]
    K = md.K[s]
    if log:
        copy(S.evx[s, j, EVX_X], xs); copy(S.evx[s, j, EVX_Y], ynew); copy(S.evx[s, j, EVX_YBP], S.ybar[s])
        S.evf[s, j, EV_T] = t; S.evf[s, j, EV_EPREV] = S.E[s] if P.enabled else 0.0
    dEy = S.pend_in[s] if P.enabled else 0.0
    ybar = S.ybar[s]
    dPy = spring_energy(xs, ynew, K) - spring_energy(xs, ybar, K) if P.enabled else 0.0   # the raw jump (3)
    Enew, dEx, dEd, dP, Dmin, paid = pspm_event(P.enabled, ynew, xs, ybar, K, S.E[s], dEy, Dmin, charge,
                                                P.Ebar[s], P.echo, ybar)
    S.E[s] = Enew
    S.pend_in[s] = 0.0
    S.pend_out[s] += dEx
    copy(S.y[s], ynew)
    S.evsum[s, 0] += Dr; S.evsum[s, 1] += Ds; S.evsum[s, 2] += Dtrue
    S.n_in[s] += dEy; S.n_out[s] += dEx
    if dPy > dP:                  # jump energy the modulation withheld
        S.withheld[s] += dPy - dP
    if log:
        S.evf[s, j, EV_DEY] = dEy; S.evf[s, j, EV_DMIN] = Dmin; S.evf[s, j, EV_DP] = dP
        S.evf[s, j, EV_E] = Enew; S.evf[s, j, EV_DEX] = dEx; S.evf[s, j, EV_DED] = dEd
        S.evf[s, j, EV_DR] = Dr; S.evf[s, j, EV_DS] = Ds; S.evf[s, j, EV_DTRUE] = Dtrue
        S.evf[s, j, EV_DH] = Dh; S.evf[s, j, EV_CHARGE] = charge; S.evf[s, j, EV_DEBT] = charge - paid
        S.evf[s, j, EV_DPY] = dPy
        copy(S.evx[s, j, EVX_YB], S.ybar[s])
        S.n_ev[s] = j + 1
    return paid


@rare
def init(md, P, S, s, r):
    """Algorithm 1, line 1: ybar(0) = x(0) as read; the IIR starts there too."""
    copy(S.rfirst[s], r); copy(S.ybar[s], r); copy(S.y[s], r); copy(S.ylatest[s], r)
    interval_reset(r, S.xmax[s], S.xmin[s])


@hook
def on_packet(md, P, S, s, q, accepted):
    """A distinct copy of packet q of the other side arrived: its dE, exactly once."""
    S.pend_in[s] += S.sent_dE[1 - s, q]


@hook
def on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
    """Servo tick of a continuous side: book the last tick, the PSPM event if due, control (2).

    ``got``: a packet newer than any accepted arrived (sequence number ``q``); ``r, vr`` the
    readings [m, m/s], ``r_prev`` the previous tick's, ``tau_app`` the force applied over the last
    tick [N]; fills ``tau`` (n,) with the commanded control (2) [N].
    """
    if it > 0:
        S.acc_s[s] += interval_track(r, r_prev, md.B[s], md.Ts, S.xmax[s], S.xmin[s], md.enc[s])
        # what the force held over the last tick really dissipated (readings, ybar then)
        S.held[s] += held_dissipation(tau_app, r_prev, r, S.ybar[s], md.K[s])
    if got:
        copy(S.ylatest[s], S.sent_x[1 - s, q])
        if P.iir and not S.started[s]:
            copy(S.z[s], S.rfirst[s])
        S.started[s] = True
    # -- PSPM event at this tick?
    ynew = S.ynew
    event = False
    if P.iir and not md.haptic:
        if S.started[s] and it % md.period_ticks == 0:
            iir_step(S.z[s], S.ylatest[s], P.alpha)
            copy(ynew, S.z[s])
            event = True
    elif got:
        copy(ynew, S.ylatest[s])
        event = True
    Hnet = S.held[s] - S.budget[s]
    if not event and P.enabled and charge_due(P.sampling, Hnet, S.debt[s]):
        # a charge is due (a debt, or the held control gave energy): an event now, same y
        copy(ynew, S.y[s])
        event = True
    if event:
        Dr = dmin_range(md.B[s], S.xmax[s], S.xmin[s], t - S.t_prev[s], md.enc[s]) if it > 0 else 0.0   # eq. (5)
        Ds = S.acc_s[s]
        Dmin, charge = harvest(P.sampling, Ds if P.dmin_mode == DMIN_SAMPLES else Dr, Hnet, S.debt[s])
        paid = _event(md, P, S, s, t, ynew, r, Dmin, charge, Dr, Ds, S.d_true[s], Hnet, log)
        S.debt[s] = charge - paid if P.enabled else 0.0   # what the event cannot pay stays a debt
        S.acct[s, 0] += S.held[s]; S.acct[s, 1] += paid
        if S.debt[s] > S.acct[s, 2]:
            S.acct[s, 2] = S.debt[s]
        interval_reset(r, S.xmax[s], S.xmin[s])
        S.acc_s[s] = 0.0; S.d_true[s] = 0.0; S.t_prev[s] = t; S.held[s] = 0.0; S.budget[s] = 0.0
    # -- control (2) from the readings and ybar
    for i in range(r.shape[0]):
        tau[i] = -md.B[s, i] * vr[i] - md.K[s, i] * (r[i] - S.ybar[s, i])


@hook
def send(md, P, S, s, q, xpos):
    """Packet q of side s: the position ``xpos`` [m] and the pending dE_x [J], once."""
    copy(S.sent_x[s, q], xpos)
    S.sent_dE[s, q] = S.pend_out[s]
    S.pend_out[s] = 0.0


@hook
def packet_energy(md, P, S, s, q):
    """dE_x carried by packet q of side s [J] (lost with it if no copy arrives)."""
    return S.sent_dE[s, q]


@hook
def after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb):
    """After the plant: the continuous damping dissipation (for the log), the reading-error bound
    of the change of force ``fcb`` [J], and (continuous sampling only) the work a saturated
    actuator put in beyond (2), charged (held accounting books the applied force itself)."""
    S.d_true[s] += diss
    S.budget[s] += fcb
    if P.sampling != SAMPLING_HELD and P.enabled:
        S.debt[s] += saturation_work(u, tau, x0, x1)


@hook
def log_values(md, P, S, s, r, y, ybar):
    """Fill the servo log's y, ybar (n,) [m]; return E, storage S [J], energy credited and sent [J]."""
    copy(y, S.y[s])
    copy(ybar, S.ybar[s])
    return S.E[s], S.E[s] + spring_energy(r, S.ybar[s], md.K[s]), S.n_in[s], S.n_out[s]


@hook
def ve_event(md, P, S, tk, got, q, x, log):
    """Haptic mode, VE update at t_k: an event at every update with the proxy's exact discrete
    dissipation since the previous one (sum of B2 vhat^2 T, no estimate needed)."""
    if got:
        copy(S.ylatest[1], S.sent_x[0, q])
        S.started[1] = True
    if S.started[1]:
        copy(S.ynew, S.ylatest[1])
        d = S.d_true[1]
        _event(md, P, S, 1, tk, S.ynew, x, d, 0.0, d, d, d, d, log)
        S.d_true[1] = 0.0


def results(P, S, log):
    """Per-side event logs (dicts of arrays, see ``pspm.sim.run.Result.events``)."""
    events = []
    for s in range(2):
        m = int(S.n_ev[s]) if log else 0
        F, X = S.evf[s, :m], S.evx[s, :m]
        events.append(dict(
            k=np.arange(1, m + 1), t=F[:, EV_T], E_prev=F[:, EV_EPREV], dEy=F[:, EV_DEY], Dmin_prev=F[:, EV_DMIN],
            dP=F[:, EV_DP], E=F[:, EV_E], dEx=F[:, EV_DEX], dEd=F[:, EV_DED], x=X[:, EVX_X], y=X[:, EVX_Y],
            ybar_prev=X[:, EVX_YBP], ybar=X[:, EVX_YB], Dmin_range=F[:, EV_DR], Dmin_samples=F[:, EV_DS],
            D=F[:, EV_DTRUE], Dmin_held=F[:, EV_DH], charge=F[:, EV_CHARGE], debt=F[:, EV_DEBT],
            dP_raw=F[:, EV_DPY]))
    return events


# -- the registration of pspm and pd (``pspm.coupling.registry``) --------------------------------
from pspm.coupling.registry import Method, MethodResults  # noqa: E402 (appended: the body above is the side's)


def method_results(md, P, S, t, log):
    """The ``results`` adapter of the registry: events, packets' dE, dissipation sums and
    accounting (the final debt in column 3) of a run's state; no method log."""
    acct = S.acct.copy()
    acct[:, 3] = S.debt
    return MethodResults(results(P, S, log), S.sent_dE, S.evsum, acct, None)


DECLARED = (
    Method("pspm", "PSPM, Algorithm 1 (all pspm.* options): set-positions modulated by energy reservoirs", "pspm",
           results=method_results, haptic=True, overrides=(("pspm.enabled", True),)),
    Method("pd", "plain delayed spring-damper coupling (2) on the raw set-positions", "pspm",
           results=method_results, haptic=True, overrides=(("pspm.enabled", False),)),
)
