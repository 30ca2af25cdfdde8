"""The simulator: a driver of the coupling methods (PSPM's core among them) for simulated time.

``model``: the run's parameters as compiled records (``Model``, ``Channel``).  ``engine``: the
compiled tick loop, one source for every method of ``pspm.coupling``.  ``run``: config ->
records -> ``Result``.  ``output``: the run directory contract (summary.json, servo.csv,
events.csv, packets.csv).  May import pspm.core, pspm.coupling, pspm.dynamics, pspm.network,
pspm.haptics, pspm.scenarios, pspm.analysis (never plotting or the CLI).
"""
from pspm.sim.run import Result, simulate

__all__ = ["Result", "simulate"]
