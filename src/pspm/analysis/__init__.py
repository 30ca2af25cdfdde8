"""Metrics of a run: passivity, harvesting efficiency, force reflection, coordination, energy
in flight, network statistics (``metrics``); what the operator did and felt: free motion, force
jitter, a reservoir's dip, modulation, the hand's replayed reference (``motion``).  Pure functions
of a ``Result``; may import numpy, the config helpers, and the operator's script (``pspm.dynamics``,
``pspm.sim.run.phase_arrays``) to replay the hand.
"""
from pspm.analysis.metrics import compute_metrics, energy_in_flight, passivity_series
from pspm.analysis.motion import (
    force_jitter,
    free_motion,
    free_motion_load,
    hand_trajectory,
    highpass_rms,
    modulated_fraction,
    reach_lows,
    reach_speeds,
    reservoir_dip,
)

__all__ = ["compute_metrics", "energy_in_flight", "force_jitter", "free_motion", "free_motion_load",
           "hand_trajectory", "highpass_rms", "modulated_fraction", "passivity_series", "reach_lows", "reach_speeds",
           "reservoir_dip"]
