"""``tdpa`` with ``tdpa.kind = "rkh"`` in haptic mode: Ryu, Kwon & Hannaford's passivity observer
and controller at the device port, around plain set-positions.

Both set-positions are plain, as ``pd``'s in haptic mode: the device's spring-damper (2) pulls
toward the proxy's latest received position, the proxy's integrator (7) toward the device's
latest received position; no energy travels with the packets.  At the device port (side 1, the
servo loop) the PO/PC of ``coupling.rkh``, the one copy of the rule, as on the servo-rate wall
(``sim.wall``): the PO books, per sample, what the force held over the sample just ended put
into everything behind the port (the coupling, the network, the proxy and its VE),
-u(k) . (x^(k+1) - x^(k)) from the readings (``rkh_observe``), and in the same sample the PC adds
the damper -alpha v^ to (2) when that energy plus this sample's f v T would be negative
(``rkh_force``), so E_obs(n) >= 0 at every sample.  The VE side has no controller of its own: the
proxy is (7) with the received position, whatever the network does to it.

Storage of side s (the servo log's S): the coupling's spring 1/2 |x - ybar|_K^2 [J]; E (no
reservoir) 0.  The run's passivity storage is the device's kinetic energy plus what entered the
port (``analysis.metrics.passivity_series``).  Selected by its ``Params`` type at compile time
(``coupling.interface``; ``tdpa.params`` returns it in haptic mode): the other methods' loops
compile nothing of it.  May import: numpy, numba, pspm.core, pspm.coupling.
"""
from collections import namedtuple

import numpy as np

from pspm.core.pspm import spring_energy
from pspm.coupling._util import copy, hook
from pspm.coupling.registry import MethodResults, no_events
from pspm.coupling.rkh import rkh_force, rkh_observe

# per-side float scalars: the PO's energy of the samples done (E_port), what the PC's damper took
# (sum alpha v^2 T, its own estimate)
SC_EPORT, SC_TAKEN = range(2)
N_SC = 2

#: Ts : float -- the device's servo period, the PC's sample [s]; flim : float -- the device's
#: force limit [N] (the observer books the force applied)
Params = namedtuple("Params", ["Ts", "flim"])

#: y, ybar (2, n) [m]: the latest received position and the set-position (equal: plain); sc (2,
#: N_SC) [J]; n_pc (2,): samples the PC acted; sent_x (2, m, n) [m]: the packets; per device tick
#: (N,) the logs: sEo RKH's E_obs(n) (the samples done and this sample's f v T) [J], sEp the
#: samples done only (E_port) [J], sal the PC's damping alpha [N s/m]
State = namedtuple("State", ["y", "ybar", "sc", "n_pc", "sent_x", "sEo", "sEp", "sal"])


def params(cfg, md):
    """``Params`` of a resolved haptic-mode config with ``tdpa.kind = "rkh"``."""
    return Params(Ts=float(md.Ts), flim=float(md.flim[0]))


def make_state(md, P, n_sent, log):
    n = md.x0.shape[1]
    m = n_sent.max() + 1
    N = md.n_ticks if log else 1
    return State(y=md.x0.copy(), ybar=md.x0.copy(), sc=np.zeros((2, N_SC)), n_pc=np.zeros(2, np.int64),
                 sent_x=np.zeros((2, m, n)), sEo=np.zeros(N), sEp=np.zeros(N), sal=np.zeros(N))


@hook
def init(md, P, S, s, r):
    """The first reading: ybar = y = r (the coupling starts relaxed, as pd's)."""
    copy(S.ybar[s], r)
    copy(S.y[s], r)


@hook
def on_packet(md, P, S, s, q, accepted):
    """Nothing travels with a packet but its position (read when accepted)."""
    return None


@hook
def on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
    """The device's tick: the PO books the sample just ended (the force applied over it and the
    readings r_prev -> r), a newer packet sets ybar (plain), then (2) and in the same sample the
    PC's damper if E_obs would go negative."""
    sc = S.sc[s]
    if it > 0:
        rkh_observe(sc, SC_EPORT, tau_app, r_prev, r)
    if got:
        copy(S.y[s], S.sent_x[1 - s, q])
        copy(S.ybar[s], S.y[s])
    ybar = S.ybar[s]
    for i in range(r.shape[0]):
        tau[i] = -md.B[s, i] * vr[i] - md.K[s, i] * (r[i] - ybar[i])      # (2), as side.control
    al = rkh_force(sc, SC_EPORT, tau, vr, P.Ts)
    if al > 0.0:
        S.n_pc[s] += 1
        v2 = 0.0
        for i in range(r.shape[0]):
            v2 += vr[i] * vr[i]
        sc[SC_TAKEN] += al * v2 * P.Ts
    if log:
        eo = sc[SC_EPORT]                   # E_obs(n): the samples done and this one's f v T, f applied
        for i in range(r.shape[0]):
            u = min(max(tau[i], -P.flim), P.flim)
            eo -= u * vr[i] * P.Ts
        S.sEo[it] = eo
        S.sEp[it] = sc[SC_EPORT]
        S.sal[it] = al


@hook
def send(md, P, S, s, q, xpos):
    """Packet q of side s: the position read [m], nothing else."""
    copy(S.sent_x[s, q], xpos)


@hook
def after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb):
    return None


@hook
def pending(md, P, S, s):
    """Nothing pending: the PO books every sample."""
    return 0.0


@hook
def log_values(md, P, S, s, r, y, ybar):
    """y, ybar (n,) [m]; E = 0 (no reservoir), S the coupling's spring [J], nothing credited or sent."""
    copy(y, S.y[s])
    copy(ybar, S.ybar[s])
    return 0.0, spring_energy(r, S.ybar[s], md.K[s]), 0.0, 0.0


@hook
def ve_event(md, P, S, tk, got, q, x, log):
    """The proxy's update t_k: the device's latest received position is its set-position (plain)."""
    if got:
        copy(S.y[1], S.sent_x[0, q])
        copy(S.ybar[1], S.y[1])


@hook
def ve_ybar(md, P, S, out):
    copy(out, S.ybar[1])


@hook
def ve_dissipate(md, P, S, d):
    """The proxy's damping is behind the port: the PO sees what it dissipates, nothing to book."""
    return None


def results(md, P, S, t, log):
    """The ``results`` adapter (``registry.Method``): no events, no energy in the packets, the
    per-tick log of the device port as the wall's (``tdpa.csv``: t, E_obs, E_port, alpha) and its
    totals (E_obs's minimum and final value, the PC's ticks and what its damper took)."""
    return port_results(t, S.sEo, S.sEp, S.sal, float(S.sc[0, SC_TAKEN]), int(S.n_pc[0]), md.K.shape[1],
                        S.sent_x.shape[1])


def port_results(t, eo, ep, al, taken, n_pc, n, m):
    """RKH's ``MethodResults`` at the device port from its logs, for every haptic driver (this
    module's loop, the MuJoCo VE's device chunks, ``sim.mujoco_ve``).

    Parameters
    ----------
    t : ndarray, shape (N,)
        The servo times [s].
    eo, ep, al : ndarray, shape (N,)
        Per tick E_obs(n) (the ticks done and this tick's f v T) [J], E_port (the ticks done) [J]
        and the PC's damping alpha [N s/m].
    taken : float
        What the PC's damper took, sum alpha v^2 T [J].
    n_pc : int
        Ticks the PC acted.
    n, m : int
        Axes; packets per side (the width of ``sent_dE``, all zeros: no energy in the packets).
    """
    deficit = float(max(0.0, -eo.min()))
    acct = np.zeros((2, 4))
    acct[0, 2], acct[0, 3] = deficit, float(max(0.0, -eo[-1]))
    mlog = {"table": {"t": np.asarray(t, float).copy(), "E_obs": eo.copy(), "E_port": ep.copy(),
                      "alpha": al.copy()},
            "totals": {"E_obs_min": [float(eo.min()), 0.0], "E_obs_final": [float(eo[-1]), 0.0],
                       "E_port_min": [float(ep.min()), 0.0],
                       # what the PC's damper took, sum alpha v^2 T (``analysis.compare``'s mechanism energy)
                       "withheld": [float(taken), 0.0],
                       "pc_ticks": [int(n_pc), 0], "debt_max": [deficit, 0.0],
                       "debt_final": [float(acct[0, 3]), 0.0]}}
    return MethodResults([no_events(n), no_events(n)], np.zeros((2, m)), np.zeros((2, 3)), acct, mlog)
