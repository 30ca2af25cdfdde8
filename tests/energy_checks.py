"""Energy checks of a simulated run, computed in numpy from its logs alone (independent of the
compiled engine, and of the shared checker): the project's own test of passivity.

- ``controller_excess(res, s)``: the friction-blind passivity of side s's controller (control (2)
  held over each tick, the force applied as the actuator saturated it, PSPM and its network
  ports), seen from its robot.  G(t) = sum_j tau_j . dx_j + E + 1/2 |x - ybar|_K^2 - (net energy
  in by t) may not grow; windowed: over every [t1, t2], crediting at t1 what the held force
  dissipated since the side's last event less what a clip withheld (``creditable_per_tick``:
  what the side may harvest later).  The exact value is 0 up to
  round-off with exact readings.
- ``closed_loop_excess(res)``: max over windows of V(t2) - V(t1) - W(t1, t2) - (credit at t1),
  V the stored energy (kinetic, springs, reservoirs, energy in flight), W the exact port work.
- ``held_per_interval(res, s)``: what a side may harvest of each event's interval (the held
  force's dissipation less what a clip withheld), recomputed from the servo log (the engine logs
  it as ``Dmin_held``).
"""
import numpy as np

from pspm.analysis import passivity_series


def _K(res, s, key="K"):
    side = ("master", "slave")[s]
    return np.broadcast_to(np.asarray(res.config[side][key], float), (res.config["dof"],))


def applied_force(res, s):
    """The force applied over each tick [N]: the logged command (2) saturated at force_limit."""
    lim = res.config[("master", "slave")[s]]["force_limit"]
    return np.clip(res.servo["tau"][s], -lim, lim)


def held_per_tick(res, s, x=None):
    """h_j = -tau_j . dx_j - [1/2|x_{j+1} - ybar_j|_K^2 - 1/2|x_j - ybar_j|_K^2] per tick j (N-1,)
    [J], from the positions x (default: what the controller read) and the row's ybar."""
    sv = res.servo
    x = sv["xr"][s] if x is None else x
    K, yb, tau = _K(res, s), sv["ybar"][s], applied_force(res, s)
    dx = np.diff(x, axis=0)
    return -(tau[:-1] * dx).sum(axis=1) - 0.5 * (K * ((x[1:] - yb[:-1]) ** 2 - (x[:-1] - yb[:-1]) ** 2)).sum(axis=1)


def creditable_per_tick(res, s, x=None):
    """What a side may harvest of tick j (N-1,) [J]: ``held_per_tick`` less what a clipped
    actuator withheld from the motion, max((tau_j - tau_applied_j) . dx_j, 0): the spring energy
    that left because the clip did not deliver it is gone, not dissipation pending to be harvested
    (netted against a later tick where the clip lets the spring's energy rise, it would make
    energy over the window between them).  = the unsaturated held formula where nothing clips."""
    sv = res.servo
    x = sv["xr"][s] if x is None else x
    dx = np.diff(x, axis=0)
    withheld = ((sv["tau"][s][:-1] - applied_force(res, s)[:-1]) * dx).sum(axis=1)
    return held_per_tick(res, s, x) - np.maximum(withheld, 0.0)


def event_ticks(res, s):
    return np.rint(res.events[s]["t"] * res.config["servo_rate"]).astype(np.int64)


def held_per_interval(res, s):
    """What side s may harvest of each event's interval (previous event's tick to its tick): the
    held force's dissipation less what a clip withheld (``creditable_per_tick``), from the servo
    log [J], shape (events,)."""
    h = np.concatenate([[0.0], np.cumsum(creditable_per_tick(res, s))])     # h up to tick j
    k = event_ticks(res, s)
    return h[k] - h[np.concatenate([[0], k[:-1]])]


def _credit_since_event(res, s, h):
    """Held dissipation since the side's latest event at or before each row, clipped at 0."""
    N = len(res.t)
    H = np.concatenate([[0.0], np.cumsum(h)])[:N]                     # dissipated over ticks < j
    last = np.zeros(N, np.int64)
    k = event_ticks(res, s)
    last[k[k < N]] = k[k < N]
    last = np.maximum.accumulate(last)
    return np.maximum(H - H[last], 0.0)


def _net_in(res, s):
    """Energy the network brought into side s by each row [J]: dEy - dEx - dEd of its events."""
    e = res.events[s]
    net = np.concatenate([[0.0], np.cumsum(e["dEy"] - e["dEx"] - e["dEd"])])
    k = event_ticks(res, s)
    idx = np.searchsorted(k, np.arange(len(res.t)), side="right")
    return net[idx]


def controller_series(res, s):
    """G(t) of side s [J] (see the module docstring) on the true positions."""
    sv = res.servo
    x, K = sv["x"][s], _K(res, s)
    tau = applied_force(res, s)
    deliv = np.concatenate([[0.0], np.cumsum((tau[:-1] * np.diff(x, axis=0)).sum(axis=1))])
    S = sv["E"][s] + 0.5 * (K * (x - sv["ybar"][s]) ** 2).sum(axis=1)
    return deliv + S - _net_in(res, s)


def controller_excess(res, s, *, windowed=True):
    """max_t of G(t) - G(0) (cumulative) or G(t2) - min_{t1<=t2} (G(t1) + credit(t1)) [J]."""
    G = controller_series(res, s)
    if not windowed:
        return float(np.max(G - G[0]))
    floor = G + _credit_since_event(res, s, creditable_per_tick(res, s, res.servo["x"][s]))
    return float(np.max(G - np.minimum.accumulate(floor)))


def closed_loop_excess(res, *, windowed=True):
    """Passivity of the closed loop with the exact port work and the energy in flight [J]:
    max V(t) - V(0) - W(t), or over every window with the held dissipation pending at t1."""
    V, W = passivity_series(res)
    if not windowed:
        return float(np.max(V - V[0] - W))
    sides = (0,) if res.ve is not None else (0, 1)
    credit = sum(_credit_since_event(res, s, creditable_per_tick(res, s, res.servo["x"][s])) for s in sides)
    if res.ve is not None:      # the VE's exact dissipation since its last event (at most 1 step)
        credit = credit + _ve_pending(res)
    G = V - W
    return float(np.max(G - np.minimum.accumulate(G + credit)))


def _ve_pending(res):
    """Haptic mode: sum of B2 vhat^2 T over the VE steps done since the proxy's last event."""
    ve, cfg = res.ve, res.config
    B2 = _K(res, 1, "B")
    vh = 0.5 * (ve["v"] + ve["v_next"])
    D = np.concatenate([[0.0], np.cumsum((B2 * vh * vh).sum(axis=1) * ve["T"])])
    eps = 0.25 / cfg["servo_rate"]
    done = np.searchsorted(ve["t"], res.t + eps, side="right")        # steps started by t (V2 held)
    te = res.events[1]["t"]
    kl = np.searchsorted(ve["t"], te + eps, side="right")             # event k sits at step kl - 1
    last = np.searchsorted(te, res.t + eps, side="right") - 1
    base = np.where(last >= 0, D[np.maximum(kl[np.maximum(last, 0)] - 1, 0)] if len(te) else 0.0, 0.0)
    return np.maximum(D[np.maximum(done - 1, 0)] - base, 0.0)


def tolerance(res):
    """Round-off allowance of these checks [J]: 1e-8 of the energies the balance sums and
    cancels (the largest stored energy, the largest port work, the charges paid), at least
    1e-12.  Eight orders of magnitude below the shared checker's exact tolerance (1e-4)."""
    V, W = passivity_series(res)
    paid = float(np.abs(res.accounting[:, 1]).sum()) if res.accounting is not None else 0.0
    return 1e-12 + 1e-8 * (float(np.max(np.abs(V))) + float(np.max(np.abs(W))) + paid)


def reading_allowance(res):
    """What reading errors within one encoder count can show at a single row, not booked yet
    [J]: for each side, eps . (|tau_n - tau_{n-1}| + |tau_n + K (xr_n - ybar_n)|) + 1/2 eps' K eps at
    the worst row (summation by parts of sum_j tau_j . (e_{j+1} - e_j): the latest change of
    force, and the force beyond the spring's at the row, -B vr_n when unsaturated; everything
    before them is booked by the reading-error bound), summed over the sides."""
    out = 0.0
    for s, side in enumerate(("master", "slave")):
        if res.ve is not None and s == 1:
            continue
        eps = np.broadcast_to(np.asarray(res.config[side]["encoder"], float), (res.config["dof"],))
        if not np.any(eps > 0):
            continue
        K, sv = _K(res, s), res.servo
        tau = applied_force(res, s)
        dtau = np.abs(np.diff(tau, axis=0, prepend=tau[:1]))
        c = np.abs(tau + K * (sv["xr"][s] - sv["ybar"][s]))
        out += float(((dtau + c) * eps).sum(axis=1).max()) + 0.5 * float((K * eps * eps).sum())
    return out


# -- every coupling method (pspm compare): the storages S1, S2 and the network ledger Nin, Nout ----------
def method_of(res):
    return res.method if res.method is not None else ("pspm" if res.config["pspm"]["enabled"] else "pd")


def delivered(res, s):
    """sum_j tau_j . dx_j up to each row [J]: work of the force applied (saturated) on robot s,
    on the true positions."""
    x, tau = res.servo["x"][s], applied_force(res, s)
    return np.concatenate([[0.0], np.cumsum((tau[:-1] * np.diff(x, axis=0)).sum(axis=1))])


def storage_series(res, s):
    """G_s(t) = sum_j tau_j . dx_j + S_s(t) - (Nin_s(t) - Nout_s(t)) [J]: the controller of side s
    seen from its robot and its network port (it may not grow: passive)."""
    sv = res.servo
    return delivered(res, s) + sv["S"][s] - (sv["Nin"][s] - sv["Nout"][s])


def storage_excess(res, s, *, windowed=True):
    """max_t G_s(t) - G_s(0), or over every window [t1, t2] (the methods that book every tick)."""
    G = storage_series(res, s)
    if not windowed:
        return float(np.max(G - G[0]))
    return float(np.max(G - np.minimum.accumulate(G)))


def lost_energy(res):
    """Energy of the packets the channel lost, by each row [J] (per-packet methods only: pspm,
    pd, tank; TDPA and wave send cumulative numbers that the next packet carries)."""
    if method_of(res) not in ("pspm", "pd", "tank"):
        return np.zeros(len(res.t))
    pk = res.packets
    lost = pk["arrivals"] <= 0
    tl, el = pk["t_send"][lost], pk["dE"][lost]
    o = np.argsort(tl)
    cum = np.concatenate([[0.0], np.cumsum(el[o])])
    return cum[np.searchsorted(tl[o], res.t + 0.25 / res.config["servo_rate"], side="right")]


def method_closed_loop_excess(res, *, windowed=False):
    """max over t (or windows) of V(t) - V(0) - W(t), V = kinetic + S1 + S2 + the energy in flight
    (handed to the network, not credited, not lost) [J]."""
    sv = res.servo
    F = (sv["Nout"] - sv["Nin"]).sum(axis=0) - lost_energy(res)
    V = sv["ke"].sum(axis=0) + sv["S"].sum(axis=0) + F
    G = V - sv["W"].sum(axis=0)
    if not windowed:
        return float(np.max(G - G[0]))
    return float(np.max(G - np.minimum.accumulate(G)))


def credited_beyond_sent(res):
    """max over rows and sides of Nin_s(t) - (what the other side's packets that arrived by t
    carried) [J] (<= 0: never credited energy the peer did not send).  Cumulative schemes (TDPA,
    wave) carry a running total: a packet makes available all the energy up to its own."""
    pk, cumulative = res.packets, method_of(res) in ("tdpa", "wave")
    worst = -np.inf
    for s in range(2):
        mine = pk["side"] == (2 - s)                        # packets sent by the other side
        ta, dE = pk["t_arrival"][mine], pk["dE"][mine]
        arrived = np.isfinite(ta)
        if cumulative:
            carried = np.cumsum(dE)                         # the running total each packet carries
            o = np.argsort(ta[arrived])
            avail_t, avail = ta[arrived][o], np.maximum.accumulate(carried[arrived][o])
        else:
            o = np.argsort(ta[arrived])
            avail_t, avail = ta[arrived][o], np.cumsum(dE[arrived][o])
        idx = np.searchsorted(avail_t, res.t + 1e-9, side="right")
        have = np.where(idx > 0, avail[np.maximum(idx - 1, 0)] if len(avail) else 0.0, 0.0)
        worst = max(worst, float(np.max(res.servo["Nin"][s] - have)))
    return worst


def method_tolerance(res):
    """Round-off allowance [J]: as ``tolerance`` for PSPM, 1e-8 of the energies the balances sum
    and cancel (the largest stored energy and the largest port work), at least 1e-12.  The port
    work counts: the plant's own balance (shared by every method) has a round-off of ~1e-9 of it
    when a robot ends far from where it started (a robot launched out of a stiff wall at 8 m/s
    flies 15 m: its velocity comes from differences of positions that large)."""
    sv = res.servo
    V = sv["ke"].sum(axis=0) + np.abs(sv["S"]).sum(axis=0) + np.abs(sv["Nout"]).sum(axis=0)
    W = np.abs(sv["W"]).sum(axis=0)
    return 1e-12 + 1e-8 * (float(np.max(V)) + float(np.max(W)))
