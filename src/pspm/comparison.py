"""``pspm compare``'s parts: one scenario, several coupling methods, identical traces.

Every method runs the same robots, gains, servo and packet rates, operator script, walls and the
same channel realisation (the schedules depend only on the config's seed and network keys, never
on the method: ``sim.model.schedules``).  ``resolve_methods`` resolves and validates every
method's config first (bad input: one ``ConfigError`` line, nothing written), ``run_method``
simulates one and times its compiled loop; ``pspm.api.compare`` runs them and its
``Comparison.save`` writes ``DIR/METHOD/`` (the run contract with ``"method"``), ``DIR/compare.csv``
(``write_table_csv``), ``DIR/compare.md`` (``table_markdown``, ``legend_markdown``) and
``DIR/compare.png``.  Used by ``pspm.api`` (behind
``pspm compare`` and the comparison section of ``pspm reproduce``) and ``pspm bench``; may import
every layer below it.
"""
import time
from pathlib import Path

from pspm.coupling import METHODS

__all__ = ["DEFAULT_METHODS", "HAPTIC_METHODS", "WALL_METHODS", "core_time", "default_methods", "legend_markdown", "method_metrics", "parse_methods", "resolve_methods",
           "run_method", "table_markdown", "write_table_csv"]
#: every method of the registry, in its order
DEFAULT_METHODS = tuple(METHODS)
#: the methods that apply to a servo-rate wall (mode wall: one device, no network, no side 2): the
#: plain wall, PSPM, and tdpa as Ryu, Kwon & Hannaford's PO/PC at the wall's port (labelled rkh)
WALL_METHODS = ("pd", "pspm", "tdpa")
#: keys a method gets on a wall before the user's (tdpa on a wall is RKH's)
WALL_OVERRIDES = {"tdpa": (("tdpa.kind", "rkh"),)}
#: the methods that apply to haptic mode (the device and the VE's proxy, Sec. IV): PSPM, pd, and
#: tdpa as RKH's PO/PC at the device port (labelled rkh); the point proxy or a MuJoCo VE
HAPTIC_METHODS = tuple(m for m in METHODS if METHODS[m].haptic)
#: keys a method gets in haptic mode before the user's (tdpa there is RKH's)
HAPTIC_OVERRIDES = {"tdpa": (("tdpa.kind", "rkh"),)}
#: mode -> (the methods that apply, their keys before the user's); teleoperation: every method
MODE_METHODS = {"wall": (WALL_METHODS, WALL_OVERRIDES), "haptic": (HAPTIC_METHODS, HAPTIC_OVERRIDES)}
#: what a mode is, for the refusal of a method that does not apply
_MODE_WHAT = {"wall": "a servo-rate wall: one device, no network, no side 2",
              "haptic": "the device and the VE's proxy of Sec. IV"}


def parse_methods(text, *, key="--methods"):
    """'pspm,pd,...' -> tuple of method names (validated: known, no repeats, at least one); None:
    ``DEFAULT_METHODS``.  ``key``: the option named by the errors."""
    from pspm.scenarios import ConfigError

    if text is None:
        return DEFAULT_METHODS
    names = tuple(m.strip() for m in str(text).split(",") if m.strip())
    if not names:
        raise ConfigError(f"{key}: expected a comma-separated list, e.g. pspm,pd,tdpa,wave,tank")
    for m in names:
        if m not in METHODS:
            raise ConfigError(f"{key}: unknown method {m!r}; known: {', '.join(METHODS)}")
    dup = sorted({m for m in names if names.count(m) > 1})
    if dup:
        raise ConfigError(f"{key}: {dup[0]!r} given twice")
    return names


def _key(item):
    from pspm.scenarios import parse_override

    return (parse_override(item) if isinstance(item, str) else item)[0]


def scenario_mode(scenario, overrides=(), seed=None):
    """The ``mode`` of ``scenario`` with ``overrides`` (a method's own keys left out)."""
    from pspm.coupling import METHOD_TABLES
    from pspm.scenarios import resolve

    ov = [item for item in overrides if _key(item).split(".", 1)[0] not in METHOD_TABLES]
    return resolve(scenario, [*ov, ("pspm.allow_active", True)], seed=seed)["mode"]


def default_methods(mode):
    """The methods ``pspm compare`` runs when none are named: every method, on a wall
    ``WALL_METHODS``, in haptic mode ``HAPTIC_METHODS``."""
    return MODE_METHODS[mode][0] if mode in MODE_METHODS else DEFAULT_METHODS


def resolve_methods(scenario, methods, overrides=(), seed=None, *, key="--methods"):
    """{method: resolved config}: the scenario with the overrides, each method's own table keys
    routed to it alone (a key of a method not compared is an error) and the method's own
    settings (``pd``: pspm.enabled = false) last.  On a wall (mode wall) only ``WALL_METHODS``
    apply, in haptic mode ``HAPTIC_METHODS`` (another is a ``ConfigError`` naming ``key``), tdpa
    with ``tdpa.kind = "rkh"`` in both; haptic mode with the point proxy or a MuJoCo VE."""
    from pspm.coupling import METHOD_TABLES
    from pspm.scenarios import ConfigError, resolve

    mode = scenario_mode(scenario, overrides, seed)
    allowed, first_keys = MODE_METHODS.get(mode, (DEFAULT_METHODS, {}))
    for m in methods:
        if m not in allowed:
            raise ConfigError(f"{key}: method {m!r} does not apply to mode {mode!r} ({_MODE_WHAT[mode]}); allowed "
                              f"there: {', '.join(allowed)} (tdpa as tdpa.kind = 'rkh')")

    owner = {}
    for item in overrides:
        table = _key(item).split(".", 1)[0]
        if table in METHOD_TABLES:
            m = METHOD_TABLES[table]
            if m not in methods:
                raise ConfigError(f"{_key(item)}: a key of method {m!r}, which is not compared "
                                  f"(--methods {','.join(methods)})")
            owner[id(item)] = m
    cfgs = {}
    for m in methods:
        ov = [item for item in overrides if owner.get(id(item), m) == m]
        first = list(first_keys.get(m, ()))
        cfgs[m] = resolve(scenario, [*first, *ov, *METHODS[m].overrides], seed=seed, method=m)
    return cfgs


def core_time(cfg, method, repeat=3):
    """Best wall time [s] of the compiled loop of ``method`` on ``cfg`` without logs (after a
    warm-up run: compile or cache load); a MuJoCo VE, which steps its world in Python and runs
    with its logs only: the whole driver's (``sim.mujoco_ve``: the device's compiled chunks,
    MuJoCo's substeps and the audit), as ``pspm bench`` times ``mj-box``."""
    from pspm.sim import engine, run

    if cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":
        best = float("inf")
        for i in range(max(1, repeat) + 1):
            t0 = time.perf_counter()
            run.simulate(cfg, method)
            if i:                    # the first: compile or cache load
                best = min(best, time.perf_counter() - t0)
        return best
    if cfg["mode"] == "wall":        # the wall's own driver: a fresh state each run (it mutates it)
        from pspm.sim import wall

        best = float("inf")
        for i in range(max(1, repeat) + 1):
            P, D = wall.build(cfg, method)
            t0 = time.perf_counter()
            wall.wall_ticks(P, D, False)
            if i:                    # the first: compile or cache load
                best = min(best, time.perf_counter() - t0)
        return best
    args, _ = run.prepare(cfg, method)
    engine.run_loop(*args, False)
    best = float("inf")
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        engine.run_loop(*args, False)
        best = min(best, time.perf_counter() - t0)
    return best


def run_method(cfg, method, *, repeat=3):
    """(Result, metrics) of one method: simulated with logs, its core timed, its metrics."""
    from pspm.sim import simulate

    res = simulate(cfg, method)
    return res, method_metrics(res, core_time(cfg, method, repeat))


def method_metrics(res, core_seconds=None):
    """The metrics of a run of a named method (summary.json of ``pspm compare``'s ``DIR/METHOD/``):
    its comparison row, its core time [s] (None: not timed), the network's statistics, the
    saturated ticks, and PSPM's metrics (pspm, pd) or the method's own totals."""
    from pspm.analysis import compute_metrics
    from pspm.analysis.compare import compare_metrics, wall_compare_metrics

    cost = None if core_seconds is None else 1e6 * core_seconds / len(res.t)
    row = (wall_compare_metrics if res.config["mode"] == "wall" else compare_metrics)(res, cost_per_tick_us=cost)
    metrics = {"compare": row, "core_seconds": core_seconds, "network": res.network,
               "saturated_ticks1": res.saturated_ticks[0], "saturated_ticks2": res.saturated_ticks[1]}
    if res.method in ("pspm", "pd") or (res.method == "tdpa" and res.config["mode"] == "haptic"):
        metrics.update(compute_metrics(res))       # haptic rkh: its storage is analysis.metrics' too
    if res.method not in ("pspm", "pd"):
        metrics["method_totals"] = {k: [float(q) for q in v] for k, v in res.method_log["totals"].items()}
    return metrics


def _fmt(v, unit):
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple)):
        return "; ".join(_fmt(q, unit) for q in v)
    scale = {"m": (1e3, "mm"), "us": (1.0, "us"), "s": (1.0, "s"), "N": (1.0, "N"), "J": (1e3, "mJ")}.get(unit)
    if scale is None:
        return f"{v:.3g}"
    return f"{v * scale[0]:.3g}"


def _columns(rows):
    """The columns of ``rows``: ``analysis.compare.WALL_COLUMNS`` for a wall's, ``HAPTIC_COLUMNS``
    for a haptic run's, else ``COLUMNS``."""
    from pspm.analysis.compare import COLUMNS, HAPTIC_COLUMNS, WALL_COLUMNS

    if rows and "wall_penetration_max" in rows[0]:
        return WALL_COLUMNS
    return HAPTIC_COLUMNS if rows and "port_energy_min" in rows[0] else COLUMNS


def table_markdown(rows, *, title=None):
    """A Markdown table of the rows (``analysis.compare.COLUMNS``, a wall's ``WALL_COLUMNS``, a
    haptic run's ``HAPTIC_COLUMNS``) with display units."""
    COLUMNS = _columns(rows)
    disp = {"m": "mm", "J": "mJ", "us": "us", "s": "s", "N": "N", "N/m": "N/m", "N s/m": "N s/m", "": ""}
    head = [c if not u else f"{c} [{disp[u]}]" for c, u, _ in COLUMNS]
    lines = [f"### {title}", ""] if title else []
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r[c], u) for c, u, _ in COLUMNS) + " |")
    return "\n".join(lines)


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple)):
        return ";".join("" if q is None else f"{q:.12g}" for q in v)
    return f"{v:.12g}"


def write_table_csv(path, rows):
    """``compare.csv``: a header of ``analysis.compare.COLUMNS`` (a wall's ``WALL_COLUMNS``; SI
    units), a row per method (empty: undefined)."""
    import csv
    import os

    COLUMNS = _columns(rows)

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([c for c, _, _ in COLUMNS])
        for r in rows:
            w.writerow([_csv_value(r[c]) for c, _, _ in COLUMNS])
    os.replace(tmp, path)


def legend_markdown(rows=None):
    """The Markdown list of the comparison's columns (those of ``rows``: a wall's, or by default
    teleoperation's), each with its unit and meaning."""
    COLUMNS = _columns(rows)

    return "\n".join(f"- `{c}`" + (f" [{u}]" if u else "") + f": {doc}" for c, u, doc in COLUMNS[1:])
