"""``tdpa``: the time-domain passivity approach for position-position teleoperation over a
time-varying delay (Ryu, Artigas & Preusche 2010; energy reflection: Panzirsch, Ryu & Ferre
2019).

Each side couples its robot to the other side's position by the spring-damper (2); with the
set-position held, the coupling is passive (its spring stores, its damper dissipates).  What can
make the loop active is the communication channel, the time delay power network (TDPN) of Ryu,
Artigas & Preusche: its ports are the set-positions, and a new position y moving ybar by a jump
injects into the local spring, or takes out of it, dP = 1/2|x - y|_K^2 - 1/2|x - ybar|_K^2 (eq.
(3) of the PSPM paper), known before the jump is applied.  Per side:

- passivity observer: the energy that entered the TDPN at this port (jumps with dP < 0, the
  spring released it), E_in, and that left it here, E_out (jumps with dP > 0).  E_in is
  transmitted with every packet as a cumulative, non-decreasing number; the receiver keeps the
  largest it received (C), so loss, duplication, reordering and any delay can never make it
  credit energy that was not sent.  The observed energy available is
  E = E(0) + C - E_out (- charges), which the condition E_out <= E_in(other side, delayed) of the
  TDPN keeps >= 0;
- passivity controller: a series variable damper on the set-position (the admittance causality
  of a position channel, as on the slave side of Artigas et al.'s P-P architecture): when a jump
  would take more than E, the damper absorbs the excess by applying only the part
  ybar + lam (y - ybar) of the increment, lam in [0, 1) the largest whose dP equals E.  It acts
  only when the observer would go negative.  The next jump again aims at the latest y: the
  position drift the damper leaves is compensated as soon as energy allows.

``tdpa.reflection = true``: energy that enters the TDPN at a port and leaves it at the same port
need not travel (Panzirsch et al.): a side first keeps the energy its own port puts in, in a
reserve R of at most ``tdpa.reserve`` J, spends R before its credit, and transmits only what
does not fit in R -- so no joule is counted at both sides.

Sampled data: the coupling (2) is held over each tick; what the held force did beyond the
spring's energy (``core.sampled.held_dissipation``, from the positions read and the force
applied) is dissipated when positive and charged to R and E when negative (a saturated actuator
or a stiff contact within a tick).  What they cannot pay is a debt, and the observer is then
negative: the passivity controller pays it at once out of the spring, moving ybar toward the
robot until the spring has given up the debt (the series damper dissipating it).  Storage of
side s: S = E + R + 1/2 |x - ybar|_K^2 [J].
"""
from collections import namedtuple

import numpy as np

from pspm.core.pspm import spring_energy
from pspm.core.sampled import held_dissipation
from pspm.coupling import rkh_haptic
from pspm.coupling._util import copy, hook, part, rare
from pspm.coupling.registry import Method, logged_results
from pspm.schema import Spec

#: per-event log columns (``tdpa.csv``)
EV_T, EV_AVAIL, EV_DPY, EV_DP, EV_LAM, EV_EIN, EV_EOUT, EV_C, EV_T_SENT = range(9)
EVENT_COLS = ("t", "available", "dP_desired", "dP", "lam", "E_in", "E_out", "credit", "transmitted")

#: E0, reserve : (2,) [J]; reflection : bool
Params = namedtuple("Params", ["E0", "reserve", "reflection"])

State = namedtuple("State", [
    "ybar", "y", "E", "R", "T", "C", "Ein", "Eout", "debt", "debt_max", "withheld", "charged", "dissipated", "budget",
    "n_pc", "evf", "n_ev", "sent_x", "sent_T"])


#: the modules whose ``Params`` ``params`` may return instead of this one's (``coupling.interface``):
#: ``tdpa.kind = "rkh"`` in haptic mode, RKH's observer and controller at the device port
VARIANTS = (rkh_haptic,)


def params(cfg, md):
    """``Params`` of a resolved config; in haptic mode (``tdpa.kind = "rkh"``) ``rkh_haptic.Params``."""
    if cfg["mode"] == "haptic":
        return rkh_haptic.params(cfg, md)
    t = cfg["tdpa"]
    return Params(E0=np.array([cfg[s]["E0"] for s in ("master", "slave")], float),
                  reserve=np.full(2, float(t["reserve"])), reflection=bool(t["reflection"]))


def make_state(md, P, n_sent, log):
    n = md.x0.shape[1]
    m = n_sent.max() + 1
    max_ev = md.n_ticks if log else 1
    z = np.zeros(2)
    return State(ybar=md.x0.copy(), y=md.x0.copy(), E=P.E0.copy(), R=z.copy(), T=z.copy(), C=z.copy(),
                 Ein=z.copy(), Eout=z.copy(), debt=z.copy(), debt_max=z.copy(), withheld=z.copy(), charged=z.copy(),
                 dissipated=z.copy(), budget=z.copy(), n_pc=np.zeros(2, np.int64), evf=np.zeros((2, max_ev, 9)),
                 n_ev=np.zeros(2, np.int64), sent_x=np.zeros((2, m, n)), sent_T=np.zeros((2, m)))


@part
def _credit(S, s, e):
    """Energy e >= 0 [J] arrives at side s: it pays a debt first."""
    pay = min(e, S.debt[s])
    S.debt[s] -= pay
    S.E[s] += e - pay


@part
def _spend(S, s, e):
    """Side s spends e >= 0 [J]: the reserve first, then the credit; what they lack is a debt."""
    r = min(e, S.R[s])
    S.R[s] -= r
    e -= r
    c = min(e, S.E[s])
    S.E[s] -= c
    S.debt[s] += e - c


@part
def _put(P, S, s, e):
    """Energy e >= 0 [J] enters the TDPN at side s's port: into the reserve (reflection), up to
    its size, the rest transmitted (cumulative T); a debt is paid first."""
    S.Ein[s] += e
    pay = min(e, S.debt[s])
    S.debt[s] -= pay
    e -= pay
    if P.reflection:
        k = min(e, P.reserve[s] - S.R[s])
        if k > 0.0:
            S.R[s] += k
            e -= k
    S.T[s] += e


@part
def _pay_from_spring(md, S, s, r, ybar):
    """A debt: the passivity controller moves ybar toward the robot, x + sqrt(1 - mu)-scaled, so
    that the spring gives up as much energy as is owed (at most all it holds): the series damper
    dissipates it.  Returns the energy paid [J]."""
    K = md.K[s]
    P0 = spring_energy(r, ybar, K)
    if P0 <= 0.0:
        return 0.0
    keep = np.sqrt(max(P0 - S.debt[s], 0.0) / P0)      # spring energy scales with the offset squared
    for i in range(r.shape[0]):
        ybar[i] = r[i] + keep * (ybar[i] - r[i])
    paid = P0 - spring_energy(r, ybar, K)
    if paid >= S.debt[s]:
        S.E[s] += paid - S.debt[s]
        S.debt[s] = 0.0
    else:
        S.debt[s] -= paid
    S.withheld[s] += paid
    return paid


@rare
def init(md, P, S, s, r):
    copy(S.ybar[s], r)
    copy(S.y[s], r)


@hook
def on_packet(md, P, S, s, q, accepted):
    """Every distinct packet: the other side's cumulative transmitted energy; credit what it adds."""
    Tq = S.sent_T[1 - s, q]
    if Tq > S.C[s]:
        _credit(S, s, Tq - S.C[s])
        S.C[s] = Tq


@rare
def _jump(md, P, S, s, t, r, log):
    """A newer position y arrived: the passivity controller's share of the jump ybar -> y."""
    K = md.K[s]
    ybar, y = S.ybar[s], S.y[s]
    P0 = spring_energy(r, ybar, K)
    dPy = spring_energy(r, y, K) - P0                   # eq. (3): what the jump would inject
    avail = S.R[s] + S.E[s] if S.debt[s] <= 0.0 else 0.0
    lam = 1.0
    if dPy > avail:
        # PC: the largest lam with 1/2|r - ybar - lam (y - ybar)|_K^2 - P0 = avail
        a, b = 0.0, 0.0
        for i in range(r.shape[0]):
            dl = y[i] - ybar[i]
            a += K[i] * dl * dl
            b += K[i] * (r[i] - ybar[i]) * dl
        lam = (b + np.sqrt(b * b + 2.0 * a * avail)) / a if a > 0.0 else 0.0
        lam = min(max(lam, 0.0), 1.0)
        S.n_pc[s] += 1
    for i in range(r.shape[0]):
        ybar[i] = y[i] if lam == 1.0 else ybar[i] + lam * (y[i] - ybar[i])
    dP = spring_energy(r, ybar, K) - P0                 # what the jump applied did inject
    if dP > 0.0:
        S.Eout[s] += dP
        _spend(S, s, dP)
    else:
        _put(P, S, s, -dP)
    if dPy > dP:
        S.withheld[s] += dPy - dP
    if log:
        j = S.n_ev[s]
        e = S.evf[s, j]
        e[EV_T] = t; e[EV_AVAIL] = avail; e[EV_DPY] = dPy; e[EV_DP] = dP; e[EV_LAM] = lam
        e[EV_EIN] = S.Ein[s]; e[EV_EOUT] = S.Eout[s]; e[EV_C] = S.C[s]; e[EV_T_SENT] = S.T[s]
        S.n_ev[s] = j + 1


@hook
def on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
    """Book what the held force did over the last tick; a newer position: the PC; control (2)."""
    if it > 0:
        h = held_dissipation(tau_app, r_prev, r, S.ybar[s], md.K[s]) - S.budget[s]
        S.budget[s] = 0.0
        if h >= 0.0:
            S.dissipated[s] += h
        else:
            S.charged[s] -= h
            _spend(S, s, -h)
    if S.debt[s] > 0.0:
        _pay_from_spring(md, S, s, r, S.ybar[s])
    if got:
        copy(S.y[s], S.sent_x[1 - s, q])
        _jump(md, P, S, s, t, r, log)
    if S.debt[s] > S.debt_max[s]:                      # what the tick leaves owed (after paying)
        S.debt_max[s] = S.debt[s]
    for i in range(r.shape[0]):
        tau[i] = -md.B[s, i] * vr[i] - md.K[s, i] * (r[i] - S.ybar[s, i])


@hook
def send(md, P, S, s, q, xpos):
    """Packet q: the position read and the cumulative energy transmitted [J]."""
    copy(S.sent_x[s, q], xpos)
    S.sent_T[s, q] = S.T[s]


@hook
def after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb):
    S.budget[s] += fcb


@hook
def pending(md, P, S, s):
    """Nothing pending: the method books every tick into its storage S [J]."""
    return 0.0


@hook
def log_values(md, P, S, s, r, y, ybar):
    copy(y, S.y[s])
    copy(ybar, S.ybar[s])
    A = S.E[s] + S.R[s]
    return A - S.debt[s], A + spring_energy(r, S.ybar[s], md.K[s]), S.C[s], S.T[s]


def sent_energy(P, S):
    """(2, m) energy each packet newly made available (its cumulative less the previous one's) [J]."""
    T = S.sent_T
    return np.diff(T, axis=1, prepend=0.0)


def results(md, P, S, t):
    """The per-event log of both sides (``tdpa.csv``) and the totals."""
    rows = []
    for s in range(2):
        m = int(S.n_ev[s])
        rows.append(np.column_stack([np.full(m, s + 1.0), S.evf[s, :m]]))
    tab = np.vstack(rows) if rows else np.zeros((0, 10))
    tab = tab[np.lexsort((tab[:, 0], tab[:, 1]))]
    log = {"side": tab[:, 0]}
    for j, c in enumerate(EVENT_COLS):
        log[c] = tab[:, j + 1]
    totals = {"withheld": S.withheld.copy(), "dissipated": S.dissipated.copy(), "charged": S.charged.copy(),
              "debt_final": S.debt.copy(), "debt_max": S.debt_max.copy(), "pc_events": S.n_pc.copy(),
              "E_in": S.Ein.copy(), "E_out": S.Eout.copy()}
    return {"table": log, "totals": totals}


#: ``tdpa.kind``: the channel's observers of teleoperation (this module), or the port observer and
#: controller of Ryu, Kwon & Hannaford at a device port (``coupling.rkh``: a servo-rate wall, mode
#: wall, ``sim.wall``; the haptic device before the proxy, mode haptic, ``coupling.rkh_haptic``, or
#: before a MuJoCo VE, ``sim.device``)
TDPA_KINDS = ("channel", "rkh")


def _results(md, P, S, t, log):
    """The ``results`` adapter: this module's log, or ``rkh_haptic``'s for its ``Params``."""
    if isinstance(P, rkh_haptic.Params):
        return rkh_haptic.results(md, P, S, t, log)
    return _channel_results(md, P, S, t, log)


_channel_results = logged_results(sent_energy, results)


def check(cfg):
    """``tdpa.kind`` against the mode (``rkh``: modes wall and haptic, with either VE; modes wall
    and haptic: ``rkh`` only); the default kind left out of the resolved config, as it always
    was."""
    from pspm.schema import ConfigError

    kind, mode = cfg["tdpa"]["kind"], cfg["mode"]
    if mode == "wall" and kind != "rkh":
        raise ConfigError(f"tdpa.kind: mode = 'wall' has no network for the channel's observers; set tdpa.kind = "
                          f"'rkh' (the port observer and controller of Ryu, Kwon & Hannaford), got {kind!r}")
    if mode == "haptic" and kind != "rkh":
        raise ConfigError(f"tdpa.kind: mode = 'haptic' runs tdpa as 'rkh' only (the port observer and controller of "
                          f"Ryu, Kwon & Hannaford at the device; the VE proxy has no channel observers), got {kind!r}")
    if mode not in ("wall", "haptic") and kind == "rkh":
        raise ConfigError(f"tdpa.kind: 'rkh' runs in mode = 'wall' or 'haptic' only (a device port), "
                          f"got mode = {mode!r}")
    if kind == "channel":
        del cfg["tdpa"]["kind"]


DECLARED = (Method(
    "tdpa", "time-domain passivity: observers of the channel's energy, series variable dampers on the set-positions "
    "(Ryu, Artigas & Preusche 2010; reflection: Panzirsch et al. 2019)", "tdpa",
    results=_results, table="tdpa", log="tdpa.csv", check=check, haptic=True,
    specs={
        "tdpa.kind": Spec("choice", "channel", "tdpa: 'channel' (the channel's observers and series dampers on the "
                          "set-positions, teleoperation) or 'rkh' (modes wall and haptic, either VE: the "
                          "passivity observer at the device port and a variable damper on its force in the same "
                          "sample, Ryu, Kwon & Hannaford; in haptic mode both set-positions plain, as pd's)",
                          choices=TDPA_KINDS),
        "tdpa.reflection": Spec("bool", False, "tdpa: keep energy a port puts in for reflection at that port "
                                "(Panzirsch et al. 2019) before transmitting the rest"),
        "tdpa.reserve": Spec("float", 0.03, "tdpa: size of the reflection reserve [J]", gt=0, hi=1.0e3),
    }),)
