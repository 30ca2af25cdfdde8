"""The human operator and the rigid wall.

The operator is an impedance (K_h [N/m], B_h [N s/m]) tracking a hand reference x_h(t) that moves
on continuously, also within a servo tick (``hand_over_tick``), and is scripted as data: a table
of phases, each with an end time, a kind (``PHASE_KINDS``) and per-axis target/amplitude.
During ``release`` the operator lets go (f = 0).  A phase starts where the previous one ended
(after a release: where the device is when grasped again).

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


@njit(cache=True)
def hand_over_tick(kind, t0, t1, start, target, amp, freq, t, dt, xh_sub, vh_sub):
    """The hand over one servo tick: it moves on continuously, so its reference is evaluated at
    the midpoint of every physics substep, t + (k + 1/2) dt.  Fills xh_sub, vh_sub (nsub, n)
    [m, m/s]."""
    nsub, n = xh_sub.shape
    if kind == 1 and not (t0 < t + 0.5 * dt and t + (nsub - 0.5) * dt < t1):
        kind = -1                          # a move that starts or ends within the tick: in full
    if kind == 0 or kind == 2 or kind == 4 or (kind == 1 and t1 <= t0):
        for k in range(nsub):              # a still hand (hold; release and push: unused)
            for i in range(n):
                xh_sub[k, i] = start[i]
                vh_sub[k, i] = 0.0
        return
    if kind == 1:                          # move: w = 1/2 - 1/2 cos(pi s), s = (tau - t0) / T
        T = t1 - t0
        th = np.pi * (t + 0.5 * dt - t0) / T
        c, sn, cd, sd = np.cos(th), np.sin(th), np.cos(np.pi * dt / T), np.sin(np.pi * dt / T)
        for k in range(nsub):
            for i in range(n):
                d = target[i] - start[i]
                xh_sub[k, i] = start[i] + (0.5 - 0.5 * c) * d
                vh_sub[k, i] = 0.5 * np.pi * sn / T * d
            c, sn = c * cd - sn * sd, sn * cd + c * sd        # the angle one substep on
        return
    if kind == 3:                          # shake: start + amp sin(om (tau - t0))
        om = 2.0 * np.pi * freq
        th = om * (t + 0.5 * dt - t0)
        c, sn, cd, sd = np.cos(th), np.sin(th), np.cos(om * dt), np.sin(om * dt)
        for k in range(nsub):
            for i in range(n):
                xh_sub[k, i] = start[i] + amp[i] * sn
                vh_sub[k, i] = amp[i] * om * c
            c, sn = c * cd - sn * sd, sn * cd + c * sd
        return
    for k in range(nsub):
        hand_reference(kind if kind >= 0 else 1, t0, t1, start, target, amp, freq, t + (k + 0.5) * dt,
                       xh_sub[k], vh_sub[k])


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
            for i in range(x.shape[0]):       # (loops: the tick loop runs without an allocator)
                start[i] = x[i]
        else:
            hand_reference(ph_kind[ph], t0, ph_t1[ph], start, ph_target[ph], ph_amp[ph], ph_freq[ph],
                           ph_t1[ph], xh, vh)
            for i in range(x.shape[0]):
                start[i] = xh[i]
        t0 = ph_t1[ph]
        ph += 1
    return ph, t0
