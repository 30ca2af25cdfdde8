"""The analytic Z-width bound of a sampled virtual wall (Colgate & Schenkel 1997; Colgate & Brown 1994).

A wall tau = -K (x_k - x_w) - B v_k computed at the servo ticks t_k = k T and held over each
tick (zero-order hold), rendered on a device of mass m and viscous damping b, is passive iff

    b > K T / 2 + |B|        with the backward-difference velocity v_k = (x_k - x_(k-1)) / T

(Colgate & Schenkel, "Passivity of a class of sampled-data systems: application to haptic
interfaces", J. Robotic Systems 14(1), 1997; Colgate & Brown, "Factors affecting the Z-Width of a
haptic display", ICRA 1994), independent of m.  Derivation, per tick with dx_k = x_(k+1) - x_k:
the held spring releases 1/2 K dx_k^2 beyond its stored energy, the damper takes
(B / T) dx_(k-1) dx_k (>= -(|B| / 2T)(dx_(k-1)^2 + dx_k^2)), and the device's damping at least
(b / T) dx_k^2 (Cauchy-Schwarz); summed over any window, no energy is made iff
b / T > K / 2 + |B| / T, and an oscillation at the Nyquist rate (B > 0) or a steady motion (B < 0)
makes energy beyond it.  With the exact sampled velocity v_k = v(t_k) the damper's sample
is B v_k dx_k = B v^2 T + O(T^2), so to first order in T the condition is

    b + B > K T / 2          (exact velocity; for B = 0: K < 2 b / T exactly as above).

Units: b, B [N s/m], T [s], K [N/m].  The function lives with the sampled-data accounting
(``pspm.core.sampled``) so that the config's checks (``scenarios.conditions``, a lower layer) use
the same one.  May import: pspm.core.
"""
from pspm.core.sampled import colgate_bound

__all__ = ["colgate_bound"]
