"""What the operator did and felt in a run: the hand's reference replayed, the free-motion windows,
the force's content above a cut-off, a reservoir's dip and its energy budget, and how often PSPM
modulated.  The measurements behind Section III's qualitative claims (``pspm reproduce``).
"""
import numpy as np

from pspm.dynamics.interaction import PUSH, RELEASE, hand_reference, phase_advance

#: moving phases of the operator's script (the hand transfers to a target)
MOVING = ("move", "minjerk")
#: free motion lasts this long after a moving phase ends [s]: at least a round trip of the paper's
#: network (1.4 s), so the master feels the whole of the slave's catch-up
FREE_TAIL = 1.5
#: the cut-off above which force content counts as jitter [Hz]: above the reaches (< 5 Hz) and the
#: physiological tremor (8-12 Hz), so only what the set-position steps add is counted
JITTER_CUTOFF = 20.0


def grasped(res):
    """Boolean per servo tick: the operator holds the master (any phase but release and push)."""
    out = np.zeros(len(res.t), bool)
    t0 = 0.0
    for p in res.config["operator"]["phases"]:
        if p["kind"] not in ("release", "push"):
            out |= (res.t >= t0) & (res.t < p["until"])
        t0 = p["until"]
    return out


def in_contact(res):
    """Boolean per servo tick: the slave is in its wall (all False without a wall)."""
    w = res.config["slave"]["wall"]
    if not w["enabled"]:
        return np.zeros(len(res.t), bool)
    return w["side"] * (res.servo["x"][1][:, w["axis"]] - w["position"]) > 0.0


def free_motion(res, *, tail=FREE_TAIL):
    """Boolean per servo tick: motion in free space, and its windows.

    A tick is in free motion if the operator holds the master, inside a moving phase (``MOVING``)
    or within ``tail`` [s] of its end, and not between the first and the last tick of the slave's
    contact with its wall in that window (an approach ends at the first touch, a retreat starts
    after the last).

    Returns
    -------
    mask : ndarray of bool, shape (N,)
    windows : list of (float, float)
        [t_first, t_last] [s] of each run of consecutive free-motion ticks.
    """
    t, cfg = res.t, res.config
    hold, touch = grasped(res), in_contact(res)
    mask = np.zeros(len(t), bool)
    t0 = 0.0
    for p in cfg["operator"]["phases"]:
        if p["kind"] in MOVING:
            w = hold & (t >= t0) & (t <= min(p["until"] + tail, cfg["duration"]))
            c = np.flatnonzero(w & touch)
            if len(c):
                w[c[0]:c[-1] + 1] = False
            mask |= w
        t0 = p["until"]
    # the windows: runs of the mask
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    windows = [(float(t[a]), float(t[b - 1])) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    return mask, windows


def highpass_rms(signal, dt, cut, mask=None):
    """RMS of ``signal``'s content above ``cut`` [Hz] (an FFT brick-wall high-pass of the whole
    series, sampled every ``dt`` [s]) over the samples in ``mask`` (default all), in its unit."""
    f = np.asarray(signal, float)
    F = np.fft.rfft(f - f.mean())
    F[np.fft.rfftfreq(len(f), dt) < cut] = 0.0
    g = np.fft.irfft(F, len(f))
    g = g if mask is None else g[mask]
    return float(np.sqrt(np.mean(g ** 2))) if len(g) else float("nan")


def force_jitter(res, *, cut=JITTER_CUTOFF):
    """Jitter of the force the master renders on the operator's hand in free motion: RMS of the
    control force tau_1 of (2) above ``cut`` [Hz] over ``free_motion`` [N] (NaN without any), and
    the same of the hand-device force f_1."""
    m, _ = free_motion(res)
    dt = res.t[1] - res.t[0]
    tau, f = res.servo["tau"][0][:, 0], res.servo["f"][0][:, 0]
    if not m.any():
        return float("nan"), float("nan")
    return highpass_rms(tau, dt, cut, m), highpass_rms(f, dt, cut, m)


def free_motion_load(res):
    """Mean |f_1| [N] (the operator's force on the master) and max |x_1 - x_2| [m] over
    ``free_motion`` (NaN without any)."""
    m, _ = free_motion(res)
    if not m.any():
        return float("nan"), float("nan")
    gap = np.linalg.norm(res.servo["x"][0] - res.servo["x"][1], axis=1)
    return float(np.abs(res.servo["f"][0][m]).mean()), float(gap[m].max())


def first_move(cfg):
    """Start [s] of the operator's first moving phase (``MOVING``), or None."""
    t0 = 0.0
    for p in cfg["operator"]["phases"]:
        if p["kind"] in MOVING:
            return t0
        t0 = p["until"]
    return None


def reservoir_dip(res, side=1, *, t_from=None):
    """The lowest value of reservoir E of ``side`` (0 master, 1 slave) from ``t_from`` [s] (default:
    the first moving phase's start) and the budget of the events that led there.

    Returns
    -------
    dict
        ``E_before`` [J] (E at t_from), ``E_min`` [J], ``t_min`` [s], ``drop`` = E_before - E_min
        [J]; over the events in [t_from, t_min]: ``dP`` (the modulated spring energy jumps paid),
        ``Dmin`` (harvested), ``loss`` = sum (D - D_min) (the harvesting error eq. (6) is about),
        ``dEy``, ``dEx``, ``dEd`` [J]; at t_min: ``spring`` = 1/2 |x - ybar|_K^2 and ``kinetic`` [J].
    """
    t = res.t
    t_from = (first_move(res.config) or 0.0) if t_from is None else t_from
    E = res.servo["E"][side]
    j = int(np.searchsorted(t, t_from))
    i = j + int(np.argmin(E[j:]))
    e = res.events[side]
    w = (e["t"] > t[j]) & (e["t"] <= t[i])      # the servo row of tick j shows E after its event
    K = np.broadcast_to(np.asarray(res.config[("master", "slave")[side]]["K"], float), (res.config["dof"],))
    d = res.servo["x"][side][i] - res.servo["ybar"][side][i]
    return {"t_from": float(t_from), "E_before": float(E[j]), "E_min": float(E[i]), "t_min": float(t[i]),
            "drop": float(E[j] - E[i]), "dP": float(e["dP"][w].sum()), "Dmin": float(e["Dmin_prev"][w].sum()),
            "loss": float((e["D"][w] - e["Dmin_prev"][w]).sum()), "dEy": float(e["dEy"][w].sum()),
            "dEx": float(e["dEx"][w].sum()), "dEd": float(e["dEd"][w].sum()),
            "spring": float(0.5 * (K * d * d).sum()), "kinetic": float(res.servo["ke"][side][i])}


def reach_lows(res, side=1, *, tail=FREE_TAIL):
    """The lowest reservoir energy E of ``side`` [J] over each moving phase (``MOVING``) and the
    ``tail`` [s] after it, in order."""
    out, t0 = [], 0.0
    E = res.servo["E"][side]
    for p in res.config["operator"]["phases"]:
        w = (res.t >= t0) & (res.t <= p["until"] + tail)
        if p["kind"] in MOVING and w.any():
            out.append(float(E[w].min()))
        t0 = p["until"]
    return out


def modulated_fraction(res, side, t0=0.0, t1=np.inf):
    """Fraction of ``side``'s PSPM events in [t0, t1) [s] with ybar != y (None without events) and
    the largest |ybar - y| among them [m]."""
    e = res.events[side]
    w = (e["t"] >= t0) & (e["t"] < t1)
    if not w.any():
        return None, 0.0
    gap = np.abs(e["ybar"][w] - e["y"][w]).max(axis=1)
    return float((gap > 1e-12).mean()), float(gap.max())


def hand_trajectory(res):
    """The hand's reference x_h, v_h at the servo ticks [m, m/s], shape (N, n) each, replayed from
    the script with the master's logged positions, as the simulator's loop computes it (NaN
    while the operator lets go or pushes)."""
    from pspm.sim.run import phase_arrays

    cfg = res.config
    n = cfg["dof"]
    t1, kind, target, amp, freq, _ = phase_arrays(cfg["operator"], n)
    start = res.servo["x"][0][0].copy()
    xh, vh, sx, sv = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    X, V = np.full((len(res.t), n), np.nan), np.full((len(res.t), n), np.nan)
    ph, t0 = 0, 0.0
    for k, t in enumerate(res.t):
        ph, t0 = phase_advance(t, ph, t1, kind, target, amp, freq, t0, start, res.servo["x"][0][k].copy(), sx, sv)
        if kind[ph] != RELEASE and kind[ph] != PUSH:
            hand_reference(kind[ph], t0, t1[ph], start, target[ph], amp[ph], freq[ph], t, xh, vh)
            X[k], V[k] = xh, vh
    return X, V


def reach_speeds(res):
    """Peak hand speed [m/s] of each minimum-jerk phase, from ``hand_trajectory`` (in order)."""
    _, V = hand_trajectory(res)
    out, t0 = [], 0.0
    for p in res.config["operator"]["phases"]:
        w = (res.t >= t0) & (res.t < p["until"])
        if p["kind"] == "minjerk" and w.any():
            out.append(float(np.nanmax(np.linalg.norm(V[w], axis=1))))
        t0 = p["until"]
    return out
