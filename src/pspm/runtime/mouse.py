"""The operator as a person: the hand's reference from a pointer on the live dashboard.

With ``operator.mode = "mouse"`` the simulated master's operator is not a script: the hand is
the scenario's impedance (``operator.K`` [N/m], ``operator.B`` [N s/m]) pulled towards a
reference that follows the pointer on the dashboard page.  The page sends the pointer as
fractions u in [0, 1] of the pad's width (and height, for a 2-D pointer); ``MouseHand`` maps
them to the master's workspace (``workspace``) along axis 0 (and 1), smooths the reference
with a first-order filter (a pointer moves in steps of a frame; a hand does not) and, while
the button is down, grasps (the hand force acts); button up lets go (the ``release`` phase:
no force).  Axes beyond the pointer's hold their start position.

May import numpy and the config helpers of pspm.sim.run (``axes``).
"""
import math

import numpy as np

from pspm.sim.run import axes

#: time constant of the reference's smoothing filter [s]
HAND_TAU = 0.03
#: smallest workspace span per axis [m] (arm: [rad])
MIN_SPAN = 0.05
#: margin added on each side of the span of the scenario's positions, as a fraction of it
MARGIN = 0.25
#: axes the pointer moves (a 2-D pointer at most)
POINTER_AXES = 2


def pointer_axes(dof):
    """How many axes the dashboard's pointer moves: 1 for 1-DOF, 2 from 2 DOF on."""
    return min(int(dof), POINTER_AXES)


def workspace(cfg):
    """The master's workspace per axis, (lo, hi) [m] (arm: [rad]), each shape (n,).

    It spans the scenario's positions along each axis: both sides' ``x0``, their walls'
    positions, the script's targets and shake amplitudes, widened to at least ``MIN_SPAN`` and
    by ``MARGIN`` of the span on each side (so the hand can push past a wall)."""
    n = cfg["dof"]
    pts = [[] for _ in range(n)]
    for name in ("master", "slave"):
        sc = cfg[name]
        for i, v in enumerate(axes(sc["x0"], n)):
            pts[i].append(float(v))
        w = sc["wall"]
        if w["enabled"]:
            pts[int(w["axis"])].append(float(w["position"]))
    x0 = axes(cfg["master"]["x0"], n)
    for p in cfg["operator"]["phases"]:
        if "target" in p:
            for i, v in enumerate(axes(p["target"], n)):
                pts[i].append(float(v))
        if "amp" in p:
            for i, v in enumerate(axes(p["amp"], n)):
                pts[i] += [float(x0[i] + v), float(x0[i] - v)]
    lo, hi = np.zeros(n), np.zeros(n)
    for i in range(n):
        a, b = min(pts[i]), max(pts[i])
        span = max(b - a, MIN_SPAN)
        c = 0.5 * (a + b)
        lo[i], hi[i] = c - 0.5 * span - MARGIN * span, c + 0.5 * span + MARGIN * span
    return lo, hi


class MouseHand:
    """The hand's reference of the simulated master, set from the dashboard's pointer.

    Parameters
    ----------
    cfg : dict
        Resolved scenario config (``dof``, ``servo_rate``, the master's ``x0``).
    tau : float
        Time constant of the reference's smoothing [s].

    Attributes
    ----------
    lo, hi : ndarray, shape (n,)
        The workspace the pointer spans [m].
    target : ndarray, shape (n,)
        Where the pointer is [m] (the filter's input).
    grasp : bool
        The button is down: the hand holds the master.
    updates : int
        Pointer updates taken.
    """

    def __init__(self, cfg, tau=HAND_TAU):
        n = self.dof = cfg["dof"]
        self.lo, self.hi = workspace(cfg)
        self.k = pointer_axes(n)
        self.Ts = 1.0 / cfg["servo_rate"]
        self.alpha = 1.0 - math.exp(-self.Ts / tau)
        self.target = axes(cfg["master"]["x0"], n).copy()
        self.ref = self.target.copy()           # the smoothed reference at the current tick [m]
        self.grasp = False
        self.updates = 0

    def set(self, u, grasp):
        """The pointer at fractions ``u`` (length ``pointer_axes(dof)``, each in [0, 1], already
        validated) of the pad, the button down (``grasp``) or up."""
        for i in range(self.k):
            self.target[i] = self.lo[i] + float(u[i]) * (self.hi[i] - self.lo[i])
        self.grasp = bool(grasp)
        self.updates += 1

    def over_tick(self, xh, vh, xh_sub, vh_sub):
        """The hand over the coming tick: fills the reference at its start (``xh``, ``vh``, shape
        (n,)) and at the midpoint of each physics substep (``xh_sub``, ``vh_sub``, shape (nsub,
        n)) [m, m/s], a straight line to the filter's next value; returns whether it grasps."""
        nxt = self.ref + self.alpha * (self.target - self.ref)
        v = (nxt - self.ref) / self.Ts
        nsub = xh_sub.shape[0]
        for k in range(nsub):
            xh_sub[k] = self.ref + (k + 0.5) / nsub * (nxt - self.ref)
            vh_sub[k] = v
        xh[:] = self.ref
        vh[:] = v
        self.ref = nxt
        return self.grasp
