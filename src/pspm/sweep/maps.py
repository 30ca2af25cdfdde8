"""Robustness maps as data: a sweep's rows reduced to grids over two axes, per method.

``cell_means``: a metric's mean per (x, y) cell over everything else (seeds, the other axes,
draws); a bool metric's mean is the fraction of runs where it holds, a float's is the mean of its
non-NaN values (NaN when none).  ``largest_ok``: per (x, y) cell, the largest value of a third
axis up to which every run is ``stable`` and ``passive`` (all the smaller values too): e.g. the
stiffest VE wall the display renders passively and stably (``ve-wall``).  Axes with random
draws are binned (``BINS`` bins, log-spaced for ``loguniform``).  Pure numpy; the figures are
drawn by ``pspm.plotting.sweep``.
"""
from dataclasses import dataclass

import numpy as np

from pspm.scenarios import ConfigError

BINS = 12
#: the maps drawn when neither the CLI nor the SPEC names any (when kept)
DEFAULT_MAPS = ("stable", "passivity_margin", "tracking_rms", "settling_time")


@dataclass(frozen=True)
class Map:
    """One heatmap: ``z[j, i]`` at x = ``x[i]``, y = ``y[j]`` (cell centres; NaN where empty).

    Attributes
    ----------
    x_name, y_name : str
        Axis names.
    x, y : ndarray
        Cell centres (axis values, or bin centres for draw axes).
    x_log, y_log : bool
        Log-spaced axes.
    z : ndarray, shape (len(y), len(x))
    label : str
        What z is (with its unit).
    method : str
    z_log : bool
        z is best shown on a log scale (the values of a log-spaced axis).
    """

    x_name: str
    y_name: str
    x: np.ndarray
    y: np.ndarray
    x_log: bool
    y_log: bool
    z: np.ndarray
    label: str
    method: str
    z_log: bool = False


def _axis(spec, name):
    axes = spec["axes"]
    if name not in axes:
        raise ConfigError(f"not an axis of the sweep: {name!r}; axes: {', '.join(axes)}")
    return axes[name]


def _cells(ax, values):
    """(cell centres, cell index of each value, log-spaced)."""
    values = np.asarray(values)
    if ax["kind"] != "draw":
        centres = list(ax["values"])
        index = {v: i for i, v in enumerate(centres)}
        idx = np.array([index[v] for v in values.tolist()], int)
        log = ax.get("scale") == "log"
        try:
            centres = np.asarray(centres, float)
        except (TypeError, ValueError):
            centres = np.arange(len(centres), dtype=float)        # strings: by position
        return centres, idx, log
    log = ax["dist"] == "loguniform"
    lo, hi = ax["lo"], ax["hi"]
    edges = np.geomspace(lo, hi, BINS + 1) if log else np.linspace(lo, hi, BINS + 1)
    centres = np.sqrt(edges[1:] * edges[:-1]) if log else 0.5 * (edges[1:] + edges[:-1])
    idx = np.clip(np.searchsorted(edges, values.astype(float), side="right") - 1, 0, BINS - 1)
    return centres, idx, log


def _columns(table, names):
    return {n: np.asarray(table.column(n).to_pylist(), dtype=object) for n in names}


def _methods(table, methods):
    have = list(dict.fromkeys(table.column("method").to_pylist()))
    if not methods:
        return have
    for m in methods:
        if m not in have:
            raise ConfigError(f"--method: no rows of method {m!r}; the rows have {', '.join(have)}")
    return list(methods)


def cell_means(table, spec, x, y, metric, *, methods=None, unit=""):
    """The mean of ``metric`` per (x, y) cell and method: a list of ``Map``.

    Parameters
    ----------
    table : pyarrow.Table
        The rows (``pspm.sweep.store.read_rows``).
    spec : dict
        The resolved SPEC (``spec.json``'s ``spec``).
    x, y : str
        Axis names.
    metric : str
        A kept metric.
    methods : sequence of str, optional
        Methods to map (default: every method of the rows).
    unit : str
        The metric's unit, for the label.
    """
    if metric not in table.column_names:
        raise ConfigError(f"--metric: {metric!r} is not kept by this sweep; kept: {', '.join(spec['metrics'])}")
    ax, ay = _axis(spec, x), _axis(spec, y)
    cols = _columns(table, [x, y, metric, "method"])
    xs, ix, xlog = _cells(ax, cols[x])
    ys, iy, ylog = _cells(ay, cols[y])
    is_bool = str(table.schema.field(metric).type) == "bool"
    val = np.array([np.nan if v is None else float(v) for v in cols[metric]])
    out = []
    for m in _methods(table, methods):
        sel = cols["method"] == m
        ok = sel & ~np.isnan(val)
        s = np.zeros((len(ys), len(xs)))
        c = np.zeros((len(ys), len(xs)))
        np.add.at(s, (iy[ok], ix[ok]), val[ok])
        np.add.at(c, (iy[ok], ix[ok]), 1.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            z = np.where(c > 0, s / np.maximum(c, 1), np.nan)
        label = (f"fraction of runs {metric}" if is_bool else f"{metric}" + (f" [{unit}]" if unit else "")
                 + " (mean)")
        out.append(Map(x, y, xs, ys, xlog, ylog, z, label, m))
    return out


def largest_ok(table, spec, x, y, key, *, methods=None):
    """Per (x, y) cell and method, the largest value v of axis ``key`` such that every run at
    ``key`` <= v is ``stable`` and ``passive`` (NaN if the smallest already fails): a list of
    ``Map``."""
    for need in ("stable", "passive"):
        if need not in table.column_names:
            raise ConfigError(f"--largest: needs the metric {need!r} kept by the sweep")
    ak = _axis(spec, key)
    if ak["kind"] == "draw":
        raise ConfigError(f"--largest: {key!r} must be a list or grid axis, not random draws")
    if key in (x, y):
        raise ConfigError(f"--largest: {key!r} is on the map already (--x/--y)")
    ax, ay = _axis(spec, x), _axis(spec, y)
    cols = _columns(table, [x, y, key, "stable", "passive", "method"])
    xs, ix, xlog = _cells(ax, cols[x])
    ys, iy, ylog = _cells(ay, cols[y])
    ks, ik, _ = _cells(ak, cols[key])
    good = np.array([bool(a) and bool(b) for a, b in zip(cols["stable"], cols["passive"], strict=True)])
    out = []
    for m in _methods(table, methods):
        sel = cols["method"] == m
        runs = np.zeros((len(ys), len(xs), len(ks)))
        bad = np.zeros((len(ys), len(xs), len(ks)))
        np.add.at(runs, (iy[sel], ix[sel], ik[sel]), 1.0)
        np.add.at(bad, (iy[sel], ix[sel], ik[sel]), (~good[sel]).astype(float))
        order = np.argsort(ks)
        z = np.full((len(ys), len(xs)), np.nan)
        for j in range(len(ys)):
            for i in range(len(xs)):
                for k in order:
                    if runs[j, i, k] == 0:
                        continue
                    if bad[j, i, k] > 0:
                        break
                    z[j, i] = ks[k]
        out.append(Map(x, y, xs, ys, xlog, ylog, z, f"largest {key} stable and passive", m,
                       z_log=ak.get("scale") == "log"))
    return out


def read_maps(out, *, x=None, y=None, metrics=None, methods=None, largest=None):
    """The maps of a sweep directory (``pspm sweep plot``): ``(title, [(name, [Map, ...]), ...])``,
    one figure per name (``largest-<axis>`` or a metric), one ``Map`` per method.

    ``x``, ``y`` default to the SPEC's ``[plot]`` table or its first two axes; ``metrics`` to the
    SPEC's ``plot.metrics`` or ``DEFAULT_MAPS`` (those kept); with ``largest`` (or the SPEC's
    ``plot.largest`` when no metric is given) the map is ``largest_ok``.
    """
    from pathlib import Path

    from pspm.sweep import store
    from pspm.sweep.points import ROW_METRICS

    saved = store.read_spec(out)
    if saved is None:
        raise ConfigError(f"{out}: not a sweep directory (no {store.SPEC_FILE})")
    spec = saved["spec"]
    table = store.read_rows(out)
    if table.num_rows == 0:
        raise ConfigError(f"{out}: holds no rows yet")
    plot = spec.get("plot", {})
    names = list(spec["axes"])
    x = x or plot.get("x") or names[0]
    rest = [n for n in names if n != x]
    y = y or plot.get("y") or (rest[0] if rest else None)
    if y is None:
        raise ConfigError("--y: the sweep varies one axis only; a map needs two")
    if x == y:
        raise ConfigError(f"--y: the same axis as --x ({x!r})")
    if largest is None and not metrics:
        largest = plot.get("largest")
    title = spec.get("description") or Path(spec.get("source", "")).name
    figures = []
    if largest:
        figures.append((f"largest-{largest}", largest_ok(table, spec, x, y, largest, methods=methods)))
        if not metrics:
            return title, figures
    metrics = metrics or plot.get("metrics") or [m for m in DEFAULT_MAPS if m in spec["metrics"]]
    for metric in metrics:
        unit = ROW_METRICS[metric].unit if metric in ROW_METRICS else ""
        figures.append((metric, cell_means(table, spec, x, y, metric, methods=methods, unit=unit)))
    return title, figures
