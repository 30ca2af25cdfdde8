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

Units: b, B [N s/m], T [s], K [N/m].  May import: nothing of pspm.
"""


def colgate_bound(b, B, T, velocity="backward"):
    """The largest wall stiffness K_max [N/m] that stays passive (K < K_max) on a device of damping b.

    Parameters
    ----------
    b : float
        The device's viscous damping [N s/m] (>= 0).
    B : float
        The wall's damping [N s/m] (any sign).
    T : float
        The servo period [s] (> 0).
    velocity : {"backward", "exact"}
        The velocity estimate of the wall's damper: the backward difference of the readings
        (Colgate & Schenkel's bound, K_max = 2 (b - |B|) / T) or the exact sampled velocity (to
        first order in T, K_max = 2 (b + B) / T).

    Returns
    -------
    float
        K_max [N/m]; <= 0 when no stiffness is passive.
    """
    if T <= 0:
        raise ValueError(f"T: must be > 0, got {T!r}")
    if velocity == "backward":
        return 2.0 * (b - abs(B)) / T
    if velocity == "exact":
        return 2.0 * (b + B) / T
    raise ValueError(f"velocity: must be 'backward' or 'exact', got {velocity!r}")
