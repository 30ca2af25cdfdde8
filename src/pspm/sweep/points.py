"""One sweep run to one row of metrics: ``run_point`` and the row metrics (``ROW_METRICS``).

``run_point`` is the only place a sweep simulates and measures.  A run of the compiled loop
(teleoperation, or haptic mode with the point proxy) whose metrics are all in ``ONLINE`` runs
without per-tick logs: the compiled loop folds each servo row
into the accumulators of ``pspm.sim.online`` (``pspm.sim.measure``) and the row is read off them.
Any other run (a MuJoCo VE, or a metric that needs the event log) is simulated with
its logs (``pspm.sim.simulate``) and measured by ``pspm.analysis`` from the ``Result``.  Both give
the same values to round-off (tested); ``run_point(..., folded=False)`` forces the logged path.

Row metrics (units SI):

- ``settling_time`` [s]: from the start of the operator phase in progress at the end of the run
  (e.g. the final release) to the first servo tick from which every axis of both sides stays
  within ``band`` of its final position until the end (0 if it never leaves the band); NaN when
  the run is not ``stable``.
- ``stable`` (bool): every logged state is finite and the run has settled at least ``hold``
  seconds before its end (no sustained oscillation, drift or divergence over the final ``hold``
  seconds: every axis of both sides within ``band`` of its final position).
- ``passive`` (bool): ``passivity_margin_windowed >= -passive_tol`` (passive over every window).
- ``passivity_margin_windowed`` [J]: minus the largest V(t2) - V(t1) - W(t1, t2) - C(t1) over every
  window [t1, t2], C what the sides booked to harvest later (``analysis.metrics.windowed_passivity``;
  in the compiled loop ``sim.online``).
- ``passivity_margin`` [J]: min over t of V(0) + W(t) - V(t): for pspm and pd
  ``compute_metrics``' (haptic mode: with the proxy's energy at its update times; >= 0 implies
  the hybrid passivity (8)), for the other methods ``pspm compare``'s (``analysis.compare``: V
  with the method's own storage S).
- ``tracking_rms`` [m]: RMS over the servo ticks of |x1(t) - x2(t)| (master/device vs
  slave/proxy position, Euclidean over the axes).
- the scalar metrics of ``compute_metrics`` listed in ``PASSTHROUGH`` (NaN where it gives None).
"""
import math
from dataclasses import dataclass

import numpy as np

from pspm.sweep.methods import METHODS

#: the row-metric criteria and their defaults (a SPEC's ``[criteria]`` table overrides them)
CRITERIA = {
    "band": (1.0e-3, "settling band: each side's distance to its final position [m] (arm: [rad])"),
    "hold": (1.0, "the final window over which both sides must stay in the band to be stable [s]"),
    "passive_tol": (1.0e-6, "passivity margin tolerance of `passive` [J]"),
    "wall_band": (1.0e-4, "mode wall: `wall_stable`'s band around the final penetration [m]"),
}


@dataclass(frozen=True)
class RowMetric:
    """A column of a sweep row.

    Attributes
    ----------
    name : str
        Column name.
    dtype : str
        ``"bool"``, ``"int"`` or ``"float"``.
    unit : str
        SI unit ('' for none).
    doc : str
        One line: what it measures.
    fn : callable
        ``fn(res, metrics, criteria) -> value`` of a ``Result``, its ``compute_metrics`` dict and
        the criteria dict.
    folded : callable or None
        ``folded(fo, criteria) -> value`` of a ``pspm.sim.Folded`` (a run without logs); None:
        the metric needs the logs.
    """

    name: str
    dtype: str
    unit: str
    doc: str
    fn: object
    folded: object = None


def _final_phase_start(cfg):
    """Start [s] of the operator phase in progress at the end of the run."""
    t0 = 0.0
    for p in cfg["operator"]["phases"]:
        if p["until"] >= cfg["duration"]:
            break
        t0 = p["until"]
    return t0


def _outside(res, criteria):
    """Boolean per servo tick: some axis of some side is farther than ``band`` from its final
    position (or not finite)."""
    x = res.servo["x"]                                           # (2, N, n)
    far = ~(np.abs(x - x[:, -1:, :]) <= criteria["band"])        # NaN counts as outside
    return far.any(axis=(0, 2))


def _settled_at(res, criteria):
    """Time [s] from which every axis of both sides stays within ``band`` of its final position
    (NaN if some state is not finite)."""
    if not _finite(res):
        return math.nan
    idx = np.flatnonzero(_outside(res, criteria))
    return float(res.t[0]) if len(idx) == 0 else float(res.t[min(idx[-1] + 1, len(res.t) - 1)])


def _finite(res):
    return all(bool(np.isfinite(res.servo[k]).all()) for k in ("x", "v", "E"))


def stable(res, metrics, criteria):
    """True if finite and settled ``hold`` seconds before the end (see the module docstring)."""
    ts = _settled_at(res, criteria)
    return bool(ts <= res.t[-1] - criteria["hold"])            # False for NaN


def settling_time(res, metrics, criteria):
    """Seconds from the start of the final operator phase until both sides stay in the band;
    NaN if the run is not stable."""
    ts = _settled_at(res, criteria)
    if not ts <= res.t[-1] - criteria["hold"]:
        return math.nan
    return max(0.0, ts - _final_phase_start(res.config))


def tracking_rms(res, metrics, criteria):
    """RMS over the servo ticks of |x1 - x2| [m]."""
    d = res.servo["x"][0] - res.servo["x"][1]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def passive(res, metrics, criteria):
    """True if the passivity margin over every window is >= -passive_tol."""
    pm = metrics["passivity_margin_windowed"]
    return bool(pm is not None and pm >= -criteria["passive_tol"])


def _folded_settled_at(fo, criteria):
    """``_settled_at`` of a run without logs (NaN if some state was not finite)."""
    from pspm.sim.online import G_FINITE, last_outside

    A = fo.acc
    if not A.flags[G_FINITE]:
        return math.nan
    last = int(last_outside(A, float(criteria["band"])))
    return 0.0 if last < 0 else min(last + 1, fo.n_ticks - 1) * fo.Ts


def _t_end(fo):
    return (fo.n_ticks - 1) * fo.Ts


def folded_stable(fo, criteria):
    return bool(_folded_settled_at(fo, criteria) <= _t_end(fo) - criteria["hold"])


def folded_settling_time(fo, criteria):
    ts = _folded_settled_at(fo, criteria)
    if not ts <= _t_end(fo) - criteria["hold"]:
        return math.nan
    return max(0.0, ts - _final_phase_start(fo.config))


def _acc(index, offset=0, finite_only=True):
    """A scalar of the accumulators (NaN when a state was not finite, as numpy's min/max of the
    logged series would not be defined)."""
    def fn(fo, criteria):
        from pspm.sim.online import G_FINITE

        if finite_only and not fo.acc.flags[G_FINITE]:
            return math.nan
        return float(fo.acc.f[index + offset])
    return fn


def _folded_passivity_margin(fo, criteria):
    from pspm.sim.online import F_WEXCESS, G_FINITE

    if not fo.acc.flags[G_FINITE]:
        return math.nan
    return -float(fo.acc.f[F_WEXCESS])


def folded_passive(fo, criteria):
    pm = _folded_passivity_margin(fo, criteria)
    return bool(pm >= -criteria["passive_tol"])


def folded_tracking_rms(fo, criteria):
    from pspm.sim.online import F_TRACK

    return float(math.sqrt(fo.acc.f[F_TRACK] / fo.n_ticks))


def _folded_ptp(s):
    def fn(fo, criteria):
        A = fo.acc
        return float((A.tmax[s] - A.tmin[s]).max())
    return fn


def _folded_sat(s):
    def fn(fo, criteria):
        return int(fo.saturated_ticks[s])
    return fn


def _folded_hybrid(fo, criteria):
    """(8)'s margin min_t W + V(0) [J] (haptic mode; NaN in teleoperation, as the logged metric)."""
    from pspm.sim.online import F_V0, G_FINITE, H_WMIN

    A = fo.acc
    if fo.config["mode"] != "haptic" or not A.flags[G_FINITE]:
        return math.nan
    return float(A.h[H_WMIN] + A.f[F_V0])


def _folded(name):
    """The ``folded`` function of a passthrough metric, or None if it needs the logs."""
    from pspm.sim import online as o

    table = {"passivity_margin": _acc(o.F_MARGIN), "hybrid_passivity_margin": _folded_hybrid,
             "passivity_margin_windowed": _folded_passivity_margin,
             "passivity_excess_max": _acc(o.F_EXCESS),
             "stored_energy_max": _acc(o.F_VMAX), "energy_in_flight_max": _acc(o.F_FLIGHT_MAX),
             "energy_in_flight_final": _acc(o.F_FLIGHT), "final_abs_x1_minus_x2": _acc(o.F_FINAL_D)}
    for s in (0, 1):
        table[f"E_min{s + 1}"] = _acc(o.F_EMIN, s)
        table[f"kinetic_energy_final{s + 1}"] = _acc(o.F_KE, s)
        table[f"saturated_ticks{s + 1}"] = _folded_sat(s)
        table[f"tail_peak_to_peak{s + 1}"] = _folded_ptp(s)
    return table.get(name)


def _passthrough(name):
    def fn(res, metrics, criteria):
        v = metrics.get(name)
        return math.nan if v is None else v
    return fn


#: scalar metrics of ``compute_metrics`` a row may keep: name -> (dtype, unit, doc)
PASSTHROUGH = {
    "passivity_margin": ("float", "J", "min over t of V(0) + W(t) - V(t) (>= 0: passive)"),
    "passivity_margin_windowed": ("float", "J", "minus the largest V(t2) - V(t1) - W(t1, t2) - C(t1) over every "
                                  "window, C what a side booked to harvest later (0 up to round-off: passive)"),
    "hybrid_passivity_margin": ("float", "J", "haptic mode: (8), min port work + V(0) (NaN in teleop mode)"),
    "passivity_excess_max": ("float", "J", "max over t of V(t) - V(0) - W(t)"),
    "stored_energy_max": ("float", "J", "max over t of the stored energy V(t)"),
    "final_abs_x1_minus_x2": ("float", "m", "|x1 - x2| at the end of the run"),
    "energy_in_flight_max": ("float", "J", "max energy sent and not yet credited"),
    "energy_in_flight_final": ("float", "J", "energy in flight at the end"),
    "force_ratio_error": ("float", "", "|f1/f2 / (-K1/K2) - 1| in steady contact (NaN: no contact)"),
}
for _s in (1, 2):
    PASSTHROUGH.update({
        f"events{_s}": ("int", "", f"PSPM events of side {_s}"),
        f"harvest_efficiency{_s}": ("float", "", f"side {_s}: sum D_min / sum D (NaN: no dissipation)"),
        f"modulated_fraction{_s}": ("float", "", f"side {_s}: fraction of events with ybar != y"),
        f"energy_sent{_s}": ("float", "J", f"side {_s}: energy sent to the other side"),
        f"energy_received{_s}": ("float", "J", f"side {_s}: energy received"),
        f"energy_discarded{_s}": ("float", "J", f"side {_s}: overflow dissipated (echo off)"),
        f"E_min{_s}": ("float", "J", f"side {_s}: lowest reservoir energy"),
        f"saturated_ticks{_s}": ("int", "", f"side {_s}: servo ticks with a saturated actuator"),
        f"tail_peak_to_peak{_s}": ("float", "m", f"side {_s}: position peak to peak over the last 2 s"),
        f"kinetic_energy_final{_s}": ("float", "J", f"side {_s}: kinetic energy at the end"),
    })

def _fit(field):
    """A column of mode wall's displayed impedance (``analysis.zwidth.fit_displayed``; NaN in the
    other modes)."""
    def fn(res, metrics, criteria):
        if res.config["mode"] != "wall":
            return math.nan
        from pspm.analysis.zwidth import fit_displayed, wall_series

        return getattr(fit_displayed(*wall_series(res)), field)
    return fn


def _wall_fn(name):
    """A scalar of ``analysis.zwidth`` of a wall run (NaN in the other modes)."""
    def fn(res, metrics, criteria):
        if res.config["mode"] != "wall":
            return math.nan
        from pspm.analysis import zwidth

        return getattr(zwidth, name)(res)
    return fn


def wall_stable(res, metrics, criteria):
    """Mode wall: finite, and the penetration within ``band`` of its final value over the final
    ``hold`` seconds (``analysis.zwidth.wall_stable``); False in the other modes."""
    if res.config["mode"] != "wall":
        return False
    from pspm.analysis.zwidth import wall_series
    from pspm.analysis.zwidth import wall_stable as settled

    t, p, _ = wall_series(res)
    return settled(t, p, hold=criteria["hold"], band=criteria["wall_band"])


#: mode wall's columns (``pspm zwidth``): name -> (dtype, unit, doc, fn)
WALL_METRICS = {
    "K_displayed": ("float", "N/m", "mode wall: displayed stiffness, least squares of the wall force on penetration "
                    "and velocity in contact (analysis.zwidth.fit_displayed)", _fit("K")),
    "B_displayed": ("float", "N s/m", "mode wall: displayed damping of the same fit (b + B_displayed < 0: active)",
                    _fit("B")),
    "fit_r2": ("float", "", "mode wall: R^2 of the displayed-impedance fit", _fit("r2")),
    "fit_rms": ("float", "N", "mode wall: RMS residual force of the displayed-impedance fit", _fit("rms")),
    "fit_ticks": ("int", "", "mode wall: in-contact ticks fitted", _fit("n")),
    "damper_memory": ("float", "J", "mode wall: one tick of the wall damper's work, allowed by pspm zwidth's passive "
                      "(analysis.zwidth.damper_memory)", _wall_fn("damper_memory")),
    "wall_stable": ("bool", "", "mode wall: finite, and the penetration within wall_band of its final value over the "
                    "final `hold` seconds", wall_stable),
}
PASSTHROUGH.update({
    "passivity_tolerance": ("float", "J", "the round-off a passive run's margin may show below 0"),
    "wall_penetration_max": ("float", "m", "mode wall: the device's deepest penetration into the wall"),
    "wall_ybar_past_max": ("float", "m", "mode wall: how far the set-position went past the wall (PSPM giving way)"),
})

ROW_METRICS = {
    "stable": RowMetric("stable", "bool", "", "finite and settled `hold` seconds before the end", stable,
                        folded_stable),
    "passive": RowMetric("passive", "bool", "", "passivity_margin_windowed >= -passive_tol (over every window)",
                         passive, folded_passive),
    "tracking_rms": RowMetric("tracking_rms", "float", "m", "RMS over the run of |x1 - x2|", tracking_rms,
                              folded_tracking_rms),
    "settling_time": RowMetric("settling_time", "float", "s",
                               "from the final operator phase's start until both sides stay in the band "
                               "(NaN: unstable)",
                               settling_time, folded_settling_time),
    **{k: RowMetric(k, d, u, doc, _passthrough(k), _folded(k)) for k, (d, u, doc) in PASSTHROUGH.items()},
    **{k: RowMetric(k, d, u, doc, fn) for k, (d, u, doc, fn) in WALL_METRICS.items()},
}

#: the metrics a run without logs measures (in the compiled loop: ``pspm.sim.online``)
ONLINE = tuple(k for k, m in ROW_METRICS.items() if m.folded is not None)

#: the metrics a SPEC keeps when it names none
DEFAULT_METRICS = ("stable", "passive", "passivity_margin", "tracking_rms", "settling_time")


def folds(cfg, metric_names):
    """True if ``run_point`` measures this run without logs (the compiled loop: teleoperation, or
    haptic mode with the point proxy, not a MuJoCo VE; every metric in ``ONLINE``)."""
    if (cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco") or cfg["mode"] == "wall":
        return False
    return all(ROW_METRICS[m].folded is not None for m in metric_names)


def run_point(cfg, method, metric_names, *, criteria=None, folded=True):
    """Simulate one resolved config with one method and measure the row metrics.

    Parameters
    ----------
    cfg : dict
        A resolved config (``pspm.scenarios.resolve``), the method's overrides already applied.
    method : str
        A key of ``METHODS`` (its simulator runs ``cfg``).
    metric_names : sequence of str
        Keys of ``ROW_METRICS``.
    criteria : dict, optional
        ``band`` [m], ``hold`` [s], ``passive_tol`` [J]; defaults from ``CRITERIA``.
    folded : bool
        Measure without logs when the run allows it (``folds``); False: always simulate with
        the logs and measure the ``Result``.

    Returns
    -------
    dict
        ``{name: value}`` for every name of ``metric_names`` (bool, int or float; NaN where a
        metric is undefined).
    """
    crit = {k: v for k, (v, _) in CRITERIA.items()}
    crit.update(criteria or {})
    if folded and folds(cfg, metric_names):
        fo = METHODS[method].measure(cfg)
        return {name: ROW_METRICS[name].folded(fo, crit) for name in metric_names}
    res = METHODS[method].simulate(cfg)
    m = METHODS[method].metrics(res)
    return {name: ROW_METRICS[name].fn(res, m, crit) for name in metric_names}
