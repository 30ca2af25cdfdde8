"""The time-domain passivity observer and controller of Ryu, Kwon & Hannaford at a haptic port.

Hannaford & Ryu (2002), Ryu, Kwon & Hannaford (2004): the passivity observer (PO) sums the
energy that flowed into the virtual environment through the device port,

    E_obs(n) = T sum_{k <= n} f(k) v(k),        f = -tau the force the device puts on the VE,

and in the same sample, when E_obs(n) would be negative (the VE gave more than it took), the
passivity controller (PC) adds a variable damper to the force, alpha(n) = -E_obs(n) / (T v(n)^2),
which takes exactly the deficit back: E_obs(n) = 0.  So E_obs >= 0 at every sample, unlike
``coupling.tdpa`` (the channel's observers of teleoperation, which book the held leak a tick
late).  v(n) is the controller's velocity estimate; at v = 0 nothing flows and nothing is done.

A zero-order hold: the force f(k) acts over the whole sample after t_k, so the samples done are
booked with what the held force really exchanged, f(k) (x(k+1) - x(k)) from the readings
(``rkh_observe``; the port's mean velocity over the sample), and only the current sample n, whose
motion is still to come, with RKH's f(n) v(n) T.  (Booking every sample with f(k) v(k) T at the
sample's own velocity, the textbook form, does not see the held spring's release 1/2 K dx^2 a
tick at all: with the backward difference it reads a stiff sampled wall as dissipative, with the
exact velocity as lossless, and the PC never acts; measured in docs/pspm.md.)  E_obs(n) >= 0 at
every sample; the samples-done part alone (``E_port``) dips below 0 by what the current sample's
f v T mispredicted, which the next sample's PC takes back.

In pspm it runs on the servo-rate wall (``pspm.sim.wall``, ``tdpa.kind = "rkh"``): the plain wall's
force, then the PC; and at the haptic device's port before the point proxy
(``coupling.rkh_haptic``) or a MuJoCo VE (``sim.device``).  With a saturated actuator the damper may be clipped: the observer books the
force applied, and can then be negative (a margin, never hidden).  Pure, no state of its own:
the driver holds E_obs.  Units: [N], [m/s], [s], [J].  May import: numpy, numba.
"""
from numba import njit


@njit(cache=True, error_model="numpy", inline="always")
def rkh_observe(dsc, j, u_prev, r_prev, r):
    """The PO: book into ``dsc[j]`` [J] the energy the force ``u_prev`` (n,) [N] held over the
    sample just ended put into the VE, -u_prev . (r - r_prev), the readings r_prev -> r (n,) [m]
    (f v T with v the port's mean velocity over the sample)."""
    for i in range(r.shape[0]):
        dsc[j] -= u_prev[i] * (r[i] - r_prev[i])


@njit(cache=True, error_model="numpy", inline="always")
def rkh_force(dsc, j, tau, v, T):
    """The PC of one sample: add the damper -alpha v to ``tau`` (n,) [N] (the force on the device,
    in place) if the observed energy ``dsc[j]`` [J] plus this sample's f.v T would be negative;
    ``v`` (n,) [m/s] the velocity estimate, T [s] the sample period.  Returns alpha [N s/m] >= 0
    (0: the PC did not act)."""
    e = dsc[j]
    v2 = 0.0
    for i in range(tau.shape[0]):
        e -= tau[i] * v[i] * T
        v2 += v[i] * v[i]
    if e >= 0.0 or v2 == 0.0:
        return 0.0
    alpha = -e / (T * v2)
    for i in range(tau.shape[0]):
        tau[i] -= alpha * v[i]
    return alpha
