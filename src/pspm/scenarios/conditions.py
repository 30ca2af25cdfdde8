"""What a held control (2) needs to be passive at its servo rate: the conditions checked at config
time, before a run (``scenarios.config.validate``).

The control (2), tau_j = -B v_j - K (x_j - ybar), is computed at the servo ticks and held over each
tick of T = 1 / servo_rate.  On the side's free body of inertia M (the point mass, or the arm's
M(q)), with the velocity sampled exactly, one tick maps (x - ybar, v) linearly, with the
characteristic polynomial (per mode, M, K, B scalars)

    z^2 - (2 - (B T + K T^2 / 2) / M) z + (1 - B T / M + K T^2 / (2 M)),

whose roots lie inside the unit circle (Jury) iff

    K T / 2 < B   (Colgate's condition: the held spring releases 1/2 K dx^2 a tick, which the
                   damper must take back; at B < K T / 2 the controller makes energy at every
                   tick the body moves), and
    B T < 2 M     (the held damper does not overshoot: at B T > 2 M it reverses the velocity and
                   grows it, every tick).

Outside them the held control gives energy whenever the body moves, by more every tick: the
debt PSPM books is never paid for long, whatever the reservoir.  pspm refuses such a config with
the key and the bound, unless ``pspm.allow_active = true`` (``--allow-active``), which runs it
and reports it NOT PASSIVE with the reason.

For a 2-link arm the damper's condition is taken over the whole workspace: B T < 2 M(q) in the
matrix sense, max over q of the largest generalized eigenvalue of (B, M(q)) times T below 2
(for diagonal B = b I: b T < 2 lambda_min of M(q) over q).  The conditions are necessary
(the free body, the exact velocity); the filtered velocity of an encoder, a wall or the
operator's hand can make a config active that passes them, which the windowed margin of the run
then shows.

Units: K [N/m] (arm [N m/rad]), B [N s/m] ([N m s/rad]), M [kg] ([kg m^2]), T [s].
May import: numpy, pspm.core, pspm.dynamics.
"""
from collections import namedtuple

import numpy as np

from pspm.core.sampled import colgate_bound
from pspm.dynamics.robots import arm_params, mass_matrix_np

#: One condition a config breaks: ``key`` (the config key to change), ``message`` (one line: the
#: condition, the bound, the value), ``reason`` (a short name: "damper-overshoot", "colgate").
Violation = namedtuple("Violation", ["key", "message", "reason"])

#: q2 samples of the arm's workspace for the inertia bound (M depends on q2 only, through cos q2)
ARM_SAMPLES = 721


def _axes(v, n):
    return np.broadcast_to(np.asarray(v, float), (n,)).astype(float)


def inertia_bound(side, n):
    """The side's inertia over the workspace: a list of (n, n) matrices M [kg] ([kg m^2]) that
    bound it (the point mass: diag(mass); the arm: M(q) sampled over q2 in [0, pi], both ends
    included, M being even and 2 pi-periodic in q2)."""
    if side["model"] == "arm2":
        mp = arm_params(side["link_mass"], side["link_length"])
        return [mass_matrix_np(mp, q2) for q2 in np.linspace(0.0, np.pi, ARM_SAMPLES)]
    return [np.diag(_axes(side["mass"], n))]


def damper_rate(side, n):
    """max over the workspace of the largest generalized eigenvalue of (diag(B), M) [1/s]: the
    held damper overshoots when this times T exceeds 2."""
    B = np.diag(_axes(side["B"], n))
    worst = 0.0
    for M in inertia_bound(side, n):
        L = np.linalg.cholesky(M)
        Li = np.linalg.inv(L)
        worst = max(worst, float(np.linalg.eigvalsh(Li @ B @ Li.T)[-1]))
    return worst


def wall_velocity(cfg):
    """The velocity estimate of mode wall's damper for the bound (``analysis.zwidth``): 'exact' or
    'backward' (the encoder's filtered estimate: 'exact' without an encoder, else taken as
    'backward', which the low-pass filter makes approximate)."""
    m = cfg["master"]
    vel = m.get("velocity", "filtered")
    if vel == "filtered":
        return "backward" if any(q > 0 for q in np.atleast_1d(m["encoder"])) else "exact"
    return vel


def wall_violations(cfg):
    """Mode wall's conditions (``pspm.sim.wall``) that ``cfg`` breaks.

    The plain wall (``pd``, pspm.enabled false) is passive iff the device's damping b covers what
    the held wall makes: K_w < ``analysis.zwidth.colgate_bound`` (b, B_w, T) (Colgate & Schenkel:
    b > K_w T / 2 + |B_w| with the backward difference, b + B_w > K_w T / 2 with the exact
    velocity).  PSPM keeps the wall's set-position passive for any K_w, giving way when its
    reservoir is empty, but not a damper it does not modulate: |B_w| T < 2 M (the held damper does
    not overshoot), and a negative B_w only where the trusted damping b_t covers it (B_w + b_t >= 0).
    """
    T = 1.0 / float(cfg["servo_rate"])
    m, w = cfg["master"], cfg["wall"]
    b = float(np.atleast_1d(m["friction"])[0])
    bt = float(np.atleast_1d(m.get("friction_trusted", 0.0))[0])
    M = float(np.atleast_1d(m["mass"])[0])
    K, B = float(w["K"]), float(w["B"])
    rate = cfg["servo_rate"]
    out = []
    if cfg["pspm"]["enabled"]:
        if abs(B) * T >= 2.0 * M:
            out.append(Violation("wall.B", (
                f"wall.B: the held damper overshoots at servo_rate = {rate:g} Hz: |B_w| T must be < 2 M (the device's "
                f"mass M = {M:.4g} kg), i.e. |B_w| < {2.0 * M / T:.4g} N s/m, got B_w = {B:g}"), "damper-overshoot"))
        if B + bt < 0.0:
            out.append(Violation("wall.B", (
                f"wall.B: a negative wall damping acts beside the set-position PSPM modulates: B_w must be >= "
                f"-master.friction_trusted = {-bt:.4g} N s/m, got B_w = {B:g}"), "negative-damping"))
        return out
    vel = wall_velocity(cfg)
    Kmax = colgate_bound(b, B, T, vel)
    if K >= Kmax:
        rule = "2 (b - |B_w|) / T" if vel == "backward" else "2 (b + B_w) / T"
        out.append(Violation("wall.K", (
            f"wall.K: the plain wall makes energy at servo_rate = {rate:g} Hz (Colgate & Schenkel, {vel} velocity): "
            f"K_w must be < {rule} = {Kmax:.6g} N/m (master.friction b = {b:g} N s/m, wall.B = {B:g}), "
            f"got K_w = {K:g}"), "colgate"))
    return out


def held_violations(cfg):
    """The conditions above that ``cfg`` (a resolved config) breaks, as ``Violation`` s (empty: none).

    Checked where PSPM keeps the side passive (``pspm.enabled``): both robots in teleoperation,
    the device in haptic mode (the virtual proxy (7) is passive for any step); mode wall:
    ``wall_violations`` (the plain wall's too)."""
    if cfg["mode"] == "wall":
        return wall_violations(cfg)
    if not cfg["pspm"]["enabled"]:
        return []
    n = int(cfg["dof"])
    T = 1.0 / float(cfg["servo_rate"])
    out = []
    sides = ("master",) if cfg["mode"] == "haptic" else ("master", "slave")
    unit = "N m s/rad" if any(cfg[s]["model"] == "arm2" for s in sides) else "N s/m"
    for s in sides:
        d = cfg[s]
        K, B = _axes(d["K"], n), _axes(d["B"], n)
        rate = damper_rate(d, n)
        if rate * T >= 2.0:
            lam = min(float(np.linalg.eigvalsh(M)[0]) for M in inertia_bound(d, n))
            what = "lambda_min of the arm's M(q) over q" if d["model"] == "arm2" else "its mass"
            out.append(Violation(f"{s}.B", (
                f"{s}.B: the held damper overshoots at servo_rate = {cfg['servo_rate']:g} Hz: B T must be < "
                f"2 M ({what}: M = {lam:.4g}), i.e. B < {2.0 * float(np.max(B)) / (rate * T):.4g} {unit} "
                f"(B T / M up to {rate * T:.3g}), got B = {_fmt(B)}"), "damper-overshoot"))
        low = B < 0.5 * K * T
        if np.any(low):
            i = int(np.argmax(low))
            out.append(Violation(f"{s}.B", (
                f"{s}.B: the held spring makes energy at servo_rate = {cfg['servo_rate']:g} Hz (Colgate): B must be "
                f">= K T / 2 = {0.5 * K[i] * T:.4g} {unit} on axis {i} (K = {K[i]:g}), got B = {_fmt(B)}"), "colgate"))
    return out


def _fmt(v):
    return f"{v[0]:g}" if len(set(v.tolist())) == 1 else "[" + ", ".join(f"{e:g}" for e in v) + "]"
