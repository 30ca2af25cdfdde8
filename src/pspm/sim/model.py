"""What does not change during a run, as two compiled records (MuJoCo's ``MjModel``): the plants,
servo, operator script and walls (``Model``), and the channel's realisation (``Channel``).

Both are numba-compatible namedtuples of scalars and arrays, built from a resolved config by
``build``; the compiled loop (``engine``) and every coupling method read them, nothing writes
them.  Side index 0 is the master (side 1 of the paper), 1 the slave (side 2).
"""
from collections import namedtuple

import numpy as np

from pspm.dynamics.interaction import CHIRP, PHASE_KINDS
from pspm.dynamics.robots import MODELS, arm_params
from pspm.dynamics.sensor import velocity_alpha
from pspm.network.channel import GilbertElliott, load_delay_spec, make_schedule, read_trace

SIDES = ("master", "slave")

#: The run's parameters.  Shapes: (2, n) per side and axis unless said otherwise.
#:
#: n_ticks, nsub : int -- servo ticks of the run, physics substeps per tick
#: Ts : float -- servo period [s]; period_ticks : int -- packet period in ticks
#: model : (2,) int -- ``robots.MODELS`` code; mp : (2, >= 8) -- model parameters
#: fric [N s/m], K [N/m], B [N s/m], x0 [m], enc [m] (encoder count, 0: exact readings)
#: flim : (2,) [N] -- actuator saturation; valpha : (2,) -- velocity filter gains
#: op_side : int; Kh, Bh : (n,) [N/m, N s/m] -- the operator's impedance
#: ph_t1, ph_kind, ph_target, ph_amp, ph_freq, ph_force : the operator script (``phase_arrays``)
#: w_on, w_axis, w_side, w_x [m], w_K [N/m], w_B [N s/m] : (2,) -- the walls
#: haptic : bool -- side 1 is the VE proxy; ve_t, ve_T : (K,) [s] -- its update times and steps
Model = namedtuple("Model", [
    "n_ticks", "nsub", "Ts", "period_ticks", "model", "mp", "fric", "flim", "K", "B", "x0", "enc", "valpha",
    "op_side", "Kh", "Bh", "ph_t1", "ph_kind", "ph_target", "ph_amp", "ph_freq", "ph_force",
    "w_on", "w_axis", "w_side", "w_x", "w_K", "w_B", "haptic", "ve_t", "ve_T"])
#: ``Model`` of a haptic run: the same fields; its own type compiles the loop with the VE's updates
#: (``engine.ve_updates``), which the teleoperation loop (``Model``) leaves out entirely
ModelH = namedtuple("ModelH", Model._fields)
#: ``Model`` of a teleoperation run of two 1-DOF point masses: the same fields; its own type
#: compiles the loop with the pair's interleaved substeps only (``engine.plants_over_tick``), the
#: general plant path (arms, several axes) left out
ModelP = namedtuple("ModelP", Model._fields)

#: The channel's realisation: packets sent per side ``n_sent`` (2,), and the copies that arrive
#: during the run, per sending side in arrival order: receiver tick ``arr_tick`` (2, m) and
#: sequence number ``arr_seq`` (2, m), ``n_arr`` (2,) of them.
Channel = namedtuple("Channel", ["n_sent", "arr_tick", "arr_seq", "n_arr"])


def axes(v, n):
    return np.broadcast_to(np.asarray(v, float), (n,)).copy()


def model_params(side, n):
    model = MODELS[side["model"]]
    mp = np.zeros(max(8, n))
    if model == MODELS["point"]:
        mp[:n] = axes(side["mass"], n)
    else:
        mp[:8] = arm_params(side["link_mass"], side["link_length"])   # uniform slender links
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
        if kind[i] == CHIRP:          # a chirp has no target: its slot carries freq_end [Hz]
            target[i] = p["freq_end"]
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
    virtual environment, side 2, sends one packet at each update time ``ve_t``).  The draws do
    not depend on the coupling method: every method of a seed sees the same channel."""
    net = cfg["network"]
    rng = np.random.default_rng(cfg["seed"])
    spec = load_delay_spec(net["delay"], recorded=net.get("recorded"), duration=cfg["duration"])
    period = net["period"]
    n_sent = int(np.floor(cfg["duration"] / period - 1e-9)) + 1
    out = []
    for d in (0, 1):
        ve = ve_t if (d == 1 and ve_t is not None) else None
        out.append(make_schedule(rng, n_sent=n_sent if ve is None else len(ve), period=period, Ts=Ts,
                                 n_ticks=n_ticks, delay_spec=spec, loss=net["loss"],
                                 duplicate=net["duplicate"], direction=d, send_times=ve,
                                 loss_model=GilbertElliott.from_config(net)))
    return out


def build(cfg):
    """(``Model``, ``Channel``, schedules) of a resolved config."""
    n = cfg["dof"]
    Ts = 1.0 / cfg["servo_rate"]
    n_ticks = int(round(cfg["duration"] / Ts)) + 1
    period_ticks = int(round(cfg["network"]["period"] / Ts))
    sides = [cfg[s] for s in SIDES]
    models = [model_params(s, n) for s in sides]
    walls = [s["wall"] for s in sides]
    op = cfg["operator"]
    haptic = cfg["mode"] == "haptic"
    ve_t, ve_T = ve_intervals(cfg) if haptic else (np.zeros(0), np.zeros(0))
    pair = n == 1 and not haptic and all(m == 0 for m, _ in models)
    md = (ModelH if haptic else ModelP if pair else Model)(
        n_ticks=n_ticks, nsub=cfg["physics_substeps"], Ts=Ts, period_ticks=period_ticks,
        model=np.array([m for m, _ in models], np.int64), mp=np.stack([p for _, p in models]),
        fric=np.stack([axes(s["friction"], n) for s in sides]),
        flim=np.array([s["force_limit"] for s in sides], float),
        K=np.stack([axes(s["K"], n) for s in sides]), B=np.stack([axes(s["B"], n) for s in sides]),
        x0=np.stack([axes(s["x0"], n) for s in sides]), enc=np.stack([axes(s["encoder"], n) for s in sides]),
        valpha=np.array([velocity_alpha(s["velocity_cutoff"], Ts) for s in sides]),
        op_side=0, Kh=axes(op["K"], n), Bh=axes(op["B"], n), **dict(zip(
            ("ph_t1", "ph_kind", "ph_target", "ph_amp", "ph_freq", "ph_force"), phase_arrays(op, n), strict=True)),
        w_on=np.array([w["enabled"] for w in walls], np.bool_), w_axis=np.array([w["axis"] for w in walls], np.int64),
        w_side=np.array([w["side"] for w in walls], float), w_x=np.array([w["position"] for w in walls], float),
        w_K=np.array([w["stiffness"] for w in walls], float), w_B=np.array([w["damping"] for w in walls], float),
        haptic=haptic, ve_t=ve_t, ve_T=ve_T)
    sch = schedules(cfg, n_ticks, Ts, ve_t if haptic else None)
    m = max(1, max(len(s.tick) for s in sch))
    arr_tick = np.full((2, m), np.iinfo(np.int64).max, np.int64)
    arr_seq = np.zeros((2, m), np.int64)
    for d, s in enumerate(sch):
        arr_tick[d, :len(s.tick)] = s.tick
        arr_seq[d, :len(s.seq)] = s.seq
    ch = Channel(n_sent=np.array([s.n_sent for s in sch], np.int64), arr_tick=arr_tick, arr_seq=arr_seq,
                 n_arr=np.array([len(s.tick) for s in sch], np.int64))
    return md, ch, sch
