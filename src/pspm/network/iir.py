"""First-order low-pass IIR interpolation of the accepted set-positions (Sec. III).

Run every network period T_p on the latest accepted y: z <- z + alpha (y - z), with
alpha = 1 - exp(-2 pi f_c T_p) for the cutoff f_c [Hz].  Its output feeds a PSPM event every
period, which shortens the intervals of (5) and so, by (6), raises the harvesting efficiency.
"""
import math

from pspm.core.side import iir_step  # noqa: F401  (the one copy, in the side controller)


def iir_alpha(cutoff, period):
    """Filter gain alpha for cutoff [Hz] and update period [s] (0 < alpha <= 1)."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff * period)
