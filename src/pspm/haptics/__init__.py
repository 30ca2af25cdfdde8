"""The virtual environment (VE) of the haptics experiment, Sec. IV of the paper.

``integrator``: the virtual proxy stepped with the passive non-iterative integrator (7) at the
VE's own slow and varying rate T_k, with a virtual wall whose discrete-gradient force is passive
in discrete time (so the VE satisfies its half of the hybrid passivity (8)).  Pure functions of
parameters, state and inputs, compiled with numba.  May import: numpy, numba, pspm.core,
pspm.dynamics (the discrete-gradient wall, shared with the robots).
"""
from pspm.haptics.integrator import (
    proxy_step,
    proxy_step_wall,
    step_dissipation,
    ve_step,
    wall_potential,
)

__all__ = [
    "proxy_step",
    "proxy_step_wall",
    "step_dissipation",
    "ve_step",
    "wall_potential",
]
