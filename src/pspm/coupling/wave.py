"""``wave``: wave variables with wave integrals and an energy-bounded reconstruction
(Niemeyer & Slotine 1991, 2004; varying delays: Lozano, Chopra & Spong 2002).

Each side couples its robot to a massless node y by the spring-damper (2) and the node to the
channel by the wave transformation of impedance b [N s/m] (Niemeyer & Slotine): with F the
coupling's force on the node's side of the channel and ydot the node's velocity, the side sends
the wave u = (b ydot + F) / sqrt(2b) and is driven by the incoming wave v = (b ydot - F) / sqrt(2b);
the power into the channel is ydot F = 1/2 u^2 - 1/2 v^2, so the channel is passive whenever the
wave energy coming out never exceeds the wave energy that went in.  Given v, each tick solves the
node: ydot = (sqrt(2b) v + K (x - y) + B xdot) / (b + B), F = K (x - y) + B (xdot - ydot),
u = sqrt(2b) ydot - v, and the robot gets -F, held over the tick.  Where the actuator would
saturate, F is its limit at both ends (the node sees the force the robot gets) and
ydot = (sqrt(2b) v + F) / b.

The variant (Niemeyer & Slotine 2004, "Telemanipulation with time delays", wave integrals with a
reconstruction filter; chosen because it needs no knowledge of the delay, unlike the
sqrt(1 - dT/dt) gain of Lozano, Chopra & Spong, and survives loss, duplication and reordering):

- every packet carries the wave *integral* U = int u dt (starting at b y(0) / sqrt(2b), so it
  carries the absolute position: positions cannot drift apart by lost or reordered samples) and
  the cumulative wave energy E = int 1/2 u^2 dt, with its send time;
- the receiver keeps the newest packet's U as its target and credits the increase of the largest
  E received to its wave-energy budget C (never more than was sent: E only grows);
- it reconstructs v so that its own integral V reaches the target at a constant rate over the
  time the packets' integral took to build up (the send-time gap): by Cauchy-Schwarz that costs
  at most the wave energy those packets carried, with loss (a longer gap) too, and merging
  plans under varying delay only lowers the cost (convexity); each tick v is scaled down if
  1/2 v^2 Ts would exceed C (round-off, an initial offset, energy spent on a held-force debt).
  With ``wave.C_max`` > 0, C is capped: wave energy received beyond it is dissipated (counted in
  ``overflow``), which bounds what a side can later give back in one burst and only removes
  energy, so passivity is kept.
  So the output wave energy never exceeds the input wave energy received: passive under any
  delay, loss, duplication and reordering.  At rest both integrals agree, which with both
  directions gives y1 = y2: the positions coordinate.

Sampled data: over each tick the robot gets the held force; what the controller took from the
robot and the channel beyond its spring's energy, h = -tau . dx + (1/2 v^2 - 1/2 u^2) Ts - dP,
from the positions read and the force applied, is dissipated when positive and charged to C when
negative (a saturated actuator, a stiff contact within a tick).  What C cannot pay is a debt,
paid at once out of the spring: the node moves toward the robot until the spring has given it
up (the integrals do not follow such a move: the positions keep that offset).  Storage of
side s: S = 1/2 |x - y|_K^2 + C + 1/2 |v|^2 Ts (the wave energy committed to the tick in progress)
[J].
"""
from collections import namedtuple

import numpy as np

from pspm.core.pspm import spring_energy
from pspm.coupling._util import copy, hook, part, rare
from pspm.coupling.registry import Method, logged_results
from pspm.schema import Spec

#: b : wave impedance [N s/m]; sq : sqrt(2 b); E0 : (2,) initial wave-energy budget [J];
#: C_max : (2,) the budget's capacity [J] (inf: none); period : packet period [s]
Params = namedtuple("Params", ["b", "sq", "E0", "C_max", "period"])

State = namedtuple("State", [
    "y", "ylog", "U", "Eo", "V", "target", "C", "Ecred", "t_last", "plan", "debt", "debt_max", "vin", "wout",
    "P_prev", "withheld", "overflow", "dissipated", "charged", "budget", "lv", "lw", "lV", "lU", "sent_U", "sent_E",
    "sent_t"])


def params(cfg, md):
    b = float(cfg["wave"]["b"])
    cap = float(cfg["wave"]["C_max"]) if cfg["wave"]["C_max"] > 0 else np.inf
    return Params(b=b, sq=float(np.sqrt(2.0 * b)), E0=np.array([cfg[s]["E0"] for s in ("master", "slave")], float),
                  C_max=np.full(2, cap), period=float(cfg["network"]["period"]))


def make_state(md, P, n_sent, log):
    n = md.x0.shape[1]
    m = n_sent.max() + 1
    N = md.n_ticks if log else 1
    z = np.zeros(2)
    U0 = md.x0 * (P.b / P.sq)                             # b y(0) / sqrt(2b)
    return State(y=md.x0.copy(), ylog=md.x0.copy(), U=U0.copy(), Eo=z.copy(), V=U0.copy(), target=U0.copy(),
                 C=P.E0.copy(), Ecred=z.copy(), t_last=z.copy(), plan=z.copy(), debt=z.copy(), debt_max=z.copy(),
                 vin=np.zeros((2, n)), wout=np.zeros((2, n)), P_prev=z.copy(), withheld=z.copy(), overflow=z.copy(),
                 dissipated=z.copy(), charged=z.copy(), budget=z.copy(), lv=np.zeros((2, N, n)),
                 lw=np.zeros((2, N, n)), lV=np.zeros((2, N, n)), lU=np.zeros((2, N, n)),
                 sent_U=np.zeros((2, m, n)), sent_E=np.zeros((2, m)), sent_t=np.zeros((2, m)))


@part
def _credit(P, S, s, e):
    """Wave energy e >= 0 [J] received: a debt first; beyond the capacity it is dissipated."""
    pay = min(e, S.debt[s])
    S.debt[s] -= pay
    S.C[s] += e - pay
    if S.C[s] > P.C_max[s]:
        S.overflow[s] += S.C[s] - P.C_max[s]
        S.C[s] = P.C_max[s]


@part
def _charge(S, s, e):
    c = min(e, S.C[s])
    S.C[s] -= c
    S.debt[s] += e - c


@part
def _pay_from_spring(md, P, S, s, r, y):
    """A debt: move the node toward the robot until the coupling's spring has given up the debt
    (at most all it holds).  Returns the energy paid [J]."""
    K = md.K[s]
    P0 = spring_energy(r, y, K)
    if P0 <= 0.0:
        return 0.0
    keep = np.sqrt(max(P0 - S.debt[s], 0.0) / P0)
    for i in range(r.shape[0]):
        y[i] = r[i] + keep * (y[i] - r[i])
    paid = P0 - spring_energy(r, y, K)
    if paid >= S.debt[s]:
        extra = paid - S.debt[s]
        kept = min(extra, max(P.C_max[s] - S.C[s], 0.0))
        S.C[s] += kept
        S.overflow[s] += extra - kept                  # beyond the capacity: dissipated
        S.debt[s] = 0.0
    else:
        S.debt[s] -= paid
    S.withheld[s] += paid
    return paid


@rare
def init(md, P, S, s, r):
    for i in range(r.shape[0]):
        S.y[s, i] = r[i]
        S.ylog[s, i] = r[i]
        S.U[s, i] = r[i] * (P.b / P.sq)
        S.V[s, i] = S.U[s, i]
        S.target[s, i] = S.U[s, i]


@hook
def on_packet(md, P, S, s, q, accepted):
    """Every distinct packet: credit the increase of the wave energy sent; a newer one: the
    target integral, and the time over which it built up."""
    o = 1 - s
    Eq = S.sent_E[o, q]
    if Eq > S.Ecred[s]:
        _credit(P, S, s, Eq - S.Ecred[s])
        S.Ecred[s] = Eq
    if accepted:
        copy(S.target[s], S.sent_U[o, q])
        S.plan[s] += S.sent_t[o, q] - S.t_last[s]
        S.t_last[s] = S.sent_t[o, q]


@hook
def on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
    """Book the last tick; reconstruct the incoming wave; solve the node; the force on the robot."""
    n = r.shape[0]
    K, B, Ts = md.K[s], md.B[s], md.Ts
    y, vin, wout = S.y[s], S.vin[s], S.wout[s]
    if it > 0:
        h = -S.budget[s]
        S.budget[s] = 0.0
        ew = 0.0
        for i in range(n):
            h -= tau_app[i] * (r[i] - r_prev[i])
            h += 0.5 * (vin[i] * vin[i] - wout[i] * wout[i]) * Ts
            ew += 0.5 * wout[i] * wout[i] * Ts
            S.U[s, i] += wout[i] * Ts                   # the wave sent over the last tick
        S.Eo[s] += ew
        h -= spring_energy(r, y, K) - S.P_prev[s]
        if h >= 0.0:
            S.dissipated[s] += h
        else:
            S.charged[s] -= h
            _charge(S, s, -h)
    # reconstruction: V to the target at a constant rate over the planned time, within C
    T = S.plan[s] if S.plan[s] > Ts else Ts
    e = 0.0
    for i in range(n):
        vin[i] = (S.target[s, i] - S.V[s, i]) / T
        e += 0.5 * vin[i] * vin[i] * Ts
    if e > S.C[s]:
        k = np.sqrt(S.C[s] / e) if S.C[s] > 0.0 else 0.0
        S.withheld[s] += e * (1.0 - k * k)
        e = 0.0
        for i in range(n):
            vin[i] *= k
            e += 0.5 * vin[i] * vin[i] * Ts
    S.C[s] -= e
    if S.C[s] < 0.0:                                     # round-off of the scaling
        _charge(S, s, -S.C[s])
        S.C[s] = 0.0
    S.plan[s] = S.plan[s] - Ts if S.plan[s] > Ts else 0.0
    if S.debt[s] > 0.0:
        _pay_from_spring(md, P, S, s, r, y)
    if S.debt[s] > S.debt_max[s]:                      # what the tick leaves owed (after paying)
        S.debt_max[s] = S.debt[s]
    # the node: the wave relation with the coupling (2) to the robot
    S.P_prev[s] = spring_energy(r, y, K)
    flim = md.flim[s]
    for i in range(n):
        S.V[s, i] += vin[i] * Ts
        yd = (P.sq * vin[i] + K[i] * (r[i] - y[i]) + B[i] * vr[i]) / (P.b + B[i])
        F = K[i] * (r[i] - y[i]) + B[i] * (vr[i] - yd)
        if F > flim or F < -flim:
            # the actuator saturates: the node sees the force the robot gets, and the wave
            # relation alone gives its motion (v = (b ydot - F) / sqrt(2b))
            F = flim if F > 0.0 else -flim
            yd = (P.sq * vin[i] + F) / P.b
        wout[i] = P.sq * yd - vin[i]
        tau[i] = -F
        S.ylog[s, i] = y[i]
        y[i] += yd * Ts
    if log:
        copy(S.lv[s, it], vin); copy(S.lw[s, it], wout); copy(S.lV[s, it], S.V[s]); copy(S.lU[s, it], S.target[s])


@hook
def send(md, P, S, s, q, xpos):
    """Packet q: the wave integral and energy sent so far, and the send time."""
    copy(S.sent_U[s, q], S.U[s])
    S.sent_E[s, q] = S.Eo[s]
    S.sent_t[s, q] = q * P.period


@hook
def after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb):
    S.budget[s] += fcb


@hook
def pending(md, P, S, s):
    """Nothing pending: the method books every tick into its storage S [J]."""
    return 0.0


@hook
def log_values(md, P, S, s, r, y, ybar):
    copy(y, S.ylog[s])
    copy(ybar, S.ylog[s])
    e = 0.0
    for i in range(r.shape[0]):
        e += 0.5 * S.vin[s, i] * S.vin[s, i] * md.Ts
    return S.C[s] - S.debt[s], S.P_prev[s] + S.C[s] + e, S.Ecred[s], S.Eo[s]


def sent_energy(P, S):
    return np.diff(S.sent_E, axis=1, prepend=0.0)


def results(md, P, S, t):
    """Per tick (``wave.csv``): incoming and outgoing waves v, u [sqrt(W)], the reconstructed
    integral V and its target U [sqrt(J s)]; and the totals."""
    log = {"t": t}
    n = md.x0.shape[1]
    for s in range(2):
        for name, a in (("v", S.lv), ("u", S.lw), ("V", S.lV), ("U", S.lU)):
            for i in range(n):
                log[f"{name}{s + 1}" + ("" if n == 1 else f"_{i}")] = a[s, :, i]
    totals = {"withheld": S.withheld.copy(), "overflow": S.overflow.copy(), "dissipated": S.dissipated.copy(),
              "charged": S.charged.copy(), "debt_final": S.debt.copy(), "debt_max": S.debt_max.copy(),
              "wave_energy_sent": S.Eo.copy(),
              "wave_energy_credited": S.Ecred.copy()}
    return {"table": log, "totals": totals}


DECLARED = (Method(
    "wave", "wave variables with wave integrals and an energy-bounded reconstruction (Niemeyer & Slotine 2004)",
    "wave", results=logged_results(sent_energy, results), table="wave", log="wave.csv",
    specs={
        "wave.b": Spec("float", 5.0, "wave: wave impedance b [N s/m] (default: the scenarios' coupling damping B)",
                       gt=0, hi=1.0e6),
        "wave.C_max": Spec("float", 0.0, "wave: capacity of a side's wave-energy budget, received energy beyond it "
                           "is dissipated [J]; 0: no limit", lo=0, hi=1.0e3),
    }),)
