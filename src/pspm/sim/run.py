"""Driver of the compiled loop: config -> arrays -> ``run_loop`` -> ``Result``."""
from dataclasses import dataclass, field

import numpy as np

from pspm.core.pspm import DMIN_RANGE, DMIN_SAMPLES
from pspm.core.sampled import SAMPLINGS
from pspm.dynamics.interaction import PHASE_KINDS
from pspm.dynamics.robots import MODELS
from pspm.dynamics.sensor import velocity_alpha
from pspm.network.channel import load_delay_spec, make_schedule, read_trace
from pspm.network.iir import iir_alpha
from pspm.sim import engine

SIDES = ("master", "slave")


@dataclass
class Result:
    """Outcome of one simulated run (arrays in SI units; side index 0 master, 1 slave).

    Attributes
    ----------
    config : dict
        The resolved config.
    t : ndarray, shape (N,)
        Servo tick times [s].
    servo : dict of ndarray
        ``x, v, f, tau, y, ybar`` shape (2, N, n) [m, m/s, N, N, m, m] (x, v the true state, tau
        the commanded control (2)); ``xr, vr`` (2, N, n): what each controller read [m, m/s];
        ``E, ke`` (2, N) [J]; ``W`` (2, N): cumulative exact port work int f.v dt [J].
    events : list of dict
        Per side: ``k`` (m,), ``t`` [s], ``E_prev, dEy, Dmin_prev, dP, E, dEx, dEd`` [J],
        ``x, y, ybar_prev, ybar`` (m, n) [m], and ``Dmin_range, Dmin_samples, D`` [J] (both
        estimates and the continuous damping dissipation of each previous interval),
        ``Dmin_held`` [J] (what the held control dissipated over it, less the reading-error
        bound), ``charge`` [J] (the debt presented to the event) and ``debt`` [J] (left unpaid).
    network : dict
        Per direction ``"1->2"``, ``"2->1"``: sent, arrived, accepted, stale, duplicates, lost,
        accepted_fraction, mean_accepted_interval [s].
    saturated_ticks : list of int
        Servo ticks at which each side's actuator saturated.
    sent_dE : ndarray, shape (2, n_sent)
        dE_x carried by each packet sent [J].
    ve : dict or None
        Haptic mode: the virtual proxy per VE step (see ``ve.csv``).
    packets : dict
        One entry per packet sent: ``side`` (1, 2), ``seq``, ``t_send`` [s], ``dE`` [J],
        ``arrivals`` (copies the channel delivers, one arriving after the end included; 0: lost),
        ``t_arrival`` [s] (the first copy's, nan if none).
    accounting : ndarray, shape (2, 4)
        Per side: sum of the held control's dissipation [J], charge paid [J], largest and final
        unpaid debt [J].
    """

    config: dict
    t: np.ndarray
    servo: dict
    events: list
    network: dict
    saturated_ticks: list
    sent_dE: np.ndarray
    # (2, 3): sums of D_min (range), D_min (samples) and D over all events; kept by the loop even
    # without per-tick logs, so sweeps can measure harvesting efficiency without the event log
    dissipation_sums: np.ndarray = field(default=None)
    ve: dict | None = None     # haptic mode: per VE step k, t, T, E (K,), x, v, x_next, v_next, f, ybar (K, n)
    packets: dict | None = None
    accounting: np.ndarray = field(default=None)


def axes(v, n):
    return np.broadcast_to(np.asarray(v, float), (n,)).copy()


def model_params(side, n):
    model = MODELS[side["model"]]
    mp = np.zeros(max(8, n))
    if model == MODELS["point"]:
        mp[:n] = axes(side["mass"], n)
    else:
        m1, m2 = axes(side["link_mass"], 2)
        l1, l2 = axes(side["link_length"], 2)
        # uniform slender links: centre of mass at mid-length, I = m l^2 / 12
        mp[:8] = (m1, m2, l1, l2, l1 / 2, l2 / 2, m1 * l1 ** 2 / 12, m2 * l2 ** 2 / 12)
    return model, mp


def phase_arrays(op, n):
    ph = op["phases"]
    P = len(ph)
    t1 = np.array([p["until"] for p in ph], float)
    kind = np.array([PHASE_KINDS[p["kind"]] for p in ph], np.int64)
    target, amp, force = np.zeros((P, n)), np.zeros((P, n)), np.zeros((P, n))
    freq = np.zeros(P)
    for i, p in enumerate(ph):
        target[i] = axes(p.get("target", 0.0), n)
        amp[i] = axes(p.get("amp", 0.0), n)
        force[i] = axes(p.get("force", 0.0), n)
        freq[i] = p.get("freq", 0.0)
    # the last phase lasts to the end of the run (a move there ends at its target at `until`)
    return t1, kind, target, amp, freq, force


def ve_intervals(cfg):
    """Update times t_k and intervals T_k [s] of the virtual environment (haptic mode), drawn
    from the seed (a stream apart from the network's): steps start at 0 and cover the run."""
    ve = cfg["ve"]
    dur = cfg["duration"]
    if ve["T_kind"] == "trace":
        tr = read_trace(ve["T_file"])[:, 0]        # checked against [T_min, T_max] by the config
        m = int(np.ceil(dur / tr.mean())) + 2
        T = tr[np.arange(m) % len(tr)]
    else:
        rng = np.random.default_rng([cfg["seed"], 7])
        m = int(np.ceil(dur / ve["T_min"])) + 2
        T = rng.uniform(ve["T_min"], ve["T_max"], m)
    t = np.concatenate([[0.0], np.cumsum(T)[:-1]])
    keep = t <= dur + 1e-12
    return t[keep], T[keep]


def schedules(cfg, n_ticks, Ts, ve_t=None):
    """The packet arrivals of both directions, drawn from the config's seed (haptic mode: the
    virtual environment, side 2, sends one packet at each update time ``ve_t``)."""
    net = cfg["network"]
    rng = np.random.default_rng(cfg["seed"])
    spec = load_delay_spec(net["delay"])
    period = net["period"]
    n_sent = int(np.floor(cfg["duration"] / period - 1e-9)) + 1
    out = []
    for d in (0, 1):
        ve = ve_t if (d == 1 and ve_t is not None) else None
        out.append(make_schedule(rng, n_sent=n_sent if ve is None else len(ve), period=period, Ts=Ts,
                                 n_ticks=n_ticks, delay_spec=spec, loss=net["loss"],
                                 duplicate=net["duplicate"], direction=d, send_times=ve))
    return out


def prepare(cfg):
    """Arguments of ``engine.run_loop`` for a resolved config (without ``log``)."""
    if cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":
        from pspm.scenarios import ConfigError

        raise ConfigError("ve.engine: 'mujoco' runs in pspm.sim.mujoco_ve (pspm.sim.simulate), not in the compiled "
                          "loop of the point proxy")
    n = cfg["dof"]
    Ts = 1.0 / cfg["servo_rate"]
    n_ticks = int(round(cfg["duration"] / Ts)) + 1
    period_ticks = int(round(cfg["network"]["period"] / Ts))
    sides = [cfg[s] for s in SIDES]
    models = [model_params(s, n) for s in sides]
    model = np.array([m for m, _ in models], np.int64)
    mp = np.stack([p for _, p in models])
    fric = np.stack([axes(s["friction"], n) for s in sides])
    flim = np.array([s["force_limit"] for s in sides], float)
    K = np.stack([axes(s["K"], n) for s in sides])
    B = np.stack([axes(s["B"], n) for s in sides])
    x0 = np.stack([axes(s["x0"], n) for s in sides])
    p = cfg["pspm"]
    E0 = np.array([s["E0"] for s in sides]) if p["enabled"] else np.zeros(2)
    enc = np.stack([axes(s["encoder"], n) for s in sides])
    valpha = np.array([velocity_alpha(s["velocity_cutoff"], Ts) for s in sides])
    Ebar = np.array([s["Ebar"] for s in sides])
    alpha = iir_alpha(p["iir_cutoff"], cfg["network"]["period"])
    dmin_mode = DMIN_SAMPLES if p["dmin"] == "samples" else DMIN_RANGE
    op = cfg["operator"]
    ph = phase_arrays(op, n)
    walls = [s["wall"] for s in sides]
    w_on = np.array([w["enabled"] for w in walls], np.bool_)
    w_axis = np.array([w["axis"] for w in walls], np.int64)
    w_side = np.array([w["side"] for w in walls], float)
    w_x = np.array([w["position"] for w in walls], float)
    w_K = np.array([w["stiffness"] for w in walls], float)
    w_B = np.array([w["damping"] for w in walls], float)
    haptic = cfg["mode"] == "haptic"
    ve_t, ve_T = ve_intervals(cfg) if haptic else (np.zeros(0), np.zeros(0))
    sch = schedules(cfg, n_ticks, Ts, ve_t if haptic else None)
    m = max(1, max(len(s.tick) for s in sch))
    arr_tick = np.full((2, m), np.iinfo(np.int64).max, np.int64)
    arr_seq = np.zeros((2, m), np.int64)
    for d, s in enumerate(sch):
        arr_tick[d, :len(s.tick)] = s.tick
        arr_seq[d, :len(s.seq)] = s.seq
    n_arr = np.array([len(s.tick) for s in sch], np.int64)
    n_sent = np.array([s.n_sent for s in sch], np.int64)
    args = (n_ticks, cfg["physics_substeps"], Ts, period_ticks, model, mp, fric, flim, K, B, x0,
            p["enabled"], p["iir"], alpha, dmin_mode, p["echo"], E0, Ebar, SAMPLINGS[p["sampling"]], enc, valpha,
            0, axes(op["K"], n), axes(op["B"], n), *ph,
            w_on, w_axis, w_side, w_x, w_K, w_B, n_sent, arr_tick, arr_seq, n_arr, haptic, ve_t, ve_T)
    return args, sch


def simulate(cfg):
    """Simulate a resolved teleoperation config and return its ``Result``."""
    if cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":   # a MuJoCo scene as the VE: its own driver
        from pspm.sim.mujoco_ve import simulate as simulate_mujoco

        return simulate_mujoco(cfg)
    args, sch = prepare(cfg)
    out = engine.run_loop(*args, True)
    (sx, sv, sf, stau, sy, syb, sE, ske, sW, sxr, svr, evf, evx, n_ev, evsum, acct, sent_x, sent_dE, stats, sat,
     vef, vex) = out
    n_ticks, Ts = args[0], args[2]
    ve = None
    if cfg["mode"] == "haptic":
        ve = dict(k=np.arange(len(vef)), t=vef[:, engine.VE_T], T=vef[:, engine.VE_DT], E=vef[:, engine.VE_E],
                  x=vex[:, engine.VEX_X], v=vex[:, engine.VEX_V], x_next=vex[:, engine.VEX_XN],
                  v_next=vex[:, engine.VEX_VN], f=vex[:, engine.VEX_F], ybar=vex[:, engine.VEX_YB])
    t = np.arange(n_ticks) * Ts
    servo = dict(x=sx, v=sv, f=sf, tau=stau, y=sy, ybar=syb, E=sE, ke=ske, W=sW, xr=sxr, vr=svr)
    events = []
    for s in range(2):
        m = int(n_ev[s])
        F, X = evf[s, :m], evx[s, :m]
        events.append(dict(
            k=np.arange(1, m + 1), t=F[:, engine.EV_T], E_prev=F[:, engine.EV_EPREV], dEy=F[:, engine.EV_DEY],
            Dmin_prev=F[:, engine.EV_DMIN], dP=F[:, engine.EV_DP], E=F[:, engine.EV_E],
            dEx=F[:, engine.EV_DEX], dEd=F[:, engine.EV_DED], x=X[:, engine.EVX_X], y=X[:, engine.EVX_Y],
            ybar_prev=X[:, engine.EVX_YBP], ybar=X[:, engine.EVX_YB], Dmin_range=F[:, engine.EV_DR],
            Dmin_samples=F[:, engine.EV_DS], D=F[:, engine.EV_DTRUE], Dmin_held=F[:, engine.EV_DH],
            charge=F[:, engine.EV_CHARGE], debt=F[:, engine.EV_DEBT]))
    network = {}
    for d, name in ((0, "1->2"), (1, "2->1")):
        st = stats[d]
        acc = int(st[engine.ST_ACCEPTED])
        network[name] = dict(
            sent=int(sch[d].n_sent), arrived=int(st[engine.ST_ARRIVED]), accepted=acc,
            stale=int(st[engine.ST_STALE]), duplicates=int(st[engine.ST_DUP]), lost=int(sch[d].n_lost),
            accepted_fraction=acc / max(1, sch[d].n_sent),
            mean_accepted_interval=(float((st[engine.ST_LAST] - st[engine.ST_FIRST]) * Ts / (acc - 1))
                                    if acc > 1 else None))
    return Result(config=cfg, t=t, servo=servo, events=events, network=network,
                  saturated_ticks=[int(q) for q in sat], sent_dE=sent_dE, dissipation_sums=evsum, ve=ve,
                  packets=packet_table(cfg, sch, sent_dE, ve_send_times(cfg, args)), accounting=acct)


def ve_send_times(cfg, args):
    """Send times of the VE's packets [s] (haptic mode: one per update), else None."""
    return args[-2] if cfg["mode"] == "haptic" else None


def packet_table(cfg, sch, sent_dE, ve_t=None):
    """The fate of every packet sent (``packets.csv``), from the schedules of both directions.

    ``arrivals`` counts the copies the channel delivers (0: lost), a copy that arrives after the
    end of the run included: its energy is still in flight, not lost; ``t_arrival`` is the first
    copy's arrival time (send time + its delay) [s], possibly after the end.
    """
    period = cfg["network"]["period"]
    cols = {k: [] for k in ("side", "seq", "t_send", "dE", "arrivals", "t_arrival")}
    for d, sc in enumerate(sch):
        m = sc.n_sent
        seq = np.arange(m)
        t_send = np.asarray(ve_t, float)[:m] if (d == 1 and ve_t is not None) else seq * period
        cseq = np.concatenate([sc.seq, sc.late_seq]).astype(np.int64)
        cdel = np.concatenate([sc.delay, sc.late_delay])
        arrivals = np.bincount(cseq, minlength=m)[:m]
        first = np.full(m, np.inf)
        np.minimum.at(first, cseq, t_send[cseq] + cdel)
        cols["side"].append(np.full(m, d + 1))
        cols["seq"].append(seq)
        cols["t_send"].append(t_send)
        cols["dE"].append(sent_dE[d, :m])
        cols["arrivals"].append(arrivals)
        cols["t_arrival"].append(np.where(np.isfinite(first), first, np.nan))
    return {k: np.concatenate(v) for k, v in cols.items()}
