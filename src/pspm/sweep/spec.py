"""The sweep SPEC: TOML loading, validation, the points, their seeds and their runs.

A SPEC names a base scenario with fixed overrides, the methods, axes over config keys and the
metrics to keep::

    scenario = "contact"   # base scenario (shipped name, or a path relative to the SPEC)
    methods = ["pspm", "pd"]   # any of pspm compare's: pspm, pd, tdpa, wave, tank
    seeds = 2              # runs per point and method, each with its own network seed
    samples = 0            # random draws per grid cell over the axes with a dist
    seed = 0               # root of the sweep's numpy SeedSequence
    metrics = ["stable", "passivity_margin", "tracking_rms", "settling_time"]
    [set]
    duration = 10.0
    [axes]
    "network.delay.max" = [0.3, 1.0, 2.0]                          # a list
    "master.K" = { lo = 50.0, hi = 300.0, n = 3, scale = "log" }   # a grid (lin or log)
    "network.loss" = { lo = 0.0, hi = 0.2, dist = "uniform" }      # draws (uniform, loguniform)
    "delay" = { keys = ["network.delay.min", "network.delay.max"], values = [0.0, 0.1] }

A key of a method's own table (``tdpa.*``, ``wave.*``, ``tank.*``) in ``[set]`` or ``[axes]``
reaches that method's runs only (as ``pspm compare``), and is an error if the method is not run.

Points are the grid's cells (list and grid axes, row-major in the order written) times
``samples`` draws; point p's draws come from ``SeedSequence(seed, spawn_key=(p, 0))`` and its
network seeds from ``SeedSequence(seed, spawn_key=(p, 1))``, so a point's runs do not depend on
which worker runs them, nor on any other point.  Every method runs with the same seeds at a point.
A run is (point, seed index, method).  Errors are ``ConfigError`` with one line naming the key.
"""
import copy
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from pspm.scenarios import SCHEMA, ConfigError, resolve, scenario_path
from pspm.scenarios.config import METHOD_TABLES
from pspm.sweep.methods import METHODS
from pspm.sweep.points import CRITERIA, DEFAULT_METRICS, ROW_METRICS

TOP_KEYS = ("description", "scenario", "methods", "seeds", "samples", "seed", "batch", "metrics", "set", "axes",
            "criteria", "plot")
AXIS_KEYS = ("keys", "values", "lo", "hi", "n", "scale", "dist")
SCALES = ("lin", "log")
DISTS = ("uniform", "loguniform")
PLOT_KEYS = ("x", "y", "metrics", "largest")
#: keys a sweep sets itself, per run
RESERVED = {"seed": "the sweep sets each run's seed (use `seeds` and `seed`)",
            "name": "the run's name is the scenario's"}
#: names a row already uses for its own columns
ROW_KEYS = ("point", "seed_index", "seed", "method", "wall_s")


@dataclass(frozen=True)
class Axis:
    """One axis of a sweep.

    Attributes
    ----------
    name : str
        Its column in the rows (a config key, or a label when ``keys`` is given).
    keys : tuple of str
        The config keys (dotted) it sets, all to the same value.
    kind : str
        ``"list"``, ``"grid"`` (``values`` spaced ``scale`` from lo to hi) or ``"draw"``.
    values : tuple
        The values of a list or grid axis (empty for draws).
    lo, hi : float or None
        Range of a grid or draw axis.
    scale : str or None
        ``"lin"`` or ``"log"`` (grid).
    dist : str or None
        ``"uniform"`` or ``"loguniform"`` (draw).
    """

    name: str
    keys: tuple
    kind: str
    values: tuple = ()
    lo: float | None = None
    hi: float | None = None
    scale: str | None = None
    dist: str | None = None

    def to_dict(self):
        d = {"keys": list(self.keys), "kind": self.kind}
        if self.kind != "draw":
            d["values"] = list(self.values)
        if self.kind != "list":
            d.update(lo=self.lo, hi=self.hi)
            d.update({"scale": self.scale} if self.kind == "grid" else {"dist": self.dist})
        return d

    @property
    def dtype(self):
        """Column type of the axis in the rows: bool, int, float or str."""
        if self.kind != "list":
            return "float"
        vs = self.values
        if all(isinstance(v, bool) for v in vs):
            return "bool"
        if all(isinstance(v, int) and not isinstance(v, bool) for v in vs):
            return "int"
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vs):
            return "float"
        return "str"


@dataclass(frozen=True)
class Run:
    """One run of a sweep: ``(point, seed_index, method)`` with what the worker needs."""

    point: int
    seed_index: int
    seed: int
    method: str
    values: tuple          # the axis values of the point (in the order of the axes)
    diff: tuple            # (set items, removed keys) turning the base config into this run's


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep SPEC (see the module docstring for the TOML form).

    Attributes
    ----------
    source : str
        The SPEC file.
    scenario : str
        Path of the base scenario's TOML file.
    methods : tuple of str
        Keys of ``METHODS``.
    seeds : int
        Runs per point and method.
    samples : int
        Draws per grid cell (0: no draw axes).
    seed : int
        Root entropy of the sweep's ``SeedSequence``.
    batch : int
        Runs per Dask task (0: chosen from the number of runs and workers).
    metrics : tuple of str
        Keys of ``ROW_METRICS``.
    set : tuple of (str, object)
        Fixed overrides (dotted config keys).
    axes : tuple of Axis
    criteria : dict
        ``band`` [m], ``hold`` [s], ``passive_tol`` [J] of the row metrics.
    plot : dict
        Defaults of ``pspm sweep plot``: ``x``, ``y``, ``metrics``, ``largest``.
    description : str
    """

    source: str
    scenario: str
    methods: tuple
    seeds: int
    samples: int
    seed: int
    batch: int
    metrics: tuple
    set: tuple
    axes: tuple
    criteria: dict = field(default_factory=dict)
    plot: dict = field(default_factory=dict)
    description: str = ""

    @property
    def grid_axes(self):
        return tuple(a for a in self.axes if a.kind != "draw")

    @property
    def draw_axes(self):
        return tuple(a for a in self.axes if a.kind == "draw")

    @property
    def grid_shape(self):
        return tuple(len(a.values) for a in self.grid_axes)

    @property
    def n_points(self):
        return math.prod(self.grid_shape) * max(1, self.samples)

    @property
    def n_runs(self):
        return self.n_points * self.seeds * len(self.methods)

    def point_values(self, p):
        """The axis values of point ``p`` (a tuple in the order of ``axes``)."""
        cell = p // max(1, self.samples)
        idx = np.unravel_index(cell, self.grid_shape) if self.grid_shape else ()
        grid = iter(a.values[int(i)] for a, i in zip(self.grid_axes, idx, strict=True))
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(p, 0)))
        out = []
        for a in self.axes:
            if a.kind != "draw":
                out.append(next(grid))
            elif a.dist == "uniform":
                out.append(float(rng.uniform(a.lo, a.hi)))
            else:
                out.append(float(np.exp(rng.uniform(np.log(a.lo), np.log(a.hi)))))
        return tuple(out)

    def run_seeds(self, p):
        """The network seeds of point ``p``'s runs (``seeds`` non-negative ints)."""
        ss = np.random.SeedSequence(self.seed, spawn_key=(p, 1))
        return [int(s) for s in ss.generate_state(self.seeds, dtype=np.uint32)]

    def overrides(self, values, method):
        """The overrides of one run: ``set``, then the axes, then the method's; a key of a method's
        own table (``tdpa.*``, ``wave.*``, ``tank.*``) reaches that method's runs only."""
        items = list(self.set)
        for a, v in zip(self.axes, values, strict=True):
            items += [(k, v) for k in a.keys]
        items = [(k, v) for k, v in items if _table_of(k) in (None, METHODS[method].table)]
        return items + list(METHODS[method].overrides)

    def base_config(self):
        """The scenario resolved with the ``set`` keys of no method's table (the runs are diffs
        of it)."""
        return resolve(self.scenario, [(k, v) for k, v in self.set if _table_of(k) is None])

    def runs(self, base=None):
        """Resolve and validate every run; yields ``Run`` (``ConfigError`` names the point)."""
        base = self.base_config() if base is None else base
        flat_base = _flatten(base)
        for p in range(self.n_points):
            values = self.point_values(p)
            for j, s in enumerate(self.run_seeds(p)):
                for m in self.methods:
                    try:
                        cfg = resolve(self.scenario, self.overrides(values, m), seed=s,
                                      method=METHODS[m].resolve_as())
                    except ConfigError as exc:
                        at = ", ".join(f"{a.name} = {v!r}" for a, v in zip(self.axes, values, strict=True))
                        raise ConfigError(f"point {p} ({at}; method {m}): {exc}") from None
                    yield Run(p, j, s, m, values, config_diff(flat_base, cfg))

    def to_dict(self):
        """The resolved SPEC as JSON-ready data (written as ``spec.json``)."""
        return {"source": self.source, "description": self.description, "scenario": self.scenario,
                "methods": list(self.methods), "seeds": self.seeds, "samples": self.samples, "seed": self.seed,
                "batch": self.batch, "metrics": list(self.metrics), "set": {k: v for k, v in self.set},
                "axes": {a.name: a.to_dict() for a in self.axes}, "criteria": dict(self.criteria),
                "plot": dict(self.plot), "points": self.n_points, "runs": self.n_runs}


def _table_of(key):
    """The method whose own config table holds ``key`` (``tdpa.*``, ...), or None."""
    return METHOD_TABLES.get(key.split(".", 1)[0])


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_diff(flat_base, cfg):
    """(items set, keys removed) turning a resolved base config (flattened) into ``cfg``."""
    flat = _flatten(cfg)
    items = tuple((k, v) for k, v in flat.items() if k not in flat_base or flat_base[k] != v)
    removed = tuple(k for k in flat_base if k not in flat)
    return items, removed


def apply_diff(base, diff):
    """The run config: a copy of the resolved ``base`` with ``diff`` (``config_diff``) applied."""
    cfg = copy.deepcopy(base)
    items, removed = diff
    for k, v in items:
        d = cfg
        *parents, last = k.split(".")
        for q in parents:
            d = d.setdefault(q, {})
        d[last] = copy.deepcopy(v)
    for k in removed:
        d = cfg
        *parents, last = k.split(".")
        for q in parents:
            d = d[q]
        del d[last]
    return cfg


def spec_names():
    """Names of the SPECs shipped with pspm (``pspm sweep NAME``), sorted."""
    return sorted(p.name[:-5] for p in resources.files("pspm.sweep.specs").iterdir() if p.name.endswith(".toml"))


def spec_path(name_or_path):
    """Path of a shipped SPEC by name, or of a TOML file."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    res = resources.files("pspm.sweep.specs") / f"{name_or_path}.toml"
    if p.suffix != ".toml" and res.is_file():       # a shipped name (even if DIR of that name exists)
        return Path(str(res))
    if p.suffix == ".toml":
        raise ConfigError(f"sweep spec {str(name_or_path)!r} does not exist")
    raise ConfigError(f"unknown sweep spec {str(name_or_path)!r}; shipped: {', '.join(spec_names())}")


def _int(key, v, lo):
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{key}: expected an integer, got {v!r}")
    if v < lo:
        raise ConfigError(f"{key}: must be >= {lo}, got {v}")
    return v


def _num(key, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{key}: expected a finite number, got {v!r}")
    return float(v)


def _config_key(where, k):
    if not isinstance(k, str) or k not in SCHEMA:
        near = [q for q in SCHEMA if isinstance(k, str) and q.rsplit(".", 1)[-1] == k.rsplit(".", 1)[-1]]
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise ConfigError(f"{where}: unknown config key {k!r}{hint}")
    if k in RESERVED:
        raise ConfigError(f"{where}: {k!r} cannot be set: {RESERVED[k]}")
    return k


def _axis_tables(d, prefix=""):
    """(name, spec) of every axis of [axes]: quoted dotted names or nested tables."""
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict) and not (set(v) & set(AXIS_KEYS)):
            yield from _axis_tables(v, name + ".")
        else:
            yield name, v


def _axis(name, v):
    where = f"axes.{name}"
    if isinstance(v, list):
        v = {"values": v}
    if not isinstance(v, dict):
        raise ConfigError(f"{where}: expected a list of values or a table {{lo, hi, n, scale}} / {{lo, hi, dist}}")
    bad = set(v) - set(AXIS_KEYS)
    if bad:
        raise ConfigError(f"{where}: unknown key {sorted(bad)[0]!r}; allowed: {', '.join(AXIS_KEYS)}")
    keys = v.get("keys", [name])
    if not isinstance(keys, list) or not keys:
        raise ConfigError(f"{where}.keys: expected a non-empty list of config keys")
    keys = tuple(_config_key(f"{where}.keys" if "keys" in v else where, k) for k in keys)
    if "values" in v:
        extra = set(v) - {"values", "keys"}
        if extra:
            raise ConfigError(f"{where}: 'values' excludes {sorted(extra)[0]!r}")
        vals = v["values"]
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"{where}: expected a non-empty list of values")
        if not all(isinstance(x, (bool, int, float, str)) for x in vals):
            raise ConfigError(f"{where}: values must be numbers, booleans or strings, got {vals!r}")
        ax = Axis(name, keys, "list", values=tuple(vals))
        if ax.dtype == "str" and not all(isinstance(x, str) for x in vals):
            raise ConfigError(f"{where}: values must be all numbers, all booleans or all strings, got {vals!r}")
        return ax
    for k in ("lo", "hi"):
        if k not in v:
            raise ConfigError(f"{where}: needs 'lo' and 'hi' (and 'n' for a grid or 'dist' for draws)")
    lo, hi = _num(f"{where}.lo", v["lo"]), _num(f"{where}.hi", v["hi"])
    if ("n" in v) == ("dist" in v):
        raise ConfigError(f"{where}: give either 'n' (a grid) or 'dist' (random draws)")
    if "dist" in v:
        if "scale" in v:
            raise ConfigError(f"{where}.scale: only for a grid (with 'n'); draws use 'dist'")
        dist = v["dist"]
        if dist not in DISTS:
            raise ConfigError(f"{where}.dist: must be one of {', '.join(map(repr, DISTS))}, got {dist!r}")
        if hi < lo:
            raise ConfigError(f"{where}.hi: must be >= lo ({lo:g}), got {hi:g}")
        if dist == "loguniform" and lo <= 0:
            raise ConfigError(f"{where}.lo: must be > 0 for dist = 'loguniform', got {lo:g}")
        return Axis(name, keys, "draw", lo=lo, hi=hi, dist=dist)
    n = _int(f"{where}.n", v["n"], 1)
    scale = v.get("scale", "lin")
    if scale not in SCALES:
        raise ConfigError(f"{where}.scale: must be one of {', '.join(map(repr, SCALES))}, got {scale!r}")
    if n > 1 and hi <= lo:
        raise ConfigError(f"{where}.hi: must be > lo ({lo:g}) for n > 1, got {hi:g}")
    if scale == "log" and lo <= 0:
        raise ConfigError(f"{where}.lo: must be > 0 for scale = 'log', got {lo:g}")
    vals = np.geomspace(lo, hi, n) if scale == "log" else np.linspace(lo, hi, n)
    return Axis(name, keys, "grid", values=tuple(float(x) for x in vals), lo=lo, hi=hi, scale=scale)


def _flat_set(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat_set(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def parse_spec(data, *, source="<spec>", base_dir="."):
    """Validate a SPEC's TOML data (a dict) and return the ``SweepSpec`` (no run resolved yet)."""
    bad = set(data) - set(TOP_KEYS)
    if bad:
        raise ConfigError(f"unknown sweep spec key {sorted(bad)[0]!r}; allowed: {', '.join(TOP_KEYS)}")
    if "scenario" not in data:
        raise ConfigError("scenario: required (a shipped scenario name or a TOML path)")
    sc = data["scenario"]
    if not isinstance(sc, str):
        raise ConfigError(f"scenario: expected a name or a path, got {sc!r}")
    rel = Path(base_dir) / sc
    scenario = str((rel if sc.endswith(".toml") and rel.is_file() else scenario_path(sc)).resolve())
    methods = data.get("methods", ["pspm"])
    if not isinstance(methods, list) or not methods:
        raise ConfigError("methods: expected a non-empty list of names")
    for m in methods:
        if m not in METHODS:
            raise ConfigError(f"methods: unknown method {m!r}; known: {', '.join(METHODS)}")
    if len(set(methods)) != len(methods):
        raise ConfigError(f"methods: listed twice in {methods!r}")
    seeds = _int("seeds", data.get("seeds", 1), 1)
    samples = _int("samples", data.get("samples", 0), 0)
    seed = _int("seed", data.get("seed", 0), 0)
    batch = _int("batch", data.get("batch", 0), 0)
    metrics = data.get("metrics", list(DEFAULT_METRICS))
    if not isinstance(metrics, list) or not metrics:
        raise ConfigError("metrics: expected a non-empty list of names")
    for m in metrics:
        if m not in ROW_METRICS:
            raise ConfigError(f"metrics: unknown metric {m!r}; known: {', '.join(ROW_METRICS)}")
    if len(set(metrics)) != len(metrics):
        raise ConfigError(f"metrics: listed twice in {metrics!r}")
    method_keys = {k for m in methods for k, _ in METHODS[m].overrides}
    tables = {METHODS[m].table for m in methods}

    def _owned(where, k):
        owner = _table_of(k)
        if owner is not None and owner not in tables:
            raise ConfigError(f"{where}: a key of method {owner!r}, which the sweep does not run (methods: "
                              f"{', '.join(methods)})")
    st = data.get("set", {})
    if not isinstance(st, dict):
        raise ConfigError("set: expected a table of config keys")
    fixed = []
    for k, v in _flat_set(st):
        _config_key(f"set.{k}", k)
        _owned(f"set.{k}", k)
        if k in method_keys:
            raise ConfigError(f"set.{k}: set by the methods ({', '.join(methods)})")
        fixed.append((k, v))
    ax = data.get("axes", {})
    if not isinstance(ax, dict) or not ax:
        raise ConfigError("axes: expected a table of at least one axis")
    axes, seen = [], {}
    for name, v in _axis_tables(ax):
        a = _axis(name, v)
        if a.name in ROW_KEYS or a.name in ROW_METRICS:
            raise ConfigError(f"axes.{a.name}: the name is a row column already")
        for k in a.keys:
            _owned(f"axes.{name}", k)
            if k in method_keys:
                raise ConfigError(f"axes.{name}: {k!r} is set by the methods ({', '.join(methods)})")
            if k in seen:
                raise ConfigError(f"axes.{name}: {k!r} is varied by axes.{seen[k]} already")
            if k in dict(fixed):
                raise ConfigError(f"axes.{name}: {k!r} is fixed in [set] too")
            seen[k] = name
        axes.append(a)
    draws = [a for a in axes if a.kind == "draw"]
    if draws and samples == 0:
        raise ConfigError(f"samples: axes.{draws[0].name} is a random draw: set samples >= 1")
    if samples and not draws:
        raise ConfigError(f"samples: {samples} draws but no axis has a 'dist'")
    crit = data.get("criteria", {})
    if not isinstance(crit, dict):
        raise ConfigError("criteria: expected a table")
    criteria = {k: d for k, (d, _) in CRITERIA.items()}
    for k, v in crit.items():
        if k not in CRITERIA:
            raise ConfigError(f"criteria: unknown key {k!r}; allowed: {', '.join(CRITERIA)}")
        criteria[k] = _num(f"criteria.{k}", v)
        if criteria[k] < 0:
            raise ConfigError(f"criteria.{k}: must be >= 0, got {v!r}")
    plot = data.get("plot", {})
    if not isinstance(plot, dict):
        raise ConfigError("plot: expected a table")
    names = [a.name for a in axes]
    for k, v in plot.items():
        if k not in PLOT_KEYS:
            raise ConfigError(f"plot: unknown key {k!r}; allowed: {', '.join(PLOT_KEYS)}")
        if k in ("x", "y", "largest") and v not in names:
            raise ConfigError(f"plot.{k}: not an axis: {v!r}; axes: {', '.join(names)}")
        if k == "metrics" and (not isinstance(v, list) or not set(v) <= set(metrics)):
            raise ConfigError(f"plot.metrics: expected a list of the kept metrics ({', '.join(metrics)})")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError("description: expected a string")
    return SweepSpec(source=source, scenario=scenario, methods=tuple(methods), seeds=seeds, samples=samples,
                     seed=seed, batch=batch, metrics=tuple(metrics), set=tuple(fixed), axes=tuple(axes),
                     criteria=criteria, plot=dict(plot), description=desc)


def load_spec(name_or_path):
    """Load and validate a SPEC (shipped name or TOML path); returns a ``SweepSpec``.

    The runs' configs are validated by ``SweepSpec.runs`` (``pspm sweep`` does it before any
    file is written or any worker started).
    """
    path = spec_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"sweep spec {str(path)!r}: invalid TOML: {exc}") from None
    return parse_spec(data, source=str(path.resolve()), base_dir=path.parent)
