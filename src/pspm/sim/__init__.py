"""The simulator: a driver of the coupling methods (PSPM's core among them) for simulated time.

``model``: the run's parameters as compiled records (``Model``, ``Channel``).  ``engine``: the
compiled tick loop, one source for every method of ``pspm.coupling``.  ``run``: config ->
records -> ``Result`` (``measure``: the same run without logs, folded into the row metrics of a
sweep by ``online``).  ``output``: the run directory contract (summary.json, servo.csv,
events.csv, packets.csv).  ``device``: the haptic device's ticks in compiled chunks;
``mujoco_ve``: the driver of a MuJoCo scene as the VE of Sec. IV (between VE updates the device's
chunks, at each update MuJoCo in Python; ``mujoco`` imported lazily).  ``result``: what a run
returns (``Result``, ``packet_table``), apart from the drivers so none imports another.
``wall``: mode wall's driver, the device against a virtual wall in its own servo loop (its own
compiled loop and records).
May import: pspm.schema, pspm.extras, pspm.core, pspm.dynamics, pspm.network, pspm.haptics,
pspm.coupling, pspm.scenarios (never analysis, plotting, the runtime or the CLI).
"""
from pspm.sim.run import Folded, Result, measure, simulate

__all__ = ["Folded", "Result", "measure", "simulate"]
