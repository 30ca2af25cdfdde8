"""The simulator: a driver of the PSPM core for simulated time.

``engine``: the compiled tick loop.  ``run``: config -> arrays -> ``Result``.  ``output``: the
run directory contract (summary.json, servo.csv, events.csv).  May import pspm.core,
pspm.dynamics, pspm.network, pspm.scenarios, pspm.analysis (never plotting or the CLI).
"""
from pspm.sim.run import Result, simulate

__all__ = ["Result", "simulate"]
