"""Sweeps: robustness maps of a scenario over many network and config conditions, on Dask.

``spec``: the sweep SPEC (TOML) loader and validator, the points and their seeds.  ``methods``:
the registry of coupling methods a sweep compares.  ``points``: one run of one point to one row
of metrics (the row metrics and their definitions).  ``store``: the Parquet rows of a sweep
directory.  ``cluster``: the Dask fan-out (local cluster or an existing scheduler), numba
warm-up, progress and resume.  May import: pspm.extras, pspm.coupling, pspm.scenarios,
pspm.sim, pspm.analysis; never plotting, the runtime or the CLI (``maps`` returns the maps as
data, ``pspm.plotting`` draws them).  Dask, pyarrow and tqdm are the ``sweep`` extra and are
imported lazily (``cluster`` and ``store`` only).
"""
from pspm.sweep.methods import METHODS, Method
from pspm.sweep.points import ROW_METRICS, run_point
from pspm.sweep.spec import load_spec

__all__ = ["METHODS", "ROW_METRICS", "Method", "load_spec", "run_point"]
