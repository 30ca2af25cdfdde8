"""The human operator and the rigid wall.

The operator is an impedance (K_h [N/m], B_h [N s/m]) tracking a hand reference x_h(t) that moves
on continuously, also within a servo tick (``hand_over_tick``), and is scripted as data: a table
of phases, each with an end time, a kind (``PHASE_KINDS``) and per-axis target/amplitude.
During ``release`` the operator lets go (f = 0).  A phase starts where the previous one ended
(after a release: where the device is when grasped again).

A human-like hand: ``minjerk`` phases are minimum-jerk reaches (Flash & Hogan 1985), and ``hold``
and ``minjerk`` phases may carry a physiological tremor, a sinusoid of sub-millimetre amplitude
``amp`` at ``freq`` (8-12 Hz) under a Hann-like envelope that starts and ends the phase with zero
displacement and velocity (so phases join without a step of the hand's force).  Its frequency is drawn from
the run's seed by the config (``tremor_frequencies``), never from hidden state.

The wall is a stiff unilateral spring-damper on one coordinate: penetration p = s (x_a - x_w)
for side s = +1 (wall blocks x_a > x_w) or -1; force f_a = -s max(0, K_w p + B_w s xd_a) while
p > 0, never pulling.
"""
import numpy as np
from numba import njit

from pspm.core.inlining import INTERNAL

#: hold: stay at the phase's start point; move: smooth (cosine) transfer from the start point to
#: ``target`` over the phase; release: f = 0; shake: start point + amp sin(2 pi freq (t - t0));
#: push: an open-loop force ``force`` [N] (an impulsive push when the phase is short); minjerk:
#: minimum-jerk transfer to ``target`` over the phase, peak speed 1.875 |target - start| / T.
#: hold and minjerk add the tremor amp e(t) sin(2 pi freq (t - t0)) when freq > 0.
#: chirp: start point + amp sin(2 pi phi(t)), its frequency phi'(t) swept linearly from ``freq`` at
#: the phase's start to ``freq_end`` at its end (the Z-width excitation of a hand in contact); the
#: compiled records carry freq_end in the phase's ``target`` slot (a chirp has no target).
PHASE_KINDS = {"hold": 0, "move": 1, "release": 2, "shake": 3, "push": 4, "minjerk": 5, "chirp": 6}
CHIRP = PHASE_KINDS["chirp"]
RELEASE, PUSH = PHASE_KINDS["release"], PHASE_KINDS["push"]
#: the tremor's envelope rises over this time at a phase's start and falls over it at its end
#: (at most half the phase each) [s]
TREMOR_RAMP = 0.2


def tremor_frequencies(rng, count, band):
    """Frequencies of ``count`` tremor phases [Hz], drawn uniformly in ``band`` = (lo, hi) [Hz].

    Parameters
    ----------
    rng : numpy.random.Generator
        The explicit source of randomness (the config passes one seeded from the run's seed).
    count : int
        How many phases.
    band : tuple of float
        (lo, hi) [Hz], physiological tremor 8-12 Hz.

    Returns
    -------
    ndarray, shape (count,)
    """
    lo, hi = band
    return rng.uniform(lo, hi, count)


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _region(tau, T):
    """Where tau [s] lies in a phase of length T [s] for the tremor's envelope: 0 outside (e = 0),
    1 rising, 2 steady (e = 1), 3 falling; and the ramps' length r [s]."""
    r = min(TREMOR_RAMP, 0.5 * T)
    if T <= 0.0 or tau <= 0.0 or tau >= T:
        return 0, r
    if tau < r:
        return 1, r
    if tau > T - r:
        return 3, r
    return 2, r


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _envelope(tau, T):
    """The tremor's envelope e and de/dtau [1/s] at tau [s] into a phase of length T [s]:
    e = sin^2(pi tau / (2 r)) = 1/2 - 1/2 cos(pi tau / r) rises over r = min(TREMOR_RAMP, T / 2),
    1 between, falls the same way over the last r; e and de/dtau vanish at both ends."""
    reg, r = _region(tau, T)
    if reg == 0:
        return 0.0, 0.0
    if reg == 1:
        return 0.5 - 0.5 * np.cos(np.pi * tau / r), 0.5 * np.pi / r * np.sin(np.pi * tau / r)
    if reg == 3:
        u = T - tau
        return 0.5 - 0.5 * np.cos(np.pi * u / r), -0.5 * np.pi / r * np.sin(np.pi * u / r)
    return 1.0, 0.0


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _minjerk(t0, t1, t):
    """Minimum-jerk fraction w = s^3 (10 - 15 s + 6 s^2) of the way at t [s] through [t0, t1] and
    dw/dt [1/s] (s clamped to [0, 1])."""
    T = t1 - t0
    s = min(max((t - t0) / T, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s)), 30.0 * s * s * (1.0 - s) * (1.0 - s) / T


@njit(cache=True, error_model="numpy", _nrt=False)
def hand_reference(kind, t0, t1, start, target, amp, freq, t, xh, vh):
    """Hand position xh [m] and velocity vh [m/s] (filled, shape (n,)) at time t [s] inside a
    phase [t0, t1] [s] of ``kind`` (``PHASE_KINDS``) from ``start`` (n,) [m] to ``target`` (n,)
    [m]; ``amp`` (n,) [m] and ``freq`` [Hz]: the shake's, or the tremor's (hold, minjerk), or a
    chirp's start frequency (its end frequency [Hz] in ``target[0]``)."""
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
    elif kind == 6:                        # chirp: phi(tau) = f0 tau + (f1 - f0) tau^2 / (2 T), tau in [0, T]
        T = t1 - t0
        tau = min(max(t - t0, 0.0), T) if T > 0.0 else 0.0
        df = (target[0] - freq) / T if T > 0.0 else 0.0
        ph = 2.0 * np.pi * (freq * tau + 0.5 * df * tau * tau)
        om = 2.0 * np.pi * (freq + df * tau)
        for i in range(n):
            xh[i] = start[i] + amp[i] * np.sin(ph)
            vh[i] = amp[i] * om * np.cos(ph)
    elif kind == 5:                        # minimum jerk: w = s^3 (10 - 15 s + 6 s^2)
        w, dw = _minjerk(t0, t1, t)
        for i in range(n):
            xh[i] = start[i] + w * (target[i] - start[i])
            vh[i] = dw * (target[i] - start[i])
    else:
        for i in range(n):
            xh[i] = start[i]
            vh[i] = 0.0
    if (kind == 0 or kind == 5) and freq > 0.0:    # the tremor
        e, de = _envelope(t - t0, t1 - t0)
        if e > 0.0 or de != 0.0:
            th = 2.0 * np.pi * freq * (t - t0)
            sn, c = np.sin(th), np.cos(th)
            for i in range(n):
                xh[i] += amp[i] * e * sn
                vh[i] += amp[i] * (de * sn + e * 2.0 * np.pi * freq * c)


def hand_memo():
    """The ``memo`` of ``hand_over_tick``: empty (NaN keys)."""
    return np.full(6, np.nan)


@njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
def _cos_sin(a, memo, j):
    """(cos a, sin a), remembered in memo[j:j + 3] under the key a: the per-substep rotation of a
    phase is the same at every tick of it, so it is computed once (the same values)."""
    if memo[j] != a:                      # (a NaN key never matches)
        memo[j] = a
        memo[j + 1] = np.cos(a)
        memo[j + 2] = np.sin(a)
    return memo[j + 1], memo[j + 2]


@njit(cache=True, error_model="numpy", _nrt=False)
def hand_over_tick(kind, t0, t1, start, target, amp, freq, t, dt, xh_sub, vh_sub, memo):
    """The hand over one servo tick: it moves on continuously, so its reference is evaluated at
    the midpoint of every physics substep, t + (k + 1/2) dt.  Fills xh_sub, vh_sub (nsub, n)
    [m, m/s]; ``memo`` (6,) keeps the rotations by one substep between calls (``hand_memo()``
    to start; any memo gives the same result)."""
    nsub, n = xh_sub.shape
    if kind == 1 and not (t0 < t + 0.5 * dt and t + (nsub - 0.5) * dt < t1):
        kind = -1                          # a move that starts or ends within the tick: in full
    if kind == 5 or (kind == 0 and freq > 0.0):
        first, r = _region((t + 0.5 * dt) - t0, t1 - t0) if freq > 0.0 else (0, 0.0)
        if freq > 0.0 and first != _region((t + (nsub - 0.5) * dt) - t0, t1 - t0)[0]:
            kind = -2 - kind               # the tremor's envelope changes form within the tick: in full
        else:                              # hold or minjerk, and the tremor by recurrences
            for k in range(nsub):
                w, dw = (0.0, 0.0) if kind == 0 else _minjerk(t0, t1, t + (k + 0.5) * dt)
                for i in range(n):
                    xh_sub[k, i] = start[i] + w * (target[i] - start[i])
                    vh_sub[k, i] = dw * (target[i] - start[i])
            if first == 0:
                return
            om = 2.0 * np.pi * freq
            tau = (t + 0.5 * dt) - t0
            c, sn = np.cos(om * tau), np.sin(om * tau)
            cd, sd = _cos_sin(om * dt, memo, 0)
            # the envelope's angle pi tau / r (rising) or pi (T - tau) / r (falling), one substep on
            ce, se, cde, sde = 1.0, 0.0, 1.0, 0.0
            if first != 2:                 # rising or falling (steady: e = 1)
                ph = np.pi * tau / r if first == 1 else np.pi * ((t1 - t0) - tau) / r
                ce, se = np.cos(ph), np.sin(ph)
                cde, sde = _cos_sin(np.pi * dt / r, memo, 3)
                sde = (1.0 if first == 1 else -1.0) * sde
            for k in range(nsub):
                if first == 2:
                    e, de = 1.0, 0.0
                else:
                    e = 0.5 - 0.5 * ce
                    de = (0.5 if first == 1 else -0.5) * np.pi / r * se
                for i in range(n):
                    xh_sub[k, i] += amp[i] * e * sn
                    vh_sub[k, i] += amp[i] * (de * sn + e * om * c)
                c, sn = c * cd - sn * sd, sn * cd + c * sd
                if first != 2:
                    ce, se = ce * cde - se * sde, se * cde + ce * sde
            return
    if kind == 0 or kind == 2 or kind == 4 or (kind == 1 and t1 <= t0):
        for k in range(nsub):              # a still hand (hold; release and push: unused)
            for i in range(n):
                xh_sub[k, i] = start[i]
                vh_sub[k, i] = 0.0
        return
    if kind == 1:                          # move: w = 1/2 - 1/2 cos(pi s), s = (tau - t0) / T
        T = t1 - t0
        th = np.pi * (t + 0.5 * dt - t0) / T
        c, sn = np.cos(th), np.sin(th)
        cd, sd = _cos_sin(np.pi * dt / T, memo, 0)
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
        c, sn = np.cos(th), np.sin(th)
        cd, sd = _cos_sin(om * dt, memo, 0)
        for k in range(nsub):
            for i in range(n):
                xh_sub[k, i] = start[i] + amp[i] * sn
                vh_sub[k, i] = amp[i] * om * c
            c, sn = c * cd - sn * sd, sn * cd + c * sd
        return
    # the cases above marked to be done in full: -1 a move, -2 a hold, -7 a minjerk (with a tremor);
    # a chirp (its phase is not a rotation by a fixed angle per substep) always
    kind = 1 if kind == -1 else -2 - kind if kind <= -2 else kind
    for k in range(nsub):
        hand_reference(kind, t0, t1, start, target, amp, freq, t + (k + 0.5) * dt, xh_sub[k], vh_sub[k])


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


@njit(cache=True, error_model="numpy", _nrt=False)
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


@njit(cache=True, error_model="numpy")
def hand_tick(t, ph, t0, ph_t1, ph_kind, ph_target, ph_amp, ph_freq, ph_force, start, x, dt, xh, vh, xh_sub,
              vh_sub, memo, push):
    """The operator at servo tick t [s] of a device's own loop (``sim.device``, ``sim.wall``).

    Advances the phase table (``phase_advance``: phase ``ph`` started at ``t0`` [s] from
    ``start``), fills the hand at the tick ``xh, vh`` (n,) [m, m/s], and through it ``xh_sub,
    vh_sub`` at the substeps' midpoints of ``dt`` [s] while grasped (``hand_over_tick``), and the
    open-loop ``push`` (n,) [N] of a push phase (0 otherwise).  ``x`` (n,) [m]: the device, where a
    phase after a release starts.

    Returns
    -------
    ph : int
        The phase at t.
    t0 : float
        Its start [s].
    grasp : bool
        Whether the operator holds the device (neither release nor push).
    """
    ph, t0 = phase_advance(t, ph, ph_t1, ph_kind, ph_target, ph_amp, ph_freq, t0, start, x, xh, vh)
    k = ph_kind[ph]
    hand_reference(k, t0, ph_t1[ph], start, ph_target[ph], ph_amp[ph], ph_freq[ph], t, xh, vh)
    grasp = k != RELEASE and k != PUSH
    if grasp:
        hand_over_tick(k, t0, ph_t1[ph], start, ph_target[ph], ph_amp[ph], ph_freq[ph], t, dt, xh_sub, vh_sub,
                       memo)
    for i in range(push.shape[0]):
        push[i] = ph_force[ph, i] if k == PUSH else 0.0
    return ph, t0, grasp
