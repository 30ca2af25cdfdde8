"""The Z-width of a servo-rate wall as a sweep: ``zwidth_specs`` (one sweep SPEC per method over
``wall.K`` (log) x ``wall.B``), ``run_zwidth`` (their runs, then a bisection of the passive
boundary per B, on the sweep's batch runner and, with ``workers`` > 1, its Dask cluster).

Each point is one run of a mode-wall scenario with ``pspm.allow_active = true`` (active walls run
and are reported) and the standard excitation (``standard_excitation``: the hand pushes the
device into the wall, shakes it with a chirp in contact, then holds it still), measured by the
row metrics of ``pspm.sweep.points`` (the windowed passivity margin and its round-off tolerance,
the displayed impedance's fit, ``wall_stable``).  The boundary and the figures are computed from
the rows by ``pspm.analysis.zwidth`` and drawn by ``pspm.plotting.zwidth``.
"""
import math
import sys
from dataclasses import dataclass

import numpy as np

from pspm.scenarios import ConfigError, resolve
from pspm.sweep.cluster import WARM_DURATION, WarmUp, batch_size, connect, run_batch
from pspm.sweep.spec import Run, _flatten, config_diff, parse_spec


@dataclass(frozen=True)
class ZMethod:
    """A method of ``pspm zwidth``.

    Attributes
    ----------
    name : str
        Its name in ``--methods`` and in the rows.
    method : str
        The sweep method that runs it (``pspm.sweep.METHODS``).
    doc : str
    trusted : bool
        Runs with ``master.friction_trusted`` = ``master.friction`` (PSPM counts the device's
        damping).
    overrides : tuple of (str, object)
        Config keys it sets.
    """

    name: str
    method: str
    doc: str
    trusted: bool = False
    overrides: tuple = ()


#: the methods of ``pspm zwidth``, by name
ZMETHODS = {
    "pd": ZMethod("pd", "pd", "the plain wall (PSPM off): passive only by the device's own damping b"),
    "pspm": ZMethod("pspm", "pspm", "the wall as PSPM's set-position (Algorithm 1, the held wall's own dissipation)"),
    "pspm-trusted": ZMethod("pspm-trusted", "pspm", "PSPM with master.friction_trusted = master.friction (it may "
                            "count the device's damping b)", trusted=True),
    "rkh": ZMethod("rkh", "tdpa", "the passivity observer and controller of Ryu, Kwon & Hannaford (tdpa.kind = "
                   "'rkh')", overrides=(("tdpa.kind", "rkh"),)),
}
DEFAULT_METHODS = ("pd", "pspm")
#: the default grid: K log-spaced over [K_LO, K_HI] x KT/(2b) of Colgate's B = 0 bound, B over
#: [-B_SPAN, B_SPAN] x b
K_LO, K_HI, K_N = 0.25, 4.0, 9
B_SPAN, B_N = 0.75, 7
#: bisection steps of the boundary per B (``refine``); each halves the bracket in log K
REFINE = 0

#: the standard excitation, in the wall's frame: depth of the hand's target behind the wall [m],
#: the chirp's amplitude [m] and frequencies [Hz], the phases' ends [s]
DEPTH, CHIRP_AMP, CHIRP_F0, CHIRP_F1 = 0.012, 0.0002, 1.0, 20.0
T_GRASP, T_IN, T_SETTLE, T_CHIRP, T_END = 0.3, 1.3, 2.0, 5.0, 7.5


def standard_excitation(x_w, side):
    """The operator's phases of a Z-width point: hold the device (0-0.3 s), push it in with a
    minimum-jerk reach to ``DEPTH`` behind the wall (to 1.3 s), hold (to 2 s), a chirp of the
    hand in contact (amplitude 0.2 mm, 1 to 20 Hz, to 5 s: small enough that the device stays in
    contact through the contact's resonance, so that the wall is the linear one of Colgate's analysis), then hold still in contact (to 7.5 s:
    ``wall_stable`` is judged over the last second).

    Parameters
    ----------
    x_w : float
        The wall's position [m].
    side : int
        +1: the wall blocks x > x_w; -1: x < x_w.

    Returns
    -------
    list of dict
        ``operator.phases``.
    """
    target = float(x_w) + side * DEPTH
    return [{"until": T_GRASP, "kind": "hold"},
            {"until": T_IN, "kind": "minjerk", "target": target},
            {"until": T_SETTLE, "kind": "hold"},
            {"until": T_CHIRP, "kind": "chirp", "amp": CHIRP_AMP, "freq": CHIRP_F0, "freq_end": CHIRP_F1},
            {"until": T_END, "kind": "hold"}]


#: the row metrics of a Z-width point
METRICS = ("passive", "passivity_margin_windowed", "passivity_tolerance", "damper_memory", "wall_stable", "K_displayed",
           "B_displayed", "fit_r2", "fit_rms", "fit_ticks", "wall_penetration_max", "wall_ybar_past_max")


def parse_range(text, key, *, log):
    """``lo:hi:n`` -> (lo, hi, n); ``ConfigError`` naming ``key`` when it is not one."""
    parts = str(text).split(":")
    try:
        if len(parts) != 3:
            raise ValueError
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise ConfigError(f"{key}: expected lo:hi:n (two numbers and a count), got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or n < 1 or (n > 1 and hi <= lo):
        raise ConfigError(f"{key}: expected finite lo < hi and n >= 1, got {text!r}")
    if log and lo <= 0:
        raise ConfigError(f"{key}: the stiffness is log-spaced: lo must be > 0, got {text!r}")
    return lo, hi, n


def parse_methods(text):
    """A comma-separated list of ``ZMETHODS`` names (``ConfigError`` naming ``--methods``)."""
    names = [m.strip() for m in (text.split(",") if isinstance(text, str) else text) if m.strip()]
    if not names:
        raise ConfigError(f"--methods: expected a comma-separated list of {', '.join(ZMETHODS)}")
    for m in names:
        if m not in ZMETHODS:
            raise ConfigError(f"--methods: unknown method {m!r}; known: {', '.join(ZMETHODS)}")
    if len(set(names)) != len(names):
        raise ConfigError(f"--methods: listed twice in {text!r}")
    return tuple(names)


def base_config(scenario, overrides=()):
    """The scenario resolved with ``overrides``: it must be a mode-wall one."""
    cfg = resolve(scenario, list(overrides) + [("pspm.allow_active", True)])
    if cfg["mode"] != "wall":
        raise ConfigError(f"scenario: pspm zwidth needs a mode = 'wall' scenario (e.g. haptic-wall), got mode "
                          f"{cfg['mode']!r}")
    return cfg


def device(cfg):
    """(b [N s/m], T [s]) of a resolved wall config: the device's viscous damping, the servo period."""
    f = cfg["master"]["friction"]
    return float(f[0] if isinstance(f, list) else f), 1.0 / float(cfg["servo_rate"])


def default_grid(cfg):
    """The default (K lo, hi, n), (B lo, hi, n) around Colgate's bound of ``cfg``'s device."""
    b, T = device(cfg)
    k0 = 2.0 * b / T
    return (K_LO * k0, K_HI * k0, K_N), (-B_SPAN * b, B_SPAN * b, B_N)


def zwidth_specs(scenario, methods, *, K, B, overrides=(), excitation="standard"):
    """One sweep SPEC per method: the grid ``K`` x ``B`` of a mode-wall scenario.

    Parameters
    ----------
    scenario : str
        A mode-wall scenario (name or TOML path).
    methods : sequence of str
        Names of ``ZMETHODS``.
    K, B : (float, float, int)
        ``wall.K`` [N/m] log-spaced and ``wall.B`` [N s/m] linearly spaced: (lo, hi, n).
    overrides : sequence of (str, object)
        Config keys set on every point (before the method's).
    excitation : str
        ``"standard"`` (``standard_excitation``, its duration) or ``"scenario"`` (the
        scenario's own operator phases and duration).

    Returns
    -------
    dict of str to pspm.sweep.spec.SweepSpec
    """
    if excitation not in ("standard", "scenario"):
        raise ConfigError(f"--excitation: expected 'standard' or 'scenario', got {excitation!r}")
    base = base_config(scenario, overrides)
    fixed = dict(overrides)
    fixed["pspm.allow_active"] = True
    if excitation == "standard":
        fixed["operator.phases"] = standard_excitation(base["wall"]["x"], base["wall"]["side"])
        fixed["duration"] = T_END
    specs = {}
    for name in methods:
        zm = ZMETHODS[name]
        st = dict(fixed, **dict(zm.overrides))
        if zm.trusted:
            st["master.friction_trusted"] = base["master"]["friction"]
        axes = {"wall.K": {"lo": K[0], "hi": K[1], "n": K[2], "scale": "log"}}
        axes["wall.B"] = {"lo": B[0], "hi": B[1], "n": B[2]} if B[2] > 1 else {"values": [float(B[0])]}
        data = {"description": f"pspm zwidth {scenario}: {name}", "scenario": scenario, "methods": [zm.method],
                "metrics": list(METRICS), "set": st, "axes": axes}
        specs[name] = parse_spec(data, source=f"pspm zwidth {scenario}")
    return specs


class _Executor:
    """The sweep's batch runner (``cluster.run_batch``) in this process, or on a local Dask
    cluster of ``workers`` processes (warmed up as a sweep's)."""

    def __init__(self, workers, stack, warm_cfgs):
        self.client = None
        self.workers = workers
        if workers > 1:
            self.client = stack.enter_context(connect(workers=workers))
            self.client.register_plugin(WarmUp(warm_cfgs, METRICS))

    def run(self, jobs, criteria):
        """The sweep rows of ``jobs``, a list of (label, base config, runs), in order."""
        names = ["wall.K", "wall.B"]
        if self.client is None:
            out = []
            for label, base, runs in jobs:
                out += run_batch(base, runs, METRICS, criteria, names)
            return out
        n = sum(len(r) for _, _, r in jobs)
        size = max(1, math.ceil(n / (4 * self.workers)))
        futs = [self.client.submit(run_batch, base, runs[i:i + size], METRICS, criteria, names, pure=False, retries=2)
                for _, base, runs in jobs for i in range(0, len(runs), size)]
        return [r for f in futs for r in f.result()]


def _point_run(spec, base, flat_base, K, B, point):
    """A ``Run`` of ``spec`` at (K, B) off its grid (a bisection's point)."""
    from pspm.sweep.methods import METHODS

    method = spec.methods[0]
    cfg = resolve(spec.scenario, spec.overrides((K, B), method), seed=spec.run_seeds(0)[0],
                  method=METHODS[method].resolve_as())
    return Run(point, 0, cfg["seed"], method, (K, B), config_diff(flat_base, cfg))


def run_zwidth(specs, *, refine=REFINE, workers=1, progress=True, echo=None):
    """Run the grids of ``specs`` (``zwidth_specs``), then ``refine`` bisection steps of the passive
    boundary at every B of every method.

    Parameters
    ----------
    specs : dict of str to SweepSpec
    refine : int
        Bisection steps per B (each one run per B and method, halving the bracket in log K).
    workers : int
        1: in this process; > 1: a local Dask cluster of that many processes.
    progress : bool
        Progress lines on stderr.
    echo : callable, optional
        Prints the progress lines (default: to stderr).

    Returns
    -------
    list of dict
        One row per run: ``method`` (the ``ZMETHODS`` name), ``wall_K`` [N/m], ``wall_B``
        [N s/m], ``refined`` (a bisection's run), ``passive`` (the windowed margin >= minus its
        round-off tolerance and the damper's memory, ``analysis.zwidth.damper_memory``), ``stable``
        (``wall_stable``) and the ``METRICS`` columns.
    """
    import contextlib
    import time

    from pspm.analysis.zwidth import bisect_next, passive_boundary

    say = echo or (lambda s: print(s, file=sys.stderr, flush=True))
    bases = {name: sp.base_config() for name, sp in specs.items()}
    grids = {name: list(sp.runs(bases[name])) for name, sp in specs.items()}
    crit = {name: dict(sp.criteria) for name, sp in specs.items()}
    n_grid = sum(len(r) for r in grids.values())
    t0 = time.perf_counter()
    rows = []
    with contextlib.ExitStack() as stack:
        warm = []
        for name, sp in specs.items():
            from pspm.sweep.spec import apply_diff

            c = apply_diff(bases[name], grids[name][0].diff)
            c["duration"] = WARM_DURATION
            warm.append((c, sp.methods[0]))
        ex = _Executor(workers, stack, warm)
        if progress:
            say(f"pspm zwidth: {n_grid} grid runs ({', '.join(specs)}), then {refine} bisection steps per B, on "
                f"{'this process' if workers <= 1 else f'{workers} Dask workers'}")
        # the grid, a method at a time (progress per method)
        for name in specs:
            rows += [_row(r, name, False) for r in ex.run([(name, bases[name], grids[name])], crit[name])]
            if progress:
                say(f"  grid {name}: {len(grids[name])} runs, {time.perf_counter() - t0:.1f} s")
        point = {name: len(g) for name, g in grids.items()}
        for step in range(refine):
            jobs = []
            for name, sp in specs.items():
                mine = [r for r in rows if r["method"] == name]
                flat = _flatten(bases[name])
                runs = []
                for bd in passive_boundary([r["wall_K"] for r in mine], [r["wall_B"] for r in mine],
                                           [r["passive"] for r in mine]):
                    k = bisect_next(bd)
                    if k is not None:
                        runs.append(_point_run(sp, bases[name], flat, k, bd.B, point[name]))
                        point[name] += 1
                if runs:
                    jobs.append((name, bases[name], runs))
            if not jobs:
                break
            for name, base, runs in jobs:
                rows += [_row(r, name, True) for r in ex.run([(name, base, runs)], crit[name])]
            if progress:
                say(f"  bisection {step + 1}/{refine}: {sum(len(j[2]) for j in jobs)} runs, "
                    f"{time.perf_counter() - t0:.1f} s")
    return rows


def _row(r, name, refined):
    """A Z-width row of a sweep row ``r``."""
    out = {"method": name, "wall_K": float(r["wall.K"]), "wall_B": float(r["wall.B"]), "refined": refined}
    margin, tol = r["passivity_margin_windowed"], r["passivity_tolerance"] + r["damper_memory"]
    out["passive"] = bool(np.isfinite(margin) and margin >= -tol)
    out["stable"] = bool(r["wall_stable"])
    for k in METRICS:
        if k not in ("passive", "wall_stable"):
            out[k] = r[k]
    out["margin"] = out.pop("passivity_margin_windowed")
    out["wall_s"] = r["wall_s"]
    return out
