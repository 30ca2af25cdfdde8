"""``tank``: the two-layer approach, transparency and passivity (Franken, Stramigioli, Misra,
Secchi & Macchelli 2011, "Bilateral telemanipulation with time delays: a two-layer approach
combining passivity and transparency", IEEE T-RO 27(4)).

- Transparency layer: the desired force is the spring-damper (2) on the received position,
  tau_d = -B xdot - K (x - y), y the newest position accepted (a PD on the received positions).
- Passivity layer: every joule the coupling exchanges with its robot goes through an energy tank
  H >= 0.  The force is held over a tick (zero-order hold), so the energy exchanged over the
  last tick is known exactly from the positions read and the force applied,
  dH = -tau_{k-1} . (x_k - x_{k-1}) (Franken et al.'s discrete tank update; the sampled-data
  lesson: no continuous-time estimate).  Before a tick the layer predicts what tau_d would take
  from the tank, tau_d . xdot Ts, and scales the force down by lam in [0, 1] so that the tank
  keeps at least ``tank.H_min`` J after it (the margin for the prediction's error; what it still
  misses is booked as a debt, paid first).  Energy above ``tank.H_max`` is dissipated (no large
  store that a failure could release).
- Energy exchange: with every packet a side sends ``tank.share`` of its energy above
  ``tank.H_d``, taken out of its tank; the receiver adds the energy of every distinct packet
  exactly once, so it never credits more than was sent (a lost packet's energy is lost).

Storage of side s: S = H [J] (the transparency layer's spring is a force law, not a store:
every joule it exchanges passes through the tank).
"""
from collections import namedtuple

import numpy as np

from pspm.coupling._util import copy, hook, part, rare
from pspm.coupling.registry import Method, logged_results
from pspm.schema import ConfigError, Spec

#: H0, H_max, H_min, H_d : (2,) [J]; share : fraction of the energy above H_d sent per packet
Params = namedtuple("Params", ["H0", "H_max", "H_min", "H_d", "share"])

State = namedtuple("State", [
    "y", "H", "debt", "debt_max", "lam", "withheld", "overflow", "n_in", "n_out", "budget", "llam", "sent_x",
    "sent_dH"])


def params(cfg, md):
    t = cfg["tank"]
    full = lambda v: np.full(2, float(v))
    return Params(H0=np.array([min(cfg[s]["E0"], t["H_max"]) for s in ("master", "slave")], float),
                  H_max=full(t["H_max"]), H_min=full(t["H_min"]), H_d=full(t["H_d"]), share=float(t["share"]))


def make_state(md, P, n_sent, log):
    n = md.x0.shape[1]
    m = n_sent.max() + 1
    N = md.n_ticks if log else 1
    z = np.zeros(2)
    return State(y=md.x0.copy(), H=P.H0.copy(), debt=z.copy(), debt_max=z.copy(), lam=np.ones(2), withheld=z.copy(),
                 overflow=z.copy(), n_in=z.copy(), n_out=z.copy(), budget=z.copy(), llam=np.ones((2, N)),
                 sent_x=np.zeros((2, m, n)), sent_dH=np.zeros((2, m)))


@part
def _add(P, S, s, e):
    """The tank of side s gains (e > 0) or gives (e < 0) e [J]: a gain pays a debt first, a
    loss the tank cannot cover is a debt; above H_max the energy is dissipated."""
    if e >= 0.0:
        pay = min(e, S.debt[s])
        S.debt[s] -= pay
        S.H[s] += e - pay
        if S.H[s] > P.H_max[s]:
            S.overflow[s] += S.H[s] - P.H_max[s]
            S.H[s] = P.H_max[s]
    else:
        S.H[s] += e
        if S.H[s] < 0.0:
            S.debt[s] -= S.H[s]
            S.H[s] = 0.0
            if S.debt[s] > S.debt_max[s]:
                S.debt_max[s] = S.debt[s]


@rare
def init(md, P, S, s, r):
    copy(S.y[s], r)


@hook
def on_packet(md, P, S, s, q, accepted):
    """Every distinct packet: its tank energy, exactly once; a newer one: its position."""
    e = S.sent_dH[1 - s, q]
    S.n_in[s] += e
    _add(P, S, s, e)
    if accepted:
        copy(S.y[s], S.sent_x[1 - s, q])


@hook
def on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
    """Book the last tick's exchange with the robot; the transparency layer's force, scaled by
    the passivity layer."""
    n = r.shape[0]
    if it > 0:
        dH = -S.budget[s]
        S.budget[s] = 0.0
        for i in range(n):
            dH -= tau_app[i] * (r[i] - r_prev[i])
        _add(P, S, s, dH)
    p = 0.0
    for i in range(n):
        tau[i] = -md.B[s, i] * vr[i] - md.K[s, i] * (r[i] - S.y[s, i])       # transparency layer
        p += tau[i] * vr[i] * md.Ts                                          # predicted outflow
    lam = 1.0
    if p > 0.0 and S.H[s] - p < P.H_min[s]:
        lam = (S.H[s] - P.H_min[s]) / p if S.H[s] > P.H_min[s] else 0.0
        S.withheld[s] += (1.0 - lam) * p
        for i in range(n):
            tau[i] *= lam
    S.lam[s] = lam
    if log:
        S.llam[s, it] = lam


@hook
def packet_energy(md, P, S, s, q):
    """The tank energy packet q of side s carries [J] (lost with it if no copy arrives)."""
    return S.sent_dH[s, q]


@hook
def send(md, P, S, s, q, xpos):
    """Packet q: the position read and a share of the tank above H_d [J]."""
    copy(S.sent_x[s, q], xpos)
    e = 0.0
    if S.H[s] > P.H_d[s]:
        e = P.share * (S.H[s] - P.H_d[s])
        S.H[s] -= e
    S.sent_dH[s, q] = e
    S.n_out[s] += e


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
    copy(ybar, S.y[s])
    return S.H[s] - S.debt[s], S.H[s], S.n_in[s], S.n_out[s]


def sent_energy(P, S):
    return S.sent_dH.copy()


def results(md, P, S, t):
    """Per tick (``tank.csv``): the passivity layer's force scale lam of each side; the totals."""
    log = {"t": t, "lam1": S.llam[0], "lam2": S.llam[1]}
    totals = {"withheld": S.withheld.copy(), "overflow": S.overflow.copy(), "debt_final": S.debt.copy(),
              "debt_max": S.debt_max.copy(), "sent": S.n_out.copy(), "received": S.n_in.copy()}
    return {"table": log, "totals": totals}


def check(cfg):
    """The checks across the ``tank.*`` keys of a resolved config."""
    t = cfg["tank"]
    if t["H_min"] >= t["H_max"]:
        raise ConfigError(f"tank.H_min: must be < tank.H_max ({t['H_max']:g} J), got {t['H_min']:g}")
    if t["H_d"] > t["H_max"]:
        raise ConfigError(f"tank.H_d: must be <= tank.H_max ({t['H_max']:g} J), got {t['H_d']:g}")


DECLARED = (Method(
    "tank", "two-layer approach: PD transparency layer, energy tanks exchanging energy (Franken, Stramigioli et "
    "al. 2011)", "tank", results=logged_results(sent_energy, results), table="tank", log="tank.csv", check=check,
    specs={
        "tank.H_max": Spec("float", 0.03, "tank: tank capacity, energy above it is dissipated [J]", gt=0, hi=1.0e3),
        "tank.H_min": Spec("float", 1.0e-3, "tank: level the passivity layer keeps after a tick's predicted "
                           "outflow [J]", lo=0, hi=1.0e3),
        "tank.H_d": Spec("float", 0.015, "tank: level above which a side shares its tank [J]", lo=0, hi=1.0e3),
        "tank.share": Spec("float", 0.1, "tank: fraction of the energy above tank.H_d sent with each packet",
                           gt=0, hi=1),
    }),)
