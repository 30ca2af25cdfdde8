"""Driver of the compiled loop: config -> records -> ``engine.run_loop`` -> ``Result``."""
from dataclasses import dataclass, field

import numpy as np

from pspm.coupling import METHODS
from pspm.coupling import module as method_module
from pspm.sim import engine
from pspm.sim.model import SIDES, axes, build, model_params, phase_arrays, schedules, ve_intervals  # noqa: F401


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
        the commanded force; y, ybar the method's received and used set-positions); ``xr, vr``
        (2, N, n): what each controller read [m, m/s]; ``E, ke`` (2, N) [J] (E the method's
        energy variable: PSPM's reservoir, TDPA's observer, the tank, the wave budget); ``W``
        (2, N): cumulative exact port work int f.v dt [J]; ``S`` (2, N): the controller's
        storage [J]; ``Nin, Nout`` (2, N): energy credited from / handed to the network [J],
        cumulative.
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
        unpaid debt [J] (PSPM and pd; zeros for the other methods).
    method : str or None
        The coupling method's name when one was asked for (``pspm compare``); None: a plain
        ``pspm run`` (PSPM or, with pspm.enabled = false, pd).
    method_log : dict or None
        The method's own per-tick log (TDPA, wave, tank), ``{column: (N,) array}``.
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
    method: str | None = None
    method_log: dict | None = None


def method_of(cfg, method=None):
    """The method a config runs: ``method`` if given, else pspm or pd by ``pspm.enabled``."""
    if method is not None:
        return method
    return "pspm" if cfg["pspm"]["enabled"] else "pd"


def prepare(cfg, method=None):
    """Arguments of ``engine.run_loop`` (without ``log``) for a resolved config, and the channel's
    schedules: ``((md, ch, P), sch)``, P the method's ``Params``."""
    if cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":
        from pspm.scenarios import ConfigError

        raise ConfigError("ve.engine: 'mujoco' runs in pspm.sim.mujoco_ve (pspm.sim.simulate), not in the compiled "
                          "loop of the point proxy")
    name = method_of(cfg, method)
    table = METHODS[name].table
    if table is not None and table not in cfg:
        raise ValueError(f"method {name!r} needs a config resolved for it (resolve(..., method={name!r}))")
    md, ch, sch = build(cfg)
    return (md, ch, method_module(name).params(cfg, md)), sch


def simulate(cfg, method=None):
    """Simulate a resolved config with a coupling method (default: pspm, or pd when
    pspm.enabled is false) and return its ``Result``."""
    if cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":   # a MuJoCo scene as the VE: its own driver
        from pspm.sim.mujoco_ve import simulate as simulate_mujoco

        if method_of(cfg, method) not in ("pspm", "pd"):           # its driver runs PSPM's core (on or off)
            from pspm.scenarios import ConfigError

            raise ConfigError(f"ve.engine: 'mujoco' runs with the methods pspm, pd only (pspm.sim.mujoco_ve), got "
                              f"method {method_of(cfg, method)!r}")
        return simulate_mujoco(cfg)
    name = method_of(cfg, method)
    args, sch = prepare(cfg, name)
    md = args[0]
    lg, S, stats, sat, n_ve = engine.run_loop(*args, True)
    n_ticks, Ts = md.n_ticks, md.Ts
    ve = None
    if cfg["mode"] == "haptic":
        vef, vex = lg.vef[:n_ve], lg.vex[:n_ve]
        ve = dict(k=np.arange(len(vef)), t=vef[:, engine.VE_T], T=vef[:, engine.VE_DT], E=vef[:, engine.VE_E],
                  x=vex[:, engine.VEX_X], v=vex[:, engine.VEX_V], x_next=vex[:, engine.VEX_XN],
                  v_next=vex[:, engine.VEX_VN], f=vex[:, engine.VEX_F], ybar=vex[:, engine.VEX_YB])
    t = np.arange(n_ticks) * Ts
    servo = dict(x=lg.x, v=lg.v, f=lg.f, tau=lg.tau, y=lg.y, ybar=lg.ybar, E=lg.E, ke=lg.ke, W=lg.W, xr=lg.xr,
                 vr=lg.vr, S=lg.S, Nin=lg.Nin, Nout=lg.Nout)
    mod = method_module(name)
    network = {}
    for d, dname in ((0, "1->2"), (1, "2->1")):
        st = stats[d]
        acc = int(st[engine.ST_ACCEPTED])
        network[dname] = dict(
            sent=int(sch[d].n_sent), arrived=int(st[engine.ST_ARRIVED]), accepted=acc,
            stale=int(st[engine.ST_STALE]), duplicates=int(st[engine.ST_DUP]), lost=int(sch[d].n_lost),
            accepted_fraction=acc / max(1, sch[d].n_sent),
            mean_accepted_interval=(float((st[engine.ST_LAST] - st[engine.ST_FIRST]) * Ts / (acc - 1))
                                    if acc > 1 else None))
    P = args[2]
    if METHODS[name].module == "pspm":
        events, mlog = mod.results(P, S, True), None
        sent_dE, evsum, acct = mod.totals(P, S)
    else:
        events = [_no_events(cfg["dof"]) for _ in range(2)]
        sent_dE, evsum, acct = mod.sent_energy(P, S), np.zeros((2, 3)), np.zeros((2, 4))
        mlog = mod.results(md, P, S, t)
        acct[:, 2], acct[:, 3] = mlog["totals"]["debt_max"], mlog["totals"]["debt_final"]
    return Result(config=cfg, t=t, servo=servo, events=events, network=network,
                  saturated_ticks=[int(q) for q in sat], sent_dE=sent_dE, dissipation_sums=evsum, ve=ve,
                  packets=packet_table(cfg, sch, sent_dE, md.ve_t if cfg["mode"] == "haptic" else None),
                  accounting=acct, method=method, method_log=mlog)


def lost_packets(sch):
    """(2, m) bool: packet q of side s has no copy the channel delivers (one arriving after the
    end counts as delivered: its energy is in flight, as ``packet_table``)."""
    m = max(1, max(int(sc.n_sent) for sc in sch))
    lost = np.zeros((2, m), np.bool_)
    for d, sc in enumerate(sch):
        cseq = np.concatenate([sc.seq, sc.late_seq]).astype(np.int64)
        lost[d, :sc.n_sent] = np.bincount(cseq, minlength=sc.n_sent)[:sc.n_sent] == 0
    return lost


@dataclass
class Folded:
    """Outcome of a run without logs (``measure``): the accumulators of ``sim.online``.

    Attributes
    ----------
    config : dict
    method : str
    acc : sim.online.Acc
        The folded servo rows.
    saturated_ticks : list of int
    n_ticks : int
    Ts : float
        Servo period [s].
    """

    config: dict
    method: str
    acc: object
    saturated_ticks: list
    n_ticks: int
    Ts: float


def measure(cfg, method=None):
    """Simulate a resolved config without per-tick logs, folding every servo row into the row
    metrics' accumulators (``sim.online``, ``engine.run_metrics``); returns a ``Folded``.
    (A MuJoCo VE runs in its own driver, with logs: ``ConfigError``.)"""
    from pspm.scenarios import ConfigError

    if cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":
        raise ConfigError("ve.engine: 'mujoco' runs with logs only (pspm.sim.simulate); measure() folds the "
                          "compiled loop's runs")
    name = method_of(cfg, method)
    (md, ch, P), sch = prepare(cfg, name)
    from pspm.sim.online import accumulators

    A = accumulators(md, lost_packets(sch), METHODS[name].module == "pspm", 0.25 / cfg["servo_rate"])
    S, stats, sat, A = engine.run_metrics(md, ch, P, A)
    return Folded(config=cfg, method=name, acc=A, saturated_ticks=[int(q) for q in sat], n_ticks=md.n_ticks,
                  Ts=md.Ts)


def _no_events(n):
    z = np.zeros(0)
    out = {k: z for k in ("t", "E_prev", "dEy", "Dmin_prev", "dP", "E", "dEx", "dEd", "Dmin_range",
                          "Dmin_samples", "D", "Dmin_held", "charge", "debt", "dP_raw")}
    out.update({k: np.zeros((0, n)) for k in ("x", "y", "ybar_prev", "ybar")})
    out["k"] = np.zeros(0, np.int64)
    return out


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
