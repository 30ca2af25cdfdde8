"""The human operator and the rigid wall.

The operator is an impedance (K_h [N/m], B_h [N s/m]) tracking a hand reference x_h(t) that is
scripted as data: a table of phases, each with an end time, a kind (``PHASE_KINDS``) and
per-axis target/amplitude.  During ``release`` the operator lets go (f = 0).  A phase starts
where the previous one ended (after a release: where the device is when grasped again).

The wall is a stiff unilateral spring-damper on one coordinate: penetration p = s (x_a - x_w)
for side s = +1 (wall blocks x_a > x_w) or -1; force f_a = -s max(0, K_w p + B_w s xd_a) while
p > 0, never pulling.
"""
import numpy as np
from numba import njit

#: hold: stay at the phase's start point; move: smooth (cosine) transfer from the start point to
#: ``target`` over the phase; release: f = 0; shake: start point + amp sin(2 pi freq (t - t0));
#: push: an open-loop force ``force`` [N] (an impulsive push when the phase is short).
PHASE_KINDS = {"hold": 0, "move": 1, "release": 2, "shake": 3, "push": 4}
RELEASE, PUSH = PHASE_KINDS["release"], PHASE_KINDS["push"]


@njit(cache=True)
def hand_reference(kind, t0, t1, start, target, amp, freq, t, xh, vh):
    """Hand position xh and velocity vh (filled, shape (n,)) at time t inside a phase [t0, t1]."""
    n = start.shape[0]
    if kind == 1:
        T = t1 - t0
        s = min(max((t - t0) / T, 0.0), 1.0)
        w = 0.5 - 0.5 * np.cos(np.pi * s)
        dw = 0.5 * np.pi * np.sin(np.pi * s) / T if 0.0 < s < 1.0 else 0.0
        for i in range(n):
            xh[i] = start[i] + w * (target[i] - start[i])
            vh[i] = dw * (target[i] - start[i])
    elif kind == 3:
        om = 2.0 * np.pi * freq
        for i in range(n):
            xh[i] = start[i] + amp[i] * np.sin(om * (t - t0))
            vh[i] = amp[i] * om * np.cos(om * (t - t0))
    else:
        for i in range(n):
            xh[i] = start[i]
            vh[i] = 0.0


@njit(cache=True, inline="always")
def operator_force(Kh, Bh, xh, vh, x, v):
    """Operator force on one axis [N] while grasping: K_h (x_h - x) + B_h (v_h - v)."""
    return Kh * (xh - x) + Bh * (vh - v)


@njit(cache=True, inline="always")
def wall_force(side, xw, Kw, Bw, x, v):
    """Unilateral wall force [N] on the wall's coordinate (position x, velocity v); never pulls."""
    p = side * (x - xw)
    if p > 0.0:
        push = Kw * p + Bw * side * v
        if push > 0.0:
            return -side * push
    return 0.0


@njit(cache=True)
def phase_advance(t, ph, ph_t1, ph_kind, ph_target, ph_amp, ph_freq, t0, start, x, xh, vh):
    """Move the operator script to the phase containing time t [s]; returns (ph, t0).

    A new phase starts where the hand was at the end of the old one, or where the device is
    (x) if the operator had let go or only pushed.  ``start`` (n,) is updated in place;
    xh, vh are scratch space.
    """
    while ph < ph_t1.shape[0] - 1 and t >= ph_t1[ph]:
        if ph_kind[ph] == RELEASE or ph_kind[ph] == PUSH:
            start[:] = x
        else:
            hand_reference(ph_kind[ph], t0, ph_t1[ph], start, ph_target[ph], ph_amp[ph], ph_freq[ph],
                           ph_t1[ph], xh, vh)
            start[:] = xh
        t0 = ph_t1[ph]
        ph += 1
    return ph, t0
