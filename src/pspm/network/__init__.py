"""The network between the two sides: channel model, receiver rules, IIR interpolation.

``channel``: deterministic-from-seed packet schedules (send time, one-way delay from a
registered distribution, a trace or a recording, Bernoulli or Gilbert-Elliott loss,
duplication) and the receiver's rule (keep only packets newer than the newest accepted; credit
each distinct packet's dE exactly once).  ``recorded``: ``ping -D`` logs and ``t, rtt`` CSVs,
their delays by send time and their statistics (``pspm trace stats``).
``iir``: the first-order low-pass interpolator of Sec. III.  May import numpy, numba, pspm.core.
"""
from pspm.network.channel import (
    ACCEPT,
    DELAYS,
    DUPLICATE,
    STALE,
    Schedule,
    classify,
    make_schedule,
    read_trace,
)
from pspm.network.iir import iir_alpha, iir_step

__all__ = [
    "ACCEPT",
    "DELAYS",
    "DUPLICATE",
    "STALE",
    "Schedule",
    "classify",
    "iir_alpha",
    "iir_step",
    "make_schedule",
    "read_trace",
]
