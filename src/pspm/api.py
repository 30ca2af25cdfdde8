"""pspm's public Python API: a scenario's config, a simulated run as data, its metrics, figure and
run directory, the coupling methods compared, a run directory read back, one real-time side.

``import pspm`` exposes these names lazily (``pspm/__init__.py``), so that ``import pspm`` and
``pspm --version`` load nothing heavy.  The commands are a thin layer over it: ``pspm run`` is
``load_config`` + ``simulate`` + ``Result.save``; ``pspm compare`` is ``compare`` +
``Comparison.save``.  Every array is in SI units; every option is keyword-only; a bad scenario,
key, type or value raises ``ConfigError`` (a ``ValueError``) with one line naming the key, an
unknown table name a ``KeyError`` naming it, a missing optional part ``MissingExtra`` (an
``ImportError``) naming the extra to install.

May import every layer below the commands (scenarios, sim, analysis, plotting, runtime) and the
comparison's helpers (``pspm.comparison``); imported by the commands (``runner``, ``reproduce``,
``cli``) and the package's facade.
"""
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path

from pspm.extras import MissingExtra
from pspm.schema import ConfigError
from pspm.sim.result import Result as _SimResult

__all__ = ["Comparison", "ConfigError", "MissingExtra", "Result", "RunDirectory", "Side", "ZWidth", "compare",  # noqa: F822 (Side: lazy)
           "load_config", "method_names", "read_run", "scenario_names", "simulate", "zwidth"]


def __getattr__(name):
    if name == "Side":         # the runtime (sockets, the wire format's crypto) only when asked for
        from pspm.runtime.side import Side

        return Side
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class PandasMissing(MissingExtra):
    """pandas is not installed (``to_dataframe``)."""

    extra = "pandas"


def _pandas():
    try:
        import pandas
    except ImportError:
        raise PandasMissing("to_dataframe needs pandas: pip install 'pspm[pandas]'") from None
    return pandas


def _overrides(overrides):
    """``overrides`` as the (key, value) pairs and ``KEY=VALUE`` strings ``resolve`` takes."""
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        return [(str(k), v) for k, v in overrides.items()]
    if isinstance(overrides, str):
        return [overrides]
    return list(overrides)


def scenario_names():
    """The names of the shipped scenarios (``pspm list``).

    Returns
    -------
    list of str
        Sorted names, each a valid first argument of ``load_config``.
    """
    from pspm.scenarios import scenario_names as names

    return list(names())


def method_names():
    """The coupling methods ``compare`` and ``simulate`` can run, in the registry's order.

    Returns
    -------
    list of str
        ``["pspm", "pd", "tdpa", "wave", "tank"]`` (``pspm.coupling.METHODS``).
    """
    from pspm.coupling import METHODS

    return list(METHODS)


def load_config(name_or_path, *, seed=None, overrides=None, method=None):
    """Resolve and validate a scenario's config.

    Parameters
    ----------
    name_or_path : str or path
        A shipped scenario name (``scenario_names()``) or the path of a TOML file.
    seed : int, optional
        Seed of the network's (and the tremor's, the VE's) randomness; default: the scenario's.
    overrides : mapping or sequence, optional
        Config keys to set: a mapping ``{"network.delay.max": 1.5}`` of dotted keys to Python
        values, or ``pspm run --set`` items (``"network.delay.max=1.5"``, a TOML value) or
        ``(key, value)`` pairs.  Units are SI ([m], [s], [N/m], [J]), as in the config reference.
    method : str, optional
        A coupling method of ``method_names()``: the config resolved for it (its own table, e.g.
        ``tdpa.*``, and its settings: ``pd`` switches PSPM off).  None: a plain run, PSPM (or
        plain PD with ``pspm.enabled = false``).

    Returns
    -------
    dict
        The resolved config, nested as the config reference's dotted keys (``cfg["network"]["delay"]
        ["max"]``); ``simulate`` runs it.

    Raises
    ------
    ConfigError
        One line naming the bad key and what is allowed (an unknown scenario, key, type or value).
    """
    from pspm.coupling import METHODS
    from pspm.scenarios import resolve

    ov = _overrides(overrides)
    if method is None:
        return resolve(name_or_path, ov, seed=seed)
    if method not in METHODS:
        raise ConfigError(f"method: unknown method {method!r}; known: {', '.join(METHODS)}")
    return resolve(name_or_path, [*ov, *METHODS[method].overrides], seed=seed, method=method)


def _method_of(cfg):
    """The method a config was resolved for (its own table present), else None (a plain run)."""
    from pspm.coupling import METHODS

    for m in METHODS.values():
        if m.table is not None and m.table in cfg:
            return m.name
    return None


class Result(_SimResult):
    """A simulated run: arrays in SI units, its metrics, its tables, its figure, its run directory.

    ``simulate`` and ``compare`` return it.  Its fields are the simulator's
    (``pspm.sim.result.Result``, which has the details); side index 0 is the master, 1 the slave;
    N servo ticks, n axes (``dof``).

    Attributes
    ----------
    config : dict
        The resolved config.
    t : ndarray, shape (N,)
        Servo tick times [s].
    servo : dict of ndarray
        ``x, v, f, tau, y, ybar`` shape (2, N, n) [m, m/s, N, N, m, m] (x, v the true state, f the
        external force, tau the commanded control (2), y, ybar the received and the modulated
        set-positions); ``xr, vr`` (2, N, n) what each controller read [m, m/s]; ``E, ke, W, S,
        Nin, Nout`` shape (2, N) [J] (the reservoir, kinetic energy, cumulative port work, the
        controller's storage, the energy credited from and handed to the network).
    events : list of dict
        Per side, a row per PSPM event: ``k`` (m,), ``t`` [s], ``E_prev, dEy, Dmin_prev, dP, E,
        dEx, dEd, Dmin_range, Dmin_samples, D, Dmin_held, charge, debt`` (m,) [J], ``x, y,
        ybar_prev, ybar`` (m, n) [m].
    network : dict
        Per direction ``"1->2"``, ``"2->1"``: sent, arrived, accepted, stale, duplicates, lost,
        accepted_fraction, mean_accepted_interval [s].
    saturated_ticks : list of int
        Per side, the servo ticks at which its actuator saturated.
    sent_dE : ndarray, shape (2, n_sent)
        The energy each packet sent carried [J].
    dissipation_sums : ndarray, shape (2, 3)
        Per side, the sums of D_min (range), D_min (samples) and D over all events [J].
    ve : dict or None
        Haptic mode: the virtual environment per VE step (``ve.csv``'s columns).
    packets : dict or None
        A row per packet sent: ``side``, ``seq``, ``t_send`` [s], ``dE`` [J], ``arrivals``,
        ``t_arrival`` [s] (``packets.csv``).
    accounting : ndarray, shape (2, 4)
        Per side: the held control's dissipation, the charge paid, the largest and the final
        unpaid debt [J].
    method : str or None
        The coupling method when one was named (``compare``, ``simulate(..., method=...)``);
        None: a plain run (PSPM, or PD with ``pspm.enabled = false``).
    method_log : dict or None
        TDPA, wave, tank: the method's own per-tick log.
    """

    @classmethod
    def of(cls, res, metrics=None):
        """A ``Result`` of a simulator's ``pspm.sim.result.Result`` (the same arrays, not copied).

        Parameters
        ----------
        res : pspm.sim.result.Result
            A run of ``pspm.sim.simulate``.
        metrics : dict, optional
            Its metrics when already computed (``compare``'s, with the core's time); None:
            computed on first use.

        Returns
        -------
        Result
        """
        out = cls(**{f.name: getattr(res, f.name) for f in fields(_SimResult)})
        out._metrics = metrics
        return out

    @property
    def metrics(self):
        """The run's metrics, the ``"metrics"`` of summary.json (``pspm run``'s summary).

        A dict of JSON values: ``passivity_margin`` [J] (>= 0: passive), ``events1``,
        ``harvest_efficiency1``, ``energy_in_flight_max`` [J], ``network`` (per direction), ...;
        a run of a method other than pspm or pd: ``compare`` (the comparison's row), its totals.
        Computed on first use, then kept.
        """
        m = getattr(self, "_metrics", None)
        if m is None:
            if self.method is None:
                from pspm.analysis import compute_metrics

                m = compute_metrics(self)
            else:
                from pspm.comparison import method_metrics

                m = method_metrics(self)
            self._metrics = m
        return m

    def tables(self):
        """The names of the run's tables, as its run directory's CSV files.

        Returns
        -------
        list of str
            ``"servo"``, ``"events"`` (or the method's own log: ``"tdpa"``, ``"wave"``, ``"tank"``),
            ``"packets"`` and, in haptic mode, ``"ve"``.
        """
        from pspm.coupling import METHODS

        log = METHODS[self.method].log if self.method is not None else None
        names = ["servo", "events" if log is None else log.removesuffix(".csv")]
        if self.packets is not None:
            names.append("packets")
        if self.ve is not None:
            names.append("ve")
        return names

    def table(self, name="servo"):
        """One of the run's tables as columns, exactly the columns of its CSV file.

        Parameters
        ----------
        name : str
            One of ``tables()``: ``"servo"`` (a row per servo tick: ``t`` [s], ``x1`` [m], ``v1``
            [m/s], ``f1``, ``tau1`` [N], ``y1``, ``ybar1`` [m], ``E1``, ``ke1`` [J], ``W1`` [J],
            then side 2; ``x1_0``, ``x1_1``, ... for n > 1 axes), ``"events"`` (a row per PSPM
            event), ``"packets"`` (a row per packet sent), ``"ve"`` (a row per VE step).

        Returns
        -------
        dict of str to ndarray
            Column name -> array, shape (rows,), in SI units.

        Raises
        ------
        KeyError
            ``name`` is not one of ``tables()`` (the message names it and the known ones).
        """
        from pspm.sim import output

        if name not in self.tables():
            raise KeyError(f"table {name!r}: not in this run; known: {', '.join(self.tables())}")
        if name == "servo":
            cols, tab = output.servo_table(self)
        elif name == "events":
            cols, tab = output.events_table(self)
        elif name == "packets":
            cols, tab = output.packets_table(self.packets)
        elif name == "ve":
            cols, tab = output.ve_table(self)
        else:
            cols, tab = output.method_log_table(self)
        return {c: tab[:, j] for j, c in enumerate(cols)}

    def to_dataframe(self, name="servo"):
        """One of the run's tables as a pandas DataFrame (the ``pandas`` extra).

        Parameters
        ----------
        name : str
            One of ``tables()`` (see ``table``).

        Returns
        -------
        pandas.DataFrame
            A row per servo tick (event, packet, VE step), the columns of the CSV file [SI units].

        Raises
        ------
        KeyError
            An unknown table.
        MissingExtra
            pandas is not installed (``pip install 'pspm[pandas]'``).
        """
        tab = self.table(name)
        return _pandas().DataFrame(tab, columns=list(tab))

    def plot(self, *, title=None):
        """The run's figure: positions, forces, reservoir energies (``pspm run``'s figure.png).

        Parameters
        ----------
        title : str, optional
            Its title (default: the scenario's name and description).

        Returns
        -------
        matplotlib.figure.Figure
            Not attached to pyplot: no display needed; ``fig.savefig(path)`` writes it.
        """
        from pspm.plotting import run_figure

        return run_figure(self, title=title)

    def save(self, out, *, plot=True):
        """Write the run directory of ``pspm run`` (the same files, byte for byte).

        Parameters
        ----------
        out : str or path
            The directory (created): summary.json, servo.csv, events.csv (or the method's own log),
            packets.csv, ve.csv (haptic mode) and, with ``plot``, figure.png.
        plot : bool
            Write figure.png.

        Returns
        -------
        pathlib.Path
            ``out``.
        """
        from pspm.sim.output import write_run

        out = Path(out)
        write_run(self, out, self.metrics)
        if plot:
            from pspm.plotting import plot_run

            plot_run(self, out / "figure.png")
        return out


def simulate(cfg, *, method=None):
    """Simulate a resolved config.

    Parameters
    ----------
    cfg : dict
        A config of ``load_config``.
    method : str, optional
        The coupling method (``method_names()``); default: the one ``cfg`` was resolved for by
        ``load_config(..., method=...)``, else a plain run (PSPM, or plain PD with
        ``pspm.enabled = false``).

    Returns
    -------
    Result
        The run: ``t`` (N,) [s], ``servo["x"]`` (2, N, n) [m], ... (arrays in SI units).

    Raises
    ------
    ConfigError
        ``cfg`` cannot be simulated (the live runtime's mouse operator; a method the config was
        not resolved for).
    """
    from pspm.sim import simulate as sim_simulate

    if not isinstance(cfg, Mapping) or "mode" not in cfg:
        raise ConfigError(f"cfg: a resolved config (pspm.load_config), got {type(cfg).__name__}")
    if cfg["operator"]["mode"] == "mouse":
        raise ConfigError("operator.mode: 'mouse' is for the live runtime (pspm teleop/side --dashboard); the "
                          "simulator plays operator.phases ('script')")
    method = _method_of(cfg) if method is None else method
    return Result.of(sim_simulate(cfg, method))


@dataclass
class Comparison:
    """The coupling methods run on one scenario with identical traces (``pspm compare``).

    Attributes
    ----------
    config : dict
        The first method's resolved config (the scenario's robots, operator, network).
    methods : tuple of str
        The methods, in the order run.
    rows : list of dict
        A row per method of ``compare.csv`` (``pspm.analysis.compare.COLUMNS``, SI units: the
        passivity margin [J], tracking errors [m], the operator's force error [N], the core's
        cost per tick [us]; None: undefined).
    results : dict of str to Result
        Each method's run (its ``metrics`` those of ``DIR/METHOD/summary.json``).
    """

    config: dict
    methods: tuple
    rows: list
    results: dict = field(repr=False)

    def table(self):
        """The comparison as ``pspm compare`` prints it.

        Returns
        -------
        str
            A Markdown table, a row per method, in display units (mm, mJ, us).
        """
        from pspm.comparison import table_markdown

        return table_markdown(self.rows)

    def to_dataframe(self):
        """The rows as a pandas DataFrame indexed by method (the ``pandas`` extra).

        Returns
        -------
        pandas.DataFrame
            The columns of ``compare.csv`` [SI units].
        """
        from pspm.comparison import _columns

        pd = _pandas()
        return pd.DataFrame([{c: r[c] for c, _, _ in _columns(self.rows)} for r in self.rows]).set_index("method")

    def plot(self, *, title=None):
        """The methods overlaid (``compare.png``): positions, the operator's force, storage.

        Parameters
        ----------
        title : str, optional
            Its title (default: the scenario and the methods).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from pspm.plotting import compare_figure

        return compare_figure(self.results, title=title or f"{self.config['name']}: {', '.join(self.methods)}")

    def save(self, out, *, plot=True):
        """Write ``pspm compare``'s directory: ``METHOD/`` run directories, ``compare.csv``,
        ``compare.md`` and, with ``plot``, ``compare.png``.

        Parameters
        ----------
        out : str or path
            The directory (created).
        plot : bool
            Write compare.png (and link it from compare.md).

        Returns
        -------
        pathlib.Path
            ``out``.
        """
        from pspm.comparison import legend_markdown, write_table_csv

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        for m in self.methods:
            self.results[m].save(out / m, plot=False)
        write_table_csv(out / "compare.csv", self.rows)
        c = self.config
        md = [f"# pspm compare: `{c['name']}`", "", c["description"], "",
              f"{c['duration']:g} s at {c['servo_rate']:g} Hz, seed {c['seed']}, the same channel realisation "
              "for every method.", "", self.table(), "", legend_markdown(self.rows), ""]
        if plot:
            self.plot().savefig(out / "compare.png", dpi=110)
            md += ["![compare](compare.png)", ""]
        (out / "compare.md").write_text("\n".join(md))
        return out


def compare(scenario, *, methods=None, seed=None, overrides=None, repeat=3, progress=None):
    """Run one teleoperation scenario, one servo-rate wall or one haptic scenario with several
    coupling methods on identical traces.

    Every method gets the same robots, gains, operator script, walls and channel realisation;
    every config is validated before anything runs.  On a wall (``mode = "wall"``) the methods
    that apply are ``pd`` (the plain wall), ``pspm`` and ``tdpa`` (run as ``tdpa.kind = "rkh"``,
    labelled ``rkh`` in the rows), whose rows are ``pspm.analysis.compare.WALL_COLUMNS``; in
    haptic mode (the point proxy or a MuJoCo VE, ``ve.engine``) ``pspm``, ``pd`` and ``tdpa`` (as
    ``rkh`` at the device port), rows ``pspm.analysis.compare.HAPTIC_COLUMNS``.

    Parameters
    ----------
    scenario : str or path
        A shipped scenario name or a TOML path (``mode = "teleop"``, ``"wall"`` or ``"haptic"``).
    methods : sequence of str, optional
        Names of ``method_names()`` (default: all of them; on a wall ``pd, pspm, tdpa``; in
        haptic mode ``pspm, pd, tdpa``).
    seed : int, optional
        The network's seed, the same for every method.
    overrides : mapping or sequence, optional
        As ``load_config``'s; a method's own key (``tdpa.reflection``) goes to that method alone.
    repeat : int
        Timed runs of each method's compiled loop, without logs (the best is reported as
        ``cost_per_tick_us`` [us]).
    progress : callable, optional
        Called as ``progress(method, result)`` after each method's run.

    Returns
    -------
    Comparison
        Its ``rows`` are the table of ``pspm compare`` as data.

    Raises
    ------
    ConfigError
        A bad scenario, method, key or value (one line), a method that does not apply to a wall
        or to haptic mode.
    """
    from pspm.comparison import default_methods, parse_methods, resolve_methods, run_method, scenario_mode

    ov = _overrides(overrides)
    if methods is None:
        methods = default_methods(scenario_mode(scenario, ov, seed))
    else:
        methods = parse_methods(methods if isinstance(methods, str) else ",".join(methods), key="methods")
    cfgs = resolve_methods(scenario, methods, ov, seed, key="methods")
    from pspm.sim import jitcache
    from pspm.sim.precompile import compile_due
    from pspm.sim.run import compiles_due

    items = [(cfgs[m], m) for m in methods]
    if not compile_due(items):         # two or more due: compiled in parallel processes (announced)
        due = compiles_due(items) if not jitcache.told() else 0
        if due:                        # one notice for the methods' compiles together
            jitcache.announce(jitcache.estimate(due))
    results = {}
    for m in methods:
        res, metrics = run_method(cfgs[m], m, repeat=repeat)
        results[m] = Result.of(res, metrics)
        if progress is not None:
            progress(m, results[m])
    return Comparison(config=cfgs[methods[0]], methods=tuple(methods),
                      rows=[results[m].metrics["compare"] for m in methods], results=results)


#: the columns of ``zwidth.csv`` and their units (``zwidth.json``'s ``columns``)
ZWIDTH_COLUMNS = {
    "method": "", "wall_K": "N/m", "wall_B": "N s/m", "refined": "", "passive": "", "stable": "",
    "K_displayed": "N/m", "B_displayed": "N s/m", "fit_r2": "", "fit_rms": "N", "fit_ticks": "", "margin": "J",
    "passivity_tolerance": "J", "damper_memory": "J", "wall_penetration_max": "m", "wall_ybar_past_max": "m",
    "wall_s": "s",
}


@dataclass
class ZWidth:
    """The Z-width of a servo-rate wall (``pspm zwidth``): a grid of runs over the wall's
    stiffness and damping per method, and the boundary of the passive region.

    Attributes
    ----------
    config : dict
        The scenario's resolved config (``pspm.allow_active = true``), before the grid's keys.
    methods : tuple of str
        The methods (``pspm.sweep.zwidth.ZMETHODS``).
    b : float
        The device's viscous damping [N s/m] (``master.friction``).
    T : float
        The servo period [s].
    velocity : str
        ``master.velocity``.
    rows : list of dict
        A row per run (``ZWIDTH_COLUMNS``, SI units).
    summary : dict
        Per method, the boundary per B and the stiffest displayed wall
        (``pspm.analysis.zwidth.summarize``).
    """

    config: dict
    methods: tuple
    b: float
    T: float
    velocity: str
    rows: list = field(repr=False)
    summary: dict = field(repr=False)

    def boundary(self, method):
        """The largest passive stiffness per wall damping of ``method``.

        Parameters
        ----------
        method : str
            One of ``methods``.

        Returns
        -------
        list of (float, float)
            (B [N s/m], K_passive [N/m]), B ascending (NaN: not even the smallest K).
        """
        return [(q["B"], q["K_passive"]) for q in self.summary[method]["boundary"]]

    def to_dataframe(self):
        """The rows as a pandas DataFrame (the ``pandas`` extra)."""
        return _pandas().DataFrame(self.rows)

    def plot(self, *, title=None):
        """The figure of ``zwidth.png`` (``pspm.plotting.plot_zwidth``).

        Parameters
        ----------
        title : str, optional
            Its title (default: the scenario, b, T and the velocity estimate).

        Returns
        -------
        matplotlib.figure.Figure
        """
        from pspm.plotting import plot_zwidth

        return plot_zwidth(self, title=title)

    def save(self, out, *, plot=True):
        """Write ``zwidth.csv`` (a row per run), ``zwidth.json`` (the summary, the columns' units,
        the config) and, with ``plot``, ``zwidth.png`` into ``out``.

        Parameters
        ----------
        out : str or path
            The directory (created).
        plot : bool
            Write zwidth.png.

        Returns
        -------
        pathlib.Path
            ``out``.
        """
        import csv
        import json

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "zwidth.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(ZWIDTH_COLUMNS), extrasaction="ignore")
            w.writeheader()
            w.writerows(self.rows)
        doc = {"scenario": self.config["name"], "methods": list(self.methods), "b": self.b, "T": self.T,
               "servo_rate": 1.0 / self.T, "velocity": self.velocity,
               "units": {"b": "N s/m", "T": "s", "servo_rate": "Hz", "K": "N/m", "B": "N s/m"},
               "columns": ZWIDTH_COLUMNS,
               "passive": "the windowed passivity margin >= -(its round-off tolerance + damper_memory)",
               "stable": "finite, and the penetration within 0.1 mm of its final value over the final second (the "
                         "hand holding the device still in contact)",
               "summary": self.summary, "config": self.config}
        (out / "zwidth.json").write_text(json.dumps(doc, indent=1, default=float,
                                                    allow_nan=True).replace("NaN", "null") + "\n")
        if plot:
            self.plot().savefig(out / "zwidth.png", dpi=110)
        return out


def zwidth(scenario="haptic-wall", *, methods=("pd", "pspm"), K=None, B=None, refine=6, workers=1, overrides=None,
           excitation="standard", progress=False):
    """The Colgate-Brown Z-width of a mode-wall scenario: which (K, B) walls each method renders
    passively, what the device displays, against Colgate's bound.

    Each grid point is one run with ``pspm.allow_active = true`` (active walls run and are
    reported) and the standard excitation (``pspm.sweep.zwidth.standard_excitation``); then
    ``refine`` bisection steps of the boundary at every B.

    Parameters
    ----------
    scenario : str or path
        A ``mode = "wall"`` scenario (``haptic-wall``).
    methods : sequence of str or str
        Of ``pd``, ``pspm``, ``pspm-trusted`` (PSPM with ``master.friction_trusted`` =
        ``master.friction``), ``rkh`` (``tdpa.kind = "rkh"``).
    K : (float, float, int), optional
        ``wall.K`` [N/m], log-spaced: (lo, hi, n); default 0.25 to 4 x 2 b / T, 9 values.
    B : (float, float, int), optional
        ``wall.B`` [N s/m], linearly spaced: (lo, hi, n); default -0.75 b to 0.75 b, 7 values.
    refine : int
        Bisection steps per B (each halves the bracket in log K; 6 steps of a 2x grid: 1.1 %).
    workers : int
        1: in this process; > 1: on a local Dask cluster (the ``sweep`` extra).
    overrides : mapping or sequence, optional
        Config keys for every point, as ``load_config``'s (e.g. ``{"master.velocity": "exact"}``).
    excitation : str
        ``"standard"`` or ``"scenario"`` (the scenario's own operator phases).
    progress : bool
        Progress lines on stderr.

    Returns
    -------
    ZWidth

    Raises
    ------
    ConfigError
        A bad scenario (not mode wall), method, range or key (one line).

    Examples
    --------
    >>> import pspm
    >>> zw = pspm.zwidth("haptic-wall", methods=["pd"], K=(2000.0, 8000.0, 3), B=(0.0, 0.0, 1),
    ...                  refine=4)                                         # doctest: +SKIP
    >>> zw.boundary("pd")                   # [(B, largest passive K)]: Colgate's 2 b / T = 4000 N/m
    [(0.0, 4000.0)]
    >>> zw.save("runs/zwidth")              # zwidth.csv, zwidth.json, zwidth.png  # doctest: +SKIP
    """
    from pspm.analysis.zwidth import summarize
    from pspm.sweep import zwidth as zw

    ms = zw.parse_methods(methods if isinstance(methods, str) else list(methods))
    ov = [_as_pair(o) for o in _overrides(overrides)]
    base = zw.base_config(scenario, ov)
    dk, db = zw.default_grid(base)
    K = dk if K is None else _grid("K", K, log=True)
    B = db if B is None else _grid("B", B, log=False)
    if isinstance(refine, bool) or not isinstance(refine, int) or refine < 0:
        raise ConfigError(f"refine: must be an integer >= 0, got {refine!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers: must be an integer >= 1, got {workers!r}")
    specs = zw.zwidth_specs(scenario, ms, K=K, B=B, overrides=ov, excitation=excitation)
    rows = zw.run_zwidth(specs, refine=refine, workers=workers, progress=progress)
    b, T = zw.device(base)
    velocity = base["master"]["velocity"]
    return ZWidth(config=base, methods=ms, b=b, T=T, velocity=velocity, rows=rows,
                  summary=summarize(rows, b=b, T=T, velocity=velocity))


def _as_pair(o):
    """An override as (key, value): ``KEY=VALUE`` strings parsed as ``resolve`` does."""
    if isinstance(o, str):
        from pspm.scenarios.config import parse_override

        return parse_override(o)
    return tuple(o)


def _grid(key, g, *, log):
    from pspm.sweep.zwidth import parse_range

    if isinstance(g, str):
        return parse_range(g, key, log=log)
    try:
        lo, hi, n = g
    except (TypeError, ValueError):
        raise ConfigError(f"{key}: expected (lo, hi, n), got {g!r}") from None
    if isinstance(n, bool) or not isinstance(n, int):
        raise ConfigError(f"{key}: n must be an integer, got {n!r}")
    return parse_range(f"{lo}:{hi}:{n}", key, log=log)


@dataclass(frozen=True)
class RunDirectory:
    """A run directory read back (``pspm run``, ``pspm compare``'s ``DIR/METHOD``, ``pspm side``,
    ``pspm teleop``): its summary and its CSV tables.

    Attributes
    ----------
    path : pathlib.Path
        The directory.
    summary : dict
        summary.json: ``scenario``, ``config`` (the resolved config), ``metrics``, and
        ``method`` for a named method's run, ``side`` for one real-time side's.
    """

    path: Path
    summary: dict

    @property
    def config(self):
        """dict: the resolved config the run was made with."""
        return self.summary["config"]

    @property
    def metrics(self):
        """dict: the run's metrics (``Result.metrics`` of the run that wrote it)."""
        return self.summary["metrics"]

    def tables(self):
        """The names of its CSV tables (``"servo"``, ``"events"``, ``"packets"``, ...).

        Returns
        -------
        list of str
            Sorted file names without ``.csv``.
        """
        return sorted(p.stem for p in self.path.glob("*.csv"))

    def table(self, name="servo"):
        """One CSV table as columns.

        Parameters
        ----------
        name : str
            One of ``tables()``.

        Returns
        -------
        dict of str to ndarray
            Column name -> array, shape (rows,), in SI units.

        Raises
        ------
        KeyError
            No such table in the directory.
        """
        from pspm.sim.output import read_csv

        if name not in self.tables():
            raise KeyError(f"table {name!r}: no {name}.csv in {self.path}; known: {', '.join(self.tables())}")
        return read_csv(self.path / f"{name}.csv")

    def to_dataframe(self, name="servo"):
        """One CSV table as a pandas DataFrame (the ``pandas`` extra).

        Parameters
        ----------
        name : str
            One of ``tables()``.

        Returns
        -------
        pandas.DataFrame
        """
        tab = self.table(name)
        return _pandas().DataFrame(tab, columns=list(tab))


def read_run(path):
    """Read a run directory back.

    Parameters
    ----------
    path : str or path
        A directory written by ``Result.save``, ``pspm run``, ``pspm compare`` (one of its
        methods), ``pspm side`` or ``pspm teleop``.

    Returns
    -------
    RunDirectory

    Raises
    ------
    FileNotFoundError
        ``path`` holds no summary.json.
    """
    import json

    path = Path(path)
    f = path / "summary.json"
    if not f.is_file():
        raise FileNotFoundError(f"{os.fspath(path)}: not a run directory (no summary.json)")
    return RunDirectory(path=path, summary=json.loads(f.read_text()))
