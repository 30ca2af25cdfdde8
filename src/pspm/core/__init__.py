"""The PSPM core: Algorithm 1 of the paper, pure and n-DOF.

``pspm``: the projection (4), the reservoir update, D_min (5) and one driver event;
``sampled``: what the held control (2) really dissipated over the ticks, and the debt.
Everything here is a function of parameters, state and inputs (numpy arrays and floats) that
returns or fills in the new state: no clock, no I/O, no globals.  The functions are compiled
with numba (``cache=True``) so that the simulator's compiled loop and the real-time runtime
call the very same code; ``inlining``: LLVM inlines them into their compiled callers.
May import: numpy, numba.
"""
from pspm.core import inlining  # noqa: F401  (first: before anything compiles)
from pspm.core.pspm import (
    DMIN_RANGE,
    DMIN_SAMPLES,
    dmin_range,
    event,
    interval_reset,
    interval_track,
    modulate,
    pay_charge,
    project,
    project_closed_form,
    project_rootfind,
    spring_energy,
)
from pspm.core.sampled import (
    SAMPLING_CONTINUOUS,
    SAMPLING_HELD,
    SAMPLINGS,
    charge_due,
    force_change_bound,
    harvest,
    held_dissipation,
)

__all__ = [
    "DMIN_RANGE",
    "DMIN_SAMPLES",
    "SAMPLINGS",
    "SAMPLING_CONTINUOUS",
    "SAMPLING_HELD",
    "charge_due",
    "force_change_bound",
    "harvest",
    "held_dissipation",
    "dmin_range",
    "event",
    "interval_reset",
    "interval_track",
    "modulate",
    "pay_charge",
    "project",
    "project_closed_form",
    "project_rootfind",
    "spring_energy",
]
