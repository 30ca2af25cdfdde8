"""The simulator: a driver of the PSPM core for simulated time.

``engine``: the compiled tick loop.  ``run``: config -> arrays -> ``Result``.  ``output``: the
run directory contract (summary.json, servo.csv, events.csv).  ``device``: the haptic device's
ticks in compiled chunks; ``mujoco_ve``: the driver of a MuJoCo scene as the VE of Sec. IV (between
VE updates the device's chunks, at each update MuJoCo in Python; ``mujoco`` imported lazily).  May import pspm.core,
pspm.dynamics, pspm.network, pspm.scenarios, pspm.analysis (never plotting or the CLI).
"""
from pspm.sim.run import Result, simulate

__all__ = ["Result", "simulate"]
