"""What a controller reads of its robot: an incremental encoder and its velocity estimate.

A real device reports positions rounded to its encoder count q (about 55 um at the tip of a
3D Systems Touch), and a velocity estimated from those readings.  ``read_encoder`` is that
sensor for the simulated devices: with q = 0 it reads the exact state; with q > 0 it rounds
the position to the count and estimates the velocity as the backward difference of successive
readings through a first-order low-pass filter (gain ``alpha`` per reading).  The controller
and PSPM only ever see the readings; the run logs keep the truth beside them.

``velocity_estimate`` replaces that estimate where a driver asks for another (mode wall's
``master.velocity``): the sampled true velocity (an ideal tachometer), or the plain backward
difference (x_k - x_(k-1)) / T of the readings, the estimate of Colgate's sampled-wall analysis.
"""
import math

from numba import njit


#: the velocity estimates (``{side}.velocity``): the encoder's filtered backward difference (exact
#: without an encoder: ``read_encoder``), the sampled true velocity, the plain backward difference
VELOCITIES = {"filtered": 0, "exact": 1, "backward": 2}
VEL_FILTERED, VEL_EXACT, VEL_BACKWARD = 0, 1, 2


def velocity_alpha(cutoff, Ts):
    """Gain of the encoder's velocity filter for a cutoff [Hz] at reading period Ts [s]."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff * Ts)


@njit(cache=True, error_model="numpy", _nrt=False)
def read_encoder(x, v, q, alpha, dt, first, r, vr):
    """Read a robot (in place: r, vr hold the previous reading on entry, the new one on exit).

    Parameters
    ----------
    x, v : ndarray, shape (n,)
        True position [m] and velocity [m/s].
    q : ndarray, shape (n,)
        Encoder count per axis [m]; 0 reads the exact state.
    alpha : float
        Velocity filter gain per reading, 0 < alpha <= 1.
    dt : float
        Time since the previous reading [s] (> 0 unless ``first``).
    first : bool
        The first reading: no previous one, the velocity estimate starts at 0.
    r, vr : ndarray, shape (n,)
        Readings: position [m] and velocity [m/s].
    """
    for i in range(x.shape[0]):
        if q[i] > 0.0:
            rn = q[i] * math.floor(x[i] / q[i] + 0.5)       # round to the nearest count
            if first:
                vr[i] = 0.0
            else:
                vr[i] += alpha * ((rn - r[i]) / dt - vr[i])
            r[i] = rn
        else:
            r[i] = x[i]
            vr[i] = v[i]


@njit(cache=True, error_model="numpy", inline="always")
def velocity_estimate(kind, v, r, r_prev, dt, first, vr):
    """Replace the velocity read ``vr`` (n,) [m/s] by the estimate ``kind`` (``VELOCITIES``).

    ``VEL_FILTERED`` leaves ``read_encoder``'s; ``VEL_EXACT`` takes the true velocity ``v`` (n,)
    [m/s] at the sample; ``VEL_BACKWARD`` (r - r_prev) / dt of the readings r, r_prev (n,) [m]
    over dt [s] (0 at the ``first`` reading).
    """
    if kind == VEL_EXACT:
        for i in range(vr.shape[0]):
            vr[i] = v[i]
    elif kind == VEL_BACKWARD:
        for i in range(vr.shape[0]):
            vr[i] = 0.0 if first else (r[i] - r_prev[i]) / dt
