"""Sampled-data energy accounting: what the held control (2) really dissipated.

The control (2) is computed at the servo ticks t_j and held over each tick (zero-order hold).
Over tick j the robot moves from x_j to x_{j+1} under the held force tau_j, and the controller's
storage is S = E + 1/2 |x - ybar|_K^2.  The energy the controller takes from the robot, less
what its spring stores, is exactly

    h_j = -tau_j . dx_j - [1/2 |x_{j+1} - ybar|_K^2 - 1/2 |x_j - ybar|_K^2]
        = B v_j . dx_j - 1/2 dx_j' K dx_j            (unsaturated tau_j = -B v_j - K (x_j - ybar))

with dx_j = x_{j+1} - x_j: the sampled spring releases 1/2 dx'K dx over every tick (Colgate's
sampled-data result), which the continuous dissipation int xd'B xd of D_min (5) does not know
about.  h_j is computed from the positions the controller sampled and the force it applied, so
it is exact on a real device from its encoder readings, whatever the plant, over a tick of any
length (a loop stall is one long tick), and with a saturated force (tau_j the force applied).

Readings that are off by up to eps (an encoder count) make the booked work wrong by
sum_j (tau_j - tau_{j-1}) . e_j plus terms at the ends of an interval (summation by parts), so
a bound valid for any reading error |e_i| <= eps_i books sum_j eps . |tau_j - tau_{j-1}| less.

``harvest`` turns an interval's estimate and its exact held bound into the D_min(k-1) and the
charge of the next event (``pspm.event``); a held bound below zero (the held control gave
energy: a stiff contact moving a light link within a tick) is a debt, paid before anything
else, like a saturation charge.  ``pspm.sampling = "continuous"`` keeps the letter of the paper:
D_min (5) as if the control were continuous, which is not passive with a held control.

Units: positions [m] (or [rad]), forces [N] (or [N m]), K [N/m], energies [J].
"""
from numba import njit

#: the event harvests min(D_min estimate, what the held control really dissipated) (default)
SAMPLING_HELD = 0
#: the letter of the paper: D_min (5) as if (2) acted continuously (active with a held control)
SAMPLING_CONTINUOUS = 1
SAMPLINGS = {"held": SAMPLING_HELD, "continuous": SAMPLING_CONTINUOUS}


@njit(cache=True, inline="always")
def held_dissipation(tau, x0, x1, ybar, K):
    """Energy the control (2), held at ``tau`` over one tick, dissipated [J] (may be < 0).

    h = -tau . (x1 - x0) - [1/2 |x1 - ybar|_K^2 - 1/2 |x0 - ybar|_K^2]: the work the robot did
    on the controller less the increase of the coupling spring's energy.

    Parameters
    ----------
    tau : ndarray, shape (n,)
        Force applied over the tick [N] (after saturation).
    x0, x1 : ndarray, shape (n,)
        Positions read at the start and at the end of the tick [m].
    ybar : ndarray, shape (n,)
        Modulated set-position in force over the tick [m].
    K : ndarray, shape (n,)
        Diagonal spring gains [N/m].
    """
    h = 0.0
    for i in range(x0.shape[0]):
        d = x1[i] - x0[i]
        h -= (tau[i] + K[i] * (x0[i] - ybar[i])) * d + 0.5 * K[i] * d * d
    return h


@njit(cache=True, inline="always")
def force_change_bound(tau, tau_prev, eps):
    """Worst error [J] of the booked work from one change of force: sum_i eps_i |dtau_i|.

    Parameters
    ----------
    tau, tau_prev : ndarray, shape (n,)
        Forces applied over this tick and the previous one [N].
    eps : ndarray, shape (n,)
        Bound of the reading error per axis [m] (an encoder count; 0: exact readings).
    """
    s = 0.0
    for i in range(tau.shape[0]):
        d = tau[i] - tau_prev[i]
        s += eps[i] * (d if d >= 0.0 else -d)
    return s


@njit(cache=True, inline="always")
def saturation_work(tau_applied, tau, x0, x1):
    """Energy [J] >= 0 a saturated actuator put in beyond (2) over one tick, charged by
    ``pspm.sampling = "continuous"`` (the held accounting books the applied force itself):
    max(sum_i (tau_applied_i - tau_i) (x1_i - x0_i), 0).

    Parameters
    ----------
    tau_applied, tau : ndarray, shape (n,)
        Force applied over the tick (saturated) and the force (2) asked for [N].
    x0, x1 : ndarray, shape (n,)
        Positions at the start and at the end of the tick [m].
    """
    w = 0.0
    for i in range(x0.shape[0]):
        w += (tau_applied[i] - tau[i]) * (x1[i] - x0[i])
    return w if w > 0.0 else 0.0


@njit(cache=True, inline="always")
def clip_absorbed(tau_applied, tau, x0, x1):
    """Energy [J] >= 0 that a saturated actuator withheld from the motion over one tick, which the
    held dissipation counts and the reservoir may not: max(sum_i (tau_i - tau_applied_i) (x1_i -
    x0_i), 0).

    Where the actuator clips the force (2) asks for and the robot moves with the spring's pull
    (towards ybar), the spring's energy falls by more than the clipped force delivered: the held
    dissipation ``held_dissipation`` (of the force applied) books the difference as dissipated.
    It is not damping: it leaves the stored energy for good, and when the robot later moves
    against the clipped pull the spring's energy rises by more than the robot's work.  Netting
    the second against the first within an interval makes energy over the window between them
    (the pair's stored energy rises more than its ports put in), so the side books only
    ``held_dissipation - clip_absorbed``: the unsaturated held formula B v.dx - 1/2|dx|_K^2 where
    the clip withheld, the applied one where it put in.  0 exactly where nothing clips.

    Parameters
    ----------
    tau_applied, tau : ndarray, shape (n,)
        Force applied over the tick (saturated) and the force (2) asked for [N].
    x0, x1 : ndarray, shape (n,)
        Positions read at the start and at the end of the tick [m].
    """
    w = 0.0
    for i in range(x0.shape[0]):
        w += (tau[i] - tau_applied[i]) * (x1[i] - x0[i])
    return w if w > 0.0 else 0.0


@njit(cache=True, inline="always")
def harvest(sampling, D_est, H, debt):
    """D_min(k-1) and the charge of an event from its interval's accounting.

    Parameters
    ----------
    sampling : int
        ``SAMPLING_HELD`` or ``SAMPLING_CONTINUOUS``.
    D_est : float
        The interval's D_min estimate (5) or the samples bound [J], >= 0.
    H : float
        What the held control dissipated over the interval, less the reading-error bound [J]
        (``held_dissipation`` summed, ``force_change_bound`` subtracted); may be < 0.
    debt : float
        Charge not yet paid [J] >= 0 (earlier debts; in continuous mode also saturation work).

    Returns
    -------
    D_min, charge : float
        Held: D_min = min(D_est, H) >= 0 and a negative H added to the charge.  Continuous:
        D_est and the debt.
    """
    if sampling == SAMPLING_CONTINUOUS:
        return D_est, debt
    if H >= 0.0:
        return (D_est if D_est < H else H), debt
    return 0.0, debt - H


@njit(cache=True, inline="always")
def charge_due(sampling, H, debt):
    """Whether a charge is due now (an event at the same y pays it before it can do harm):
    an unpaid debt, or (held) an interval whose held control gave more than it took."""
    if debt > 0.0:
        return True
    return sampling == SAMPLING_HELD and H < 0.0


def colgate_bound(b, B, T, velocity="backward"):
    """The largest wall stiffness K_max [N/m] that stays passive (K < K_max) on a device of damping b
    (Colgate & Schenkel 1997; derivation: ``pspm.analysis.zwidth``).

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
