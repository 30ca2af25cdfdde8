"""Driver of the compiled loop: config -> records -> ``engine.run_loop`` -> ``Result``.

The method's part of the ``Result`` comes from its registry entry's ``results`` adapter
(``pspm.coupling.METHODS``), one signature for every method.  ``Result`` and ``packet_table``
live in ``pspm.sim.result`` (re-exported here).
"""
from dataclasses import dataclass

import numpy as np

from pspm.coupling import HAPTIC_METHODS, METHODS
from pspm.coupling import module as method_module
from pspm.sim import engine
from pspm.sim.model import SIDES, axes, build, model_params, phase_arrays, schedules, ve_intervals  # noqa: F401
from pspm.sim.result import Result, packet_table  # noqa: F401 (re-exported)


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


def compiles_due(items):
    """How many specialisations of the compiled loop the runs of ``items`` ((cfg, method) pairs,
    method None: ``method_of``) must compile on this machine (``engine.must_compile``: numba's
    cache index read, nothing compiled); pspm and pd share one.  A MuJoCo VE's device chunks are
    its driver's to tell."""
    seen, n = set(), 0
    for cfg, method in items:
        if (cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco") or cfg["mode"] == "wall":
            continue
        (md, ch, P), _ = prepare(cfg, method)
        key = (type(md), type(P))
        if key not in seen:
            seen.add(key)
            n += bool(engine.must_compile(md, ch, P))
    return n


def simulate(cfg, method=None):
    """Simulate a resolved config with a coupling method (default: pspm, or pd when
    pspm.enabled is false) and return its ``Result``."""
    if cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":   # a MuJoCo scene as the VE: its own driver
        from pspm.sim.mujoco_ve import simulate as simulate_mujoco

        name = method_of(cfg, method)
        if name not in HAPTIC_METHODS:        # its driver runs PSPM's side controller (on or off), or RKH's PO/PC
            from pspm.scenarios import ConfigError

            raise ConfigError(f"ve.engine: 'mujoco' runs with the methods {', '.join(HAPTIC_METHODS)} (tdpa.kind = "
                              f"'rkh') only (pspm.sim.mujoco_ve), got method {name!r}")
        table = METHODS[name].table
        if table is not None and table not in cfg:
            raise ValueError(f"method {name!r} needs a config resolved for it (resolve(..., method={name!r}))")
        return simulate_mujoco(cfg, method)
    if cfg["mode"] == "wall":                  # the device against its servo loop's wall: its own driver
        from pspm.sim.wall import simulate as simulate_wall

        return simulate_wall(cfg, method)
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
    mr = METHODS[name].results(md, args[2], S, t, True)
    return Result(config=cfg, t=t, servo=servo, events=mr.events, network=network,
                  saturated_ticks=[int(q) for q in sat], sent_dE=mr.sent_dE, dissipation_sums=mr.dissipation_sums,
                  ve=ve, packets=packet_table(cfg, sch, mr.sent_dE, md.ve_t if cfg["mode"] == "haptic" else None),
                  accounting=mr.accounting, method=method, method_log=mr.method_log)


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
    if cfg["mode"] == "wall":
        raise ConfigError("mode: 'wall' runs with logs only (pspm.sim.simulate, then analysis.compute_metrics); "
                          "measure() folds the teleoperation and haptic loops' runs")
    name = method_of(cfg, method)
    if cfg["mode"] == "haptic" and METHODS[name].module != "pspm":
        raise ConfigError(f"method: {name!r} in mode 'haptic' runs with logs only (pspm.sim.simulate, then "
                          f"analysis.compute_metrics: its storage is what entered the device port); measure() folds "
                          f"pspm and pd's haptic runs")
    (md, ch, P), sch = prepare(cfg, name)
    from pspm.sim.online import accumulators

    A = accumulators(md, lost_packets(sch), METHODS[name].module == "pspm", 0.25 / cfg["servo_rate"])
    S, stats, sat, A = engine.run_metrics(md, ch, P, A)
    return Folded(config=cfg, method=name, acc=A, saturated_ticks=[int(q) for q in sat], n_ticks=md.n_ticks,
                  Ts=md.Ts)


