"""``pspm`` (and ``pd``): the spring-damper coupling (2) fed by PSPM-modulated set-positions.

The coupling-method interface (see ``pspm.coupling``) around the one side controller,
``pspm.core.side`` (which the haptic device, the real-time side and the MuJoCo VE call too): at
each servo tick the side books what the force held over the last tick really dissipated, runs a
PSPM event when a newer packet was accepted (or every network period with the IIR, or when a
charge is due) and applies (2) with the modulated ybar; every packet carries the position read
and the pending dE_x; every distinct packet's dE is credited once.  With ``enabled`` False it is
``pd``: plain delayed PD coupling on the raw set-positions (ybar = y, no energy bookkeeping).

Storage of side s: S = E + 1/2 |x - ybar|_K^2 [J]; network: ``n_in`` the dE_y credited,
``n_out`` the dE_x sent (cumulative, at the events).
"""
from collections import namedtuple

import numpy as np

from pspm.core import side
from pspm.core.pspm import DMIN_RANGE, DMIN_SAMPLES
from pspm.core.sampled import SAMPLING_HELD, SAMPLINGS
from pspm.core.side import (
    DMIN_EXACT,
    S_D_SUM,
    S_DEBT,
    S_DEBT_MAX,
    S_DR_SUM,
    S_DS_SUM,
    S_HELD_SUM,
    S_PAID_SUM,
    SideParams,
    SideState,
)
from pspm.coupling._util import copy, hook, part
from pspm.network.iir import iir_alpha

#: The two sides' ``core.side.SideParams`` (``side_params``), stacked: per side (2, n)
#: arrays K, B, enc and (2,) arrays of the per-side fields; ``enabled`` (``pd``: False), ``echo``
#: and ``period_ticks`` are the same for both.  ``side_of(P, s)`` gives side s's record.  (A
#: tuple of the two records indexed by s would be simpler, but numba copies both records at each
#: such index in the tick loop.)
Params = namedtuple("Params", ["enabled", "echo", "period_ticks", "K", "B", "enc", "has_enc", "E0", "Ebar", "iir",
                               "alpha", "dmin_mode", "sampling", "every"])

#: the two sides' ``core.side.SideState`` arrays stacked along a first axis of 2 (``sc``, ``vec``,
#: ``fl``, ``evf``, ``evx``), and the packets each side sent: ``sent_x`` (2, m, n) [m],
#: ``sent_dE`` (2, m) [J]
State = namedtuple("State", ["sc", "vec", "fl", "evf", "evx", "sent_x", "sent_dE"])


def _axes(v, n):
    return np.broadcast_to(np.asarray(v, float), (n,)).copy()


def side_params(cfg, s, *, enabled=None):
    """The side controller's parameters (``core.side.SideParams``) of side ``s`` (0: master or
    device, 1: slave or VE) of a resolved config: the one place that turns a config into them,
    for every driver (the simulator's coupling, the haptic device, the real-time side, the MuJoCo
    VE).  ``enabled``: PSPM on or off instead of ``pspm.enabled`` (the runtime's live switch).

    In haptic mode side 1 is the VE: an event at every update once a packet came (``every``), its
    dissipation known exactly (``DMIN_EXACT``, held sampling), no IIR (the config refuses it).
    """
    n = cfg["dof"]
    sc = cfg[("master", "slave")[s]]
    p = cfg["pspm"]
    Ts = 1.0 / cfg["servo_rate"]
    ve = cfg["mode"] == "haptic" and s == 1
    enc = np.zeros(n) if ve else _axes(sc["encoder"], n)
    return SideParams(
        K=_axes(sc["K"], n), B=_axes(sc["B"], n), enc=enc, has_enc=bool(np.any(enc > 0.0)), E0=float(sc["E0"]),
        Ebar=float(sc["Ebar"]), enabled=bool(p["enabled"] if enabled is None else enabled), echo=bool(p["echo"]),
        iir=bool(p["iir"]) and cfg["mode"] != "haptic",
        alpha=float(iir_alpha(p["iir_cutoff"], cfg["network"]["period"])),
        period_ticks=int(round(cfg["network"]["period"] / Ts)),
        dmin_mode=DMIN_EXACT if ve else (DMIN_SAMPLES if p["dmin"] == "samples" else DMIN_RANGE),
        sampling=SAMPLING_HELD if ve else int(SAMPLINGS[p["sampling"]]), every=ve)


def params(cfg, md):
    """``Params`` of a resolved config (``pd``: ``pspm.enabled`` False)."""
    a, b = side_params(cfg, 0), side_params(cfg, 1)
    assert a.enabled == b.enabled and a.echo == b.echo and a.period_ticks == b.period_ticks
    two = lambda f, dt=float: np.array([getattr(a, f), getattr(b, f)], dt)
    return Params(enabled=a.enabled, echo=a.echo, period_ticks=a.period_ticks, K=np.stack([a.K, b.K]),
                  B=np.stack([a.B, b.B]), enc=np.stack([a.enc, b.enc]), has_enc=two("has_enc", np.bool_),
                  E0=two("E0"), Ebar=two("Ebar"), iir=two("iir", np.bool_), alpha=two("alpha"),
                  dmin_mode=two("dmin_mode", np.int64), sampling=two("sampling", np.int64),
                  every=two("every", np.bool_))


@part
def side_of(P, s):
    """Side s's ``core.side.SideParams``."""
    return SideParams(P.K[s], P.B[s], P.enc[s], P.has_enc[s], P.E0[s], P.Ebar[s], P.enabled, P.echo, P.iir[s],
                      P.alpha[s], P.period_ticks, P.dmin_mode[s], P.sampling[s], P.every[s])


def make_state(md, P, n_sent, log):
    n = md.x0.shape[1]
    nK = md.ve_t.shape[0] if md.haptic else 0
    # at most an event per tick on a device, per VE update on the proxy (updates may be faster)
    max_ev = max(md.n_ticks, nK) if log else 1
    m = n_sent.max() + 1
    sc = np.zeros((2, side.N_S)); vec = np.zeros((2, side.N_V, n)); fl = np.zeros((2, side.N_F), np.int64)
    evf = np.zeros((2, max_ev if max_ev > 1 else 1, side.N_EVF)); evx = np.zeros((2, evf.shape[1], 4, n))
    for s in range(2):
        side.init_state(side_of(P, s), sc[s], vec[s], md.x0[s])
    return State(sc=sc, vec=vec, fl=fl, evf=evf, evx=evx, sent_x=np.zeros((2, m, n)), sent_dE=np.zeros((2, m)))


@part
def _side(S, s):
    """Side s's ``SideState`` (views of the stacked arrays)."""
    return SideState(S.sc[s], S.vec[s], S.fl[s], S.evf[s], S.evx[s])


@hook
def init(md, P, S, s, r):
    """Algorithm 1, line 1: ybar(0) = x(0) as read; the IIR starts there too."""
    side.begin(_side(S, s), r, 0.0)


@hook
def on_packet(md, P, S, s, q, accepted):
    """A distinct copy of packet q of the other side arrived: its dE, exactly once."""
    side.receive(_side(S, s), S.sent_dE[1 - s, q])


@hook
def on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
    """Servo tick of a continuous side: the side controller (``core.side``) books the last tick,
    runs the PSPM event if due and fills ``tau`` (n,) with the control (2) [N].

    ``got``: a packet newer than any accepted arrived (sequence number ``q``); ``r, vr`` the
    readings [m, m/s], ``r_prev`` the previous tick's, ``tau_app`` the force applied over the last
    tick [N], ``tau`` on entry the force (2) asked for over it.
    """
    p = side_of(P, s)
    st = _side(S, s)
    if it > 0:
        side.book_tick(p, st, r_prev, r, tau_app, tau, md.Ts)
    if got:
        side.accept(p, st, S.sent_x[1 - s, q])
    if side.event_due(p, st, it, got):
        side.run_event(p, st, t, r, log)
    side.control(p, st, r, vr, tau)


@hook
def send(md, P, S, s, q, xpos):
    """Packet q of side s: the position ``xpos`` [m] and the pending dE_x [J], once."""
    copy(S.sent_x[s, q], xpos)
    S.sent_dE[s, q] = side.take_dEx(_side(S, s))


@hook
def packet_energy(md, P, S, s, q):
    """dE_x carried by packet q of side s [J] (lost with it if no copy arrives)."""
    return S.sent_dE[s, q]


@hook
def after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb):
    """After the plant: the true damping dissipation (for the log) and the reading-error bound
    of the change of force ``fcb`` [J]."""
    st = _side(S, s)
    side.book_dissipation(st, diss)
    side.book_budget(st, fcb)


@hook
def pending(md, P, S, s):
    """The held dissipation side s booked since its last event, less the reading-error bound [J]
    >= 0: what its next event may harvest (``core.side.run_event``)."""
    sc = S.sc[s]
    h = sc[side.S_HELD] - sc[side.S_BUDGET]
    return h if h > 0.0 else 0.0


@hook
def log_values(md, P, S, s, r, y, ybar):
    """Fill the servo log's y, ybar (n,) [m]; return E, storage S [J], energy credited and sent [J]."""
    copy(y, S.vec[s, side.V_Y])
    copy(ybar, S.vec[s, side.V_YBAR])
    sc = S.sc[s]
    return sc[side.S_E], side.storage(side_of(P, s), _side(S, s), r), sc[side.S_N_IN], sc[side.S_N_OUT]


@hook
def ve_event(md, P, S, tk, got, q, x, log):
    """Haptic mode, VE update at t_k: an event at every update (``SideParams.every``) with the
    proxy's exact discrete dissipation since the previous one (``ve_dissipate``)."""
    p = side_of(P, 1)
    st = _side(S, 1)
    if got:
        side.accept(p, st, S.sent_x[0, q])
    if side.event_due(p, st, 0, got):
        side.run_event(p, st, tk, x, log)


@hook
def ve_ybar(md, P, S, out):
    """Haptic mode: the proxy's set-position ybar (n,) [m]."""
    copy(out, S.vec[1, side.V_YBAR])


@hook
def ve_dissipate(md, P, S, d):
    """Haptic mode: the damper of (7) dissipated d [J] over a VE step, exactly (sum of B2 vhat^2 T)."""
    side.book_exact(_side(S, 1), d, d)


def totals(P, S):
    """(sent_dE (2, m) [J], dissipation sums (2, 3): D_min range, samples, true D [J],
    accounting (2, 4): held dissipation, charge paid, largest and final debt [J])."""
    sc = S.sc
    return (S.sent_dE, sc[:, [S_DR_SUM, S_DS_SUM, S_D_SUM]].copy(),
            sc[:, [S_HELD_SUM, S_PAID_SUM, S_DEBT_MAX, S_DEBT]].copy())


def results(P, S, log):
    """Per-side event logs (dicts of arrays, see ``pspm.sim.run.Result.events``)."""
    return [side.event_log(SideState(S.sc[s], S.vec[s], S.fl[s] if log else np.zeros_like(S.fl[s]), S.evf[s],
                                     S.evx[s])) for s in range(2)]


# -- the registration of pspm and pd (``pspm.coupling.registry``) --------------------------------
from pspm.coupling.registry import Method, MethodResults  # noqa: E402 (appended: the body above is the side's)


def method_results(md, P, S, t, log):
    """The ``results`` adapter of the registry: events, packets' dE, dissipation sums and
    accounting (the final debt in column 3) of a run's state; no method log."""
    sent_dE, evsum, acct = totals(P, S)
    return MethodResults(results(P, S, log), sent_dE, evsum, acct, None)


DECLARED = (
    Method("pspm", "PSPM, Algorithm 1 (all pspm.* options): set-positions modulated by energy reservoirs", "pspm",
           results=method_results, haptic=True, overrides=(("pspm.enabled", True),)),
    Method("pd", "plain delayed spring-damper coupling (2) on the raw set-positions", "pspm",
           results=method_results, haptic=True, overrides=(("pspm.enabled", False),)),
)
