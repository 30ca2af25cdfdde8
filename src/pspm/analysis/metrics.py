"""Metrics of a simulated teleoperation run (all in SI units)."""
import numpy as np


def _quad(d, K):
    return 0.5 * (K * d * d).sum(axis=-1)


def _K(cfg, side, n):
    if cfg["mode"] == "wall" and side == "master":      # the device's set-position is the wall's
        return np.broadcast_to(np.asarray(cfg["wall"]["K"], float), (n,))
    return np.broadcast_to(np.asarray(cfg[side]["K"], float), (n,))


def energy_in_flight(res, t=None):
    """Energy in the channel F(t) [J] at times t (default: the servo ticks): sent with packets
    or queued to be sent (dE_x of the events), not yet credited by the other side (dE_y), less
    what lost packets carried (at their send time).  Stored energy: part of V.
    """
    t = res.t if t is None else t
    ev, pk = res.events, res.packets
    tt = [ev[0]["t"], ev[1]["t"]]
    ff = [ev[0]["dEx"] - ev[0]["dEy"], ev[1]["dEx"] - ev[1]["dEy"]]
    if pk is not None:
        lost = pk["arrivals"] <= 0
        tt.append(pk["t_send"][lost])
        ff.append(-pk["dE"][lost])
    tt, ff = np.concatenate(tt), np.concatenate(ff)
    o = np.argsort(tt, kind="stable")
    cum = np.concatenate([[0.0], np.cumsum(ff[o])])
    eps = 0.25 / res.config["servo_rate"]         # an event and the servo row of its tick
    return cum[np.searchsorted(tt[o], t + eps, side="right")]


def port_work(res, s):
    """Side s's cumulative port work [J] per servo row: the plants' exact ``W``, or without it (a
    real device) the trapezoid of the sampled f.v."""
    sv = res.servo
    if "W" in sv:
        return sv["W"][s]
    P = (sv["f"][s] * sv["v"][s]).sum(axis=1)
    return np.concatenate([[0.0], np.cumsum(0.5 * (P[1:] + P[:-1]) * np.diff(res.t))])


def rkh_wall(res):
    """True for a wall run of RKH's PO/PC (mode wall, ``tdpa``, ``coupling.rkh``)."""
    return res.config["mode"] == "wall" and res.method == "tdpa"


def rkh_haptic(res):
    """True for a haptic run of RKH's PO/PC at the device port (mode haptic, ``tdpa``,
    ``coupling.rkh_haptic``)."""
    return res.config["mode"] == "haptic" and res.method == "tdpa"


def port_energy(res):
    """The energy that entered everything behind the device's actuator (side 1's coupling, the
    network, the other side), per servo row [J] (0 at t = 0): -sum over the ticks done of u . dx,
    u the force applied (the command clipped at ``master.force_limit``), dx the device's true
    motion over the tick: RKH's E_port of the true motion (its observer books the readings'; the
    same without an encoder).  Any method's; with RKH's PC it is the plain coupling's share plus
    what the PC's damper took (``pc_bank``).  Below 0: the port gave out more than it took."""
    sv, cfg = res.servo, res.config
    lim = float(cfg["master"]["force_limit"])
    u = np.clip(sv["tau"][0], -lim, lim)
    w = -(u[:-1] * np.diff(sv["x"][0], axis=0)).sum(axis=1)
    return np.concatenate([[0.0], np.cumsum(w)])


def prediction_error(res):
    """RKH in haptic mode: the most its observer's f v T of one sample missed of what the held force
    then exchanged [J], max over the ticks of |u . (dx - v^ T)| (u the force applied, dx the
    device's true motion over the tick, v^ its velocity estimate): O(|u| a T^2).  The port's
    energy of the samples done is E_obs of the sample before less that miss (``port_energy``:
    E_port(n + 1) = E_obs(n) - u(n) . (dx(n) - v^(n) T)), so with E_obs >= 0 it is >= -this at
    every row, and the next sample's PC takes it back.  0 for a run without ticks."""
    sv, cfg = res.servo, res.config
    lim = float(cfg["master"]["force_limit"])
    u = np.clip(sv["tau"][0], -lim, lim)[:-1]
    miss = np.diff(sv["x"][0], axis=0) - sv["vr"][0][:-1] / float(cfg["servo_rate"])
    return float(np.abs((u * miss).sum(axis=1)).max(initial=0.0))


def pc_bank(res):
    """Mode wall or haptic with RKH's PO/PC: the energy its controller's damper has taken so far, per servo
    row [J] (0 at t = 0): -sum over the ticks done of (u - u_plain) . dx, u the force applied,
    u_plain the plain wall's force alone (the command less the PC's -alpha v^, clipped as the
    actuator clips), dx the device's true motion over the tick.

    Part of the wall's storage for rkh (``passivity_series``).  The PC's damper -alpha v^ with a
    backward-difference v^ is not dissipative tick by tick: at a reversal of the motion it pushes
    along it (a single tick of 32 nJ on ``haptic-wall`` at K = 1414 N/m, Colgate's |B| term with
    B = alpha ~ 65 N s/m), giving back part of what it took the tick before.  Over the run it
    only takes (the bank stays >= 0: E_obs >= 0 holds it), so with the bank stored the rkh wall is
    exactly pd's energy balance on rkh's trajectory (passive where Colgate's bound holds) and
    what the PC does shows only as the bank going below 0 (``windowed_passivity``)."""
    sv, cfg = res.servo, res.config
    lim = float(cfg["master"]["force_limit"])
    tau = sv["tau"][0]
    al = res.method_log["table"]["alpha"]
    u = np.clip(tau, -lim, lim)
    u_plain = np.clip(tau + al[:, None] * sv["vr"][0], -lim, lim)
    w = -((u - u_plain)[:-1] * np.diff(sv["x"][0], axis=0)).sum(axis=1)
    return np.concatenate([[0.0], np.cumsum(w)])


def passivity_series(res):
    """Stored energy V(t) [J] and port work W(t) [J] on the servo samples.

    V = sum over both sides of kinetic + coupling-spring 1/2|x - ybar|_K^2 + reservoir E, plus
    the energy in flight F (``energy_in_flight``), and W = int sum_s f_s.v_s dt, the exact port
    work of the plants' integrator (servo ``W``).  The closed loop is passive iff
    V(t) - V(0) <= W(t) for all t.  Haptic mode, the hybrid form (8): the proxy's energy is taken
    at its update times t_k (after the event of step k) and held, and its port work is the sum
    over the steps done of f_k vhat_k T_k.
    """
    sv, cfg = res.servo, res.config
    n = cfg["dof"]
    if rkh_haptic(res):
        # RKH's storage: the device's kinetic energy and what entered its port (the plain coupling's
        # share and the PC's bank, ``pc_bank``), which holds the coupling, network and VE behind it
        # whatever they do with it; the VE's own work is behind the port too
        return sv["ke"][0] + port_energy(res), port_work(res, 0)
    V = energy_in_flight(res)
    if rkh_wall(res):       # the PC's damper: what it took is stored, for it may give some back (``pc_bank``)
        V = V + pc_bank(res)
    W = np.zeros(len(res.t))
    sides = (0,) if res.ve is not None else (0, 1)
    for s in sides:
        side = ("master", "slave")[s]
        V += sv["ke"][s] + _quad(sv["x"][s] - sv["ybar"][s], _K(cfg, side, n)) + sv["E"][s]
        W += port_work(res, s)
    if res.ve is not None:
        ve = res.ve
        M2 = np.broadcast_to(np.asarray(cfg["slave"]["mass"], float), (n,))
        V2 = 0.5 * (M2 * ve["v"] ** 2).sum(axis=1) + _quad(ve["x"] - ve["ybar"], _K(cfg, "slave", n)) + ve["E"]
        vh = 0.5 * (ve["v"] + ve["v_next"])
        W2 = np.concatenate([[0.0], np.cumsum((ve["f"] * vh).sum(axis=1) * ve["T"])])
        if "E_w" in ve:   # a MuJoCo VE: the whole world's energy is stored, and the world has no other port
            V2 = ve["E_w"] + _quad(ve["x"] - ve["ybar"], _K(cfg, "slave", n)) + ve["E"]
            W2 = np.zeros(len(W2))
        # the step in progress at each row, as the energy in flight counts events (an event and
        # the servo row of its tick: within a quarter servo period)
        eps = 0.25 / cfg["servo_rate"]
        k = np.maximum(np.searchsorted(ve["t"], res.t + eps, side="right") - 1, 0)
        V = V + V2[k]
        W = W + W2[k]
    return V, W


#: what the windowed margin's storage holds (summary.json ``windowed_storage``)
WINDOWED_STORAGE = ("V = per side kinetic + 1/2|x - ybar|_K^2 + reservoir E (haptic mode: the proxy's at its update "
                    "times, (8)), plus the energy in flight (sent, not yet credited, not lost); credited at the "
                    "window's start: the held dissipation each side booked since its last event (the VE: its steps' "
                    "exact dissipation), harvested at the next; an unpaid debt is not stored (it shows as excess)")
#: the same for RKH's PO/PC in haptic mode (``tdpa.kind = "rkh"``)
WINDOWED_STORAGE_RKH = ("V = the device's kinetic energy + what entered its port, -sum u . dx (the coupling, network "
                        "and VE behind it, the PC's bank among it); W the hand's work on the device; that energy "
                        "below 0 is energy made since t = 0")


def pending_credit(res, s):
    """The held dissipation side ``s`` booked since its last event, per servo row [J] >= 0: what
    its next event may harvest (``core.side.book_tick``), stored outside V until then.

    Per tick j, from the readings (``xr``), the row's ybar and the force applied (the command
    clipped at ``force_limit``): h_j = -tau_j . dx_j - d(1/2|x - ybar|_K^2) less what the clip
    withheld from the motion, max((tau_j - tau_applied_j) . dx_j, 0), and with an encoder the
    reading-error bound of the change of force at tick j (``core.sampled``)."""
    cfg, sv = res.config, res.servo
    side = ("master", "slave")[s]
    n = cfg["dof"]
    K = _K(cfg, side, n)
    if sv.get("tau") is None or rkh_wall(res) or rkh_haptic(res):      # rkh harvests nothing (no events)
        return np.zeros(len(res.t))
    x = sv["xr"][s] if sv.get("xr") is not None else sv["x"][s]
    yb = sv["ybar"][s]
    lim = float(cfg[side]["force_limit"])
    tau = sv["tau"][s]
    tap = np.clip(tau, -lim, lim)
    dx = np.diff(x, axis=0)
    h = -(tap[:-1] * dx).sum(axis=1) - _quad(x[1:] - yb[:-1], K) + _quad(x[:-1] - yb[:-1], K)
    h -= np.maximum(((tau[:-1] - tap[:-1]) * dx).sum(axis=1), 0.0)
    enc = np.broadcast_to(np.asarray(cfg[side]["encoder"], float), (n,))
    if np.any(enc > 0):     # the reading-error bound of each change of force (``sampled.force_change_bound``)
        h[1:] -= (enc * np.abs(np.diff(tap[:-1], axis=0))).sum(axis=1)
    bt = np.broadcast_to(np.asarray(cfg[side].get("friction_trusted", 0.0), float), (n,))
    if cfg["pspm"]["enabled"] and res.method in (None, "pspm") and np.any(bt > 0):   # mode wall: the trusted damping (``core.side.book_trusted``)
        d = np.maximum(np.abs(dx) - 2.0 * enc, 0.0)
        h += (bt * d * d).sum(axis=1) * cfg["servo_rate"]
    N = len(res.t)
    H = np.concatenate([[0.0], np.cumsum(h)])[:N]                   # booked over ticks < j
    eps = 0.25 / cfg["servo_rate"]                 # an event and the servo row of its tick
    k = np.searchsorted(res.t, np.asarray(res.events[s]["t"]) + eps, side="right") - 1
    k = k[(k >= 0) & (k < N)]
    last = np.zeros(N, np.int64)
    last[k] = k
    last = np.maximum.accumulate(last)
    return np.maximum(H - H[last], 0.0)


def ve_pending(res):
    """Haptic mode: the dissipation of the VE steps done since the proxy's last event, per servo
    row [J] (what its next event harvests; the proxy's storage, taken at the step boundaries, has
    already lost it): B2 vhat^2 T a step for the integrator (7), the coupling's exact held
    dissipation ``Dh`` for a MuJoCo world."""
    ve, cfg = res.ve, res.config
    n = cfg["dof"]
    if "Dh" in ve:
        d = np.asarray(ve["Dh"], float)
    else:
        B2 = np.broadcast_to(np.asarray(cfg["slave"]["B"], float), (n,))
        vh = 0.5 * (ve["v"] + ve["v_next"])
        d = (B2 * vh * vh).sum(axis=1) * ve["T"]
    D = np.concatenate([[0.0], np.cumsum(d)])
    eps = 0.25 / cfg["servo_rate"]
    k = np.maximum(np.searchsorted(ve["t"], res.t + eps, side="right") - 1, 0)     # the step in progress
    te = np.asarray(res.events[1]["t"])
    last = np.searchsorted(te, res.t + eps, side="right") - 1
    kl = np.maximum(np.searchsorted(ve["t"], te + eps, side="right") - 1, 0)        # an event's step
    base = np.where(last >= 0, D[kl[np.maximum(last, 0)]] if len(te) else 0.0, 0.0)
    return np.maximum(D[k] - base, 0.0)


def windowed_excess(G, credit):
    """The largest G(t2) - G(t1) - credit(t1) over t1 <= t2, in one pass (a running minimum) [J],
    and the rows (i1, i2) where it is reached.  G = V - W (stored less supplied); >= 0 always
    (t1 = t2 = 0)."""
    floor = np.minimum.accumulate(G + credit)
    ex = G - floor
    i2 = int(np.argmax(ex))
    i1 = int(np.argmin((G + credit)[:i2 + 1]))
    return float(ex[i2]), i1, i2


def side_series(res, s):
    """Side s alone, the network as an energy port: V_s - W_s - (dEy - dEx - dEd by t) [J] per
    servo row (V_s = kinetic + 1/2|x - ybar|_K^2 + E, W_s its robot's exact port work)."""
    cfg, sv = res.config, res.servo
    n = cfg["dof"]
    V = sv["ke"][s] + _quad(sv["x"][s] - sv["ybar"][s], _K(cfg, ("master", "slave")[s], n)) + sv["E"][s]
    e = res.events[s]
    net = np.concatenate([[0.0], np.cumsum(e["dEy"] - e["dEx"] - e["dEd"])])
    eps = 0.25 / cfg["servo_rate"]
    idx = np.searchsorted(np.asarray(e["t"]), res.t + eps, side="right")
    return V - port_work(res, s) - net[idx]


def reading_error(res):
    """What reading errors within one encoder count can show at a single servo row, not booked
    yet [J] (0 with exact readings): per side eps . (|tau_n - tau_{n-1}| + |tau_n + K (xr_n -
    ybar_n)|) + 1/2 eps' K eps at the worst row (summation by parts of the booked work's error:
    the latest change of force and the force beyond the spring's; everything before them the
    reading-error bound of ``core.sampled`` books), twice (a window has two ends), summed."""
    cfg, sv = res.config, res.servo
    n, out = cfg["dof"], 0.0
    if sv.get("tau") is None or sv.get("xr") is None:
        return 0.0
    for s in ((0,) if res.ve is not None else (0, 1)):
        side = ("master", "slave")[s]
        enc = np.broadcast_to(np.asarray(cfg[side]["encoder"], float), (n,))
        if not np.any(enc > 0):
            continue
        K, lim = _K(cfg, side, n), float(cfg[side]["force_limit"])
        tap = np.clip(sv["tau"][s], -lim, lim)
        dtau = np.abs(np.diff(tap, axis=0, prepend=tap[:1]))
        c = np.abs(tap + K * (sv["xr"][s] - sv["ybar"][s]))
        out += 2.0 * (float(((dtau + c) * enc).sum(axis=1).max()) + 0.5 * float((K * enc * enc).sum()))
    return out


def round_off(res, V, W):
    """What a margin may show below 0 on a passive run [J]: 1e-9 of the largest stored energy,
    port work and charge paid that the balance sums and cancels, at least 1e-12 J, plus with an
    encoder what a reading error can show (``reading_error``)."""
    paid = float(np.abs(res.accounting[:, 1]).sum()) if res.accounting is not None else 0.0
    return 1e-12 + 1e-9 * (float(np.max(np.abs(V))) + float(np.max(np.abs(W))) + paid) + reading_error(res)


def velocity_memory(res):
    """Mode wall with the backward-difference velocity: what the wall's damper may still take
    from before a window, per servo row [J]: 1/2 |B_w| T vr^2 at a row in contact, else 0.

    The damper's sample over tick k is (B_w / T) dx_(k-1) dx_k with dx = the readings' steps, and
    (B_w / T) dx_(k-1) dx_k >= -(|B_w| / 2T) (dx_(k-1)^2 + dx_k^2): Colgate & Schenkel's b > K T / 2
    + |B_w| covers every tick's half in the window, and the half of the tick before it, 1/2 |B_w|
    T vr(t1)^2 (the estimate's memory), is credited at the window's start like a side's pending
    harvest.  0 with any other estimate (exact: no memory)."""
    cfg = res.config
    N = len(res.t)
    if cfg["master"].get("velocity") != "backward" or float(cfg["wall"]["B"]) == 0.0:
        return np.zeros(N)
    w = cfg["wall"]
    vr = res.servo["vr"][0][:, 0]
    contact = float(w["side"]) * (res.servo["xr"][0][:, 0] - float(w["x"])) > 0
    return np.where(contact, 0.5 * abs(float(w["B"])) / float(cfg["servo_rate"]) * vr * vr, 0.0)


def windowed_passivity(res, V=None, W=None):
    """Passivity over every window [t1, t2]: the pair's and each side's margin [J] (minus the
    largest energy made over a window, ``windowed_excess``; 0 up to round-off: passive), the
    worst window [s] and the round-off allowance [J].  See ``WINDOWED_STORAGE``."""
    if V is None:
        V, W = passivity_series(res)
    sides = (0,) if res.ve is not None else (0, 1)
    credit = {s: pending_credit(res, s) for s in sides}
    if res.config["mode"] == "wall":
        credit[0] = credit[0] + velocity_memory(res)
    rkh_h = rkh_haptic(res)
    pair = sum(credit.values()) + (ve_pending(res) if res.ve is not None and not rkh_h else 0.0)
    ex, i1, i2 = windowed_excess(V - W, pair)
    if rkh_wall(res) or rkh_h:
        # a storage below 0 is energy made since t = 0: the wall's bank (the PC gave back more than
        # it took), the haptic port's energy (it gave out more than it took: E_obs < 0 in truth)
        low = pc_bank(res) if rkh_wall(res) else port_energy(res)
        j = int(np.argmin(low))
        if -low[j] > ex:
            ex, i1, i2 = float(-low[j]), 0, j
    out = {"passivity_margin_windowed": -ex, "passivity_window": [float(res.t[i1]), float(res.t[i2])],
           "passivity_tolerance": round_off(res, V, W)}
    if rkh_h:               # the device side is the whole loop: its storage holds what entered its port
        # RKH's one-sample f v T (``prediction_error``): reported, and named among a verdict's
        # reasons, never in the tolerance (a window in which the port gave out energy is not passive)
        out["rkh_prediction_error"] = prediction_error(res)
        out["passivity_margin_windowed1"] = -ex
        out["passivity_window1"] = out["passivity_window"]
        return out
    for s in sides:
        exs, j1, j2 = windowed_excess(side_series(res, s), credit[s])
        out[f"passivity_margin_windowed{s + 1}"] = -exs
        out[f"passivity_window{s + 1}"] = [float(res.t[j1]), float(res.t[j2])]
    return out


def not_passive_reasons(m, cfg):
    """What pspm knows of why a run is not passive (``m`` its metrics): a list of short lines."""
    from pspm.scenarios.conditions import held_violations

    out = [v.message for v in held_violations(cfg)]
    pred = m.get("rkh_prediction_error")
    if pred is not None and m["passivity_margin_windowed"] >= -(m["passivity_tolerance"] + pred):
        out.append(f"RKH's passivity controller acts on the coming sample's predicted f v T: the port gave out up to "
                   f"{pred:.4g} J over one sample (rkh_prediction_error) before the next sample's PC took it back")
    if cfg["mode"] == "wall" and not cfg["pspm"]["enabled"]:
        out.append("PSPM off (pspm.enabled = false: the plain wall, passive only by the device's own damping)")
    elif not cfg["pspm"]["enabled"]:
        out.append("PSPM off (pspm.enabled = false: plain delayed PD coupling, no passivity claimed)")
    elif cfg["pspm"].get("sampling") == "continuous":
        out.append("pspm.sampling = 'continuous': D_min (5) as if the control (2) were continuous, which a "
                   "held control is not")
    gen = m.get("ve_generated_energy") or 0.0
    if gen > m["passivity_tolerance"] and cfg["ve"].get("audit") != "charge":
        out.append(f"the MuJoCo world made {gen:.4g} J (its energy audit; ve.audit = 'charge' books it as the "
                   f"VE's debt, paid like any other)")
    for s in (1, 2):
        if (m.get(f"debt_max{s}") or 0.0) > m["passivity_tolerance"]:
            left = m.get(f"debt_final{s}") or 0.0
            out.append(f"side {s}'s held control gave energy its reservoir and spring could not pay at once: a debt "
                       f"of up to {m[f'debt_max{s}']:.4g} J" + (f", {left:.4g} J unpaid at the end" if left > 0 else
                                                                   ", paid later"))
        if m.get(f"saturated_ticks{s}"):
            out.append(f"side {s}'s actuator saturated on {m[f'saturated_ticks{s}']} ticks")
    if not out:
        out.append("none known to pspm: please report it with this run's summary.json")
    return out


def passivity_verdict(m):
    """One line: PASSIVE over every window, or NOT PASSIVE with the amount, where and why."""
    tol = m["passivity_tolerance"]
    if m["passivity_margin_windowed"] >= -tol:
        return (f"passive over every window (margin {m['passivity_margin_windowed']:.3g} J, round-off "
                f"{tol:.2g} J)")
    t1, t2 = m["passivity_window"]
    return (f"NOT PASSIVE: {-m['passivity_margin_windowed']:.4g} J made over t = {t1:.4g} .. {t2:.4g} s; reason: "
            + "; ".join(m["not_passive_reasons"]))


def _phase_windows(cfg, kind):
    out, t0 = [], 0.0
    for p in cfg["operator"]["phases"]:
        t1 = min(p["until"], cfg["duration"])
        if p["kind"] == kind and t1 > t0:
            out.append((t0, t1))
        t0 = t1
    if t0 < cfg["duration"] and cfg["operator"]["phases"][-1]["kind"] == kind and out:
        out[-1] = (out[-1][0], cfg["duration"])
    return out


def force_reflection(res, *, v_tol=1e-3):
    """Ratio f1/f2 in steady contact (slave on the wall, both nearly still, operator grasping).

    A MuJoCo VE (its contacts are the scene's): on the axis where the still, grasped proxy feels
    the most force.  Returns (ratio, expected -K1/K2 (that axis), number of samples); ratio None
    without contact.
    """
    cfg, sv = res.config, res.servo
    mujoco = cfg.get("ve", {}).get("engine") == "mujoco"
    if not cfg["slave"]["wall"]["enabled"] and not mujoco:
        return None, None, 0
    still = (np.abs(sv["v"][0]).max(axis=1) < v_tol) & (np.abs(sv["v"][1]).max(axis=1) < v_tol)
    grasp = np.zeros(len(res.t), bool)
    t0 = 0.0
    for p in cfg["operator"]["phases"]:
        if p["kind"] != "release":
            grasp |= (res.t >= t0) & (res.t < p["until"])
        t0 = p["until"]
    a = (int(np.argmax(np.abs(sv["f"][1][still & grasp]).sum(axis=0))) if mujoco and (still & grasp).any()
         else 0 if mujoco else cfg["slave"]["wall"]["axis"])
    f1, f2 = sv["f"][0][:, a], sv["f"][1][:, a]
    m = still & grasp & (np.abs(f2) > 0.05)
    K1 = np.broadcast_to(np.asarray(cfg["master"]["K"], float), (cfg["dof"],))[a]
    K2 = np.broadcast_to(np.asarray(cfg["slave"]["K"], float), (cfg["dof"],))[a]
    if m.sum() < 10:
        return None, -K1 / K2, int(m.sum())
    return float(np.mean(f1[m]) / np.mean(f2[m])), float(-K1 / K2), int(m.sum())


def coordination(res, *, tail=2.0):
    """|x1 - x2| [m] at the end of each phase in which the operator lets go, and averaged over its
    last ``tail`` seconds: [(t_start, t_end, err_end, err_mean_tail)]."""
    d = np.linalg.norm(res.servo["x"][0] - res.servo["x"][1], axis=1)
    out = []
    for t0, t1 in _phase_windows(res.config, "release"):
        m = (res.t >= max(t0, t1 - tail)) & (res.t <= t1)
        if m.any():
            i = np.flatnonzero(m)[-1]
            out.append(dict(t_start=t0, t_end=t1, error_end=float(d[i]), error_mean=float(d[m].mean())))
    return out


def ve_audit(ve):
    """The energy audit of a MuJoCo VE (``pspm.sim.mujoco_ve``) from its per-step columns [J].

    ``ve_generated_energy``: sum over the steps of G_k > 0, G_k = E_w(t_k + T_k) - E_w(t_k) - W_k
    (the world's energy change less the coupling's work on it); ``ve_generated_net``: sum of all
    G_k (< 0: the world dissipated more than it made, as MuJoCo measures its energy);
    ``ve_generated_max_step``: the largest G_k; ``ve_audit_charged``: what ``ve.audit = "charge"``
    added to the VE's debt; ``ve_coupling_work``: sum W_k; ``ve_world_energy_change``:
    E_w at the end less at the start.
    """
    G = ve["G"]
    return {"ve_generated_energy": float(G[G > 0].sum()), "ve_generated_net": float(G.sum()),
            "ve_generated_max_step": float(G.max(initial=0.0)), "ve_generated_steps": int((G > 0).sum()),
            "ve_audit_charged": float(ve["audit_charge"].sum()), "ve_coupling_work": float(ve["W"].sum()),
            "ve_world_energy_change": float(ve["E_w_next"][-1] - ve["E_w"][0]) if len(G) else 0.0}


def cfg_mode(res):
    return res.config["mode"]


def wall_metrics(res):
    """Mode wall: how far the device went into the wall [m] (``wall_penetration_max``, the true x),
    how far the set-position ybar went past it [m] (``wall_ybar_past_max``: 0 for the plain wall;
    PSPM's wall giving way), the ticks in contact (the reading beyond the wall), and the final reservoir [J]."""
    w = res.config["wall"]
    s, xw = float(w["side"]), float(w["x"])
    sv = res.servo
    pen = s * (sv["x"][0][:, 0] - xw)
    past = s * (sv["ybar"][0][:, 0] - xw)
    contact = s * (sv["xr"][0][:, 0] - xw) > 0
    return {"wall_penetration_max": float(max(pen.max(), 0.0)), "wall_ybar_past_max": float(max(past.max(), 0.0)),
            "wall_contact_ticks": int(contact.sum()), "E_final1": float(sv["E"][0][-1])}


def compute_metrics(res):
    """All the metrics of a run, as a JSON-ready dict."""
    V, W = passivity_series(res)
    ex = V - V[0] - W
    m = {"passivity_margin": float(np.min(V[0] + W - V)),
         "passivity_excess_max": float(np.max(ex)),
         "stored_energy_max": float(np.max(V)),
         "port_work_final": float(W[-1])}
    if res.ve is not None:
        # (8): int f1.v1 dt + sum f_k vhat_k T_k >= -d^2 with d^2 = V(0): margin min_t W + V(0);
        # it cannot see energy generated while no port takes energy out, the excess can
        m["hybrid_passivity_margin"] = float(np.min(W) + V[0])
        m["hybrid_passivity_excess"] = float(np.max(ex))
        m["ve_steps"] = int(len(res.ve["t"]))
        m["ve_T_mean"] = float(np.mean(res.ve["T"]))
        if "G" in res.ve:
            m.update(ve_audit(res.ve))
    for s in range(2):
        e = res.events[s]
        D = float(np.sum(e["D"]))
        used = e["Dmin_prev"]
        m[f"events{s + 1}"] = int(len(e["t"]))
        m[f"harvest_efficiency{s + 1}"] = float(np.sum(used) / D) if D > 0 else None
        m[f"harvest_efficiency_range{s + 1}"] = float(np.sum(e["Dmin_range"]) / D) if D > 0 else None
        m[f"harvest_efficiency_samples{s + 1}"] = float(np.sum(e["Dmin_samples"]) / D) if D > 0 else None
        m[f"damping_dissipation{s + 1}"] = D
        if res.accounting is not None:
            held, paid, debt_max, debt_final = (float(q) for q in res.accounting[s])
            m[f"held_dissipation{s + 1}"] = held
            m[f"charge_paid{s + 1}"] = paid
            m[f"debt_max{s + 1}"] = debt_max
            m[f"debt_final{s + 1}"] = debt_final
        mod = np.abs(e["ybar"] - e["y"]).max(axis=1) > 1e-12 if len(e["t"]) else np.zeros(0, bool)
        m[f"modulated_fraction{s + 1}"] = float(mod.mean()) if len(mod) else None
        m[f"energy_sent{s + 1}"] = float(np.sum(e["dEx"]))
        m[f"energy_received{s + 1}"] = float(np.sum(e["dEy"]))
        m[f"energy_discarded{s + 1}"] = float(np.sum(e["dEd"]))
        m[f"E_min{s + 1}"] = float(np.min(res.servo["E"][s]))
        m[f"saturated_ticks{s + 1}"] = int(res.saturated_ticks[s])
        tail = res.t >= res.t[-1] - 2.0
        x = res.servo["x"][s][tail]
        m[f"tail_peak_to_peak{s + 1}"] = float((x.max(axis=0) - x.min(axis=0)).max())
        m[f"kinetic_energy_final{s + 1}"] = float(res.servo["ke"][s][-1])
    # energy in flight: sent (dE_x produced) and not yet credited (dE_y) nor lost
    flight = energy_in_flight(res)
    m["energy_in_flight_max"] = float(np.max(flight, initial=0.0))
    m["energy_in_flight_final"] = float(flight[-1])
    m["debt_max"] = max(m.get("debt_max1", 0.0), m.get("debt_max2", 0.0))
    m["debt_final"] = max(m.get("debt_final1", 0.0), m.get("debt_final2", 0.0))
    ratio, expected, nsamp = force_reflection(res)
    m["force_ratio"] = ratio
    m["force_ratio_expected"] = expected
    m["force_ratio_error"] = abs(ratio / expected - 1.0) if ratio is not None else None
    m["force_ratio_samples"] = nsamp
    m["coordination"] = coordination(res)
    m["final_abs_x1_minus_x2"] = float(np.linalg.norm(res.servo["x"][0][-1] - res.servo["x"][1][-1]))
    m["network"] = res.network
    if cfg_mode(res) == "wall":
        m.update(wall_metrics(res))
    m.update(windowed_passivity(res, V, W))
    m["passive"] = bool(m["passivity_margin_windowed"] >= -m["passivity_tolerance"])
    m["not_passive_reasons"] = [] if m["passive"] else not_passive_reasons(m, res.config)
    m["windowed_storage"] = WINDOWED_STORAGE_RKH if rkh_haptic(res) else WINDOWED_STORAGE
    return m
