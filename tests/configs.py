"""Random valid configs over the whole config space, for property tests (hypothesis).

``random_config(draw)`` draws a teleoperation or haptic run: light frictionless devices, point
masses in 1-3 DOF or 2-link arms, stiff and soft gains, servo 250-2000 Hz, packets every 1-20
ms, delays up to 2 s, loss, duplication, both D_min modes, echo on and off, the IIR, actuator
saturation, reservoirs from 1e-6 to 1 J, walls, and a random operator script.  It returns the
``--set`` overrides of a base scenario (``contact`` or ``arm-2link`` for teleoperation,
``haptic-push`` for haptics), so every draw goes through the validating config loader.

The draws respect what makes a sampled controller meaningful at all on its robot, with M the
smallest inertia (the point mass, or the arm's smallest eigenvalue of M(q) over q) and Ts the
servo period (``resolved``): the held damper does not overshoot, B Ts <= M / 2 (at B Ts > 2 M
it is unstable by itself, PSPM or not); Colgate's condition for the held spring, B >= K Ts / 2;
the spring resolved by the servo rate, K Ts^2 <= M / 4 (omega Ts <= 1/2), and the hand's and
the wall's impedance resolved more finely, k Ts^2 <= M / 16 and b Ts <= M / 4 (omega Ts <=
1/4: the tick-sampled f.v of the run logs, which the shared checker compares with the exact port
work, then measures it to its 20 %).  Outside the first three the held control (2) gives energy
every tick, a debt no reservoir can pay for long.
"""
import os

import numpy as np
from hypothesis import strategies as st

#: examples per property over these configs: 200 (the CI profile); PSPM_EXAMPLES=2000 (or more)
#: for a long local run
EXAMPLES = int(os.environ.get("PSPM_EXAMPLES", "200"))


def _axes(draw, n, lo, hi, log=False):
    f = (lambda: draw(st.floats(lo, hi))) if not log else (lambda: 10 ** draw(st.floats(lo, hi)))
    return [f() for _ in range(n)] if n > 1 else f()


def arm_min_inertia(link_mass, link_length):
    """Smallest eigenvalue of the arm's M(q) over q [kg m^2] (uniform slender links, as the
    simulator builds them)."""
    m1, m2 = link_mass
    l1, l2 = link_length
    lc1, lc2, I1, I2 = l1 / 2, l2 / 2, m1 * l1 ** 2 / 12, m2 * l2 ** 2 / 12
    lam = np.inf
    for c in np.cos(np.linspace(0.0, np.pi, 181)):
        m01 = m2 * (lc2 ** 2 + l1 * lc2 * c) + I2
        M = np.array([[m1 * lc1 ** 2 + I1 + m2 * (l1 ** 2 + lc2 ** 2 + 2 * l1 * lc2 * c) + I2, m01],
                      [m01, m2 * lc2 ** 2 + I2]])
        lam = min(lam, float(np.linalg.eigvalsh(M)[0]))
    return lam


def resolved(draw, M, Ts, lo, hi, *, stiffness, fine=False):
    """A gain drawn in [lo, hi] and brought into the range a sampled controller resolves on
    inertia M at period Ts: a stiffness k Ts^2 <= M / 4, a damping b Ts <= M / 2 (``fine``, for
    the hand and the wall: M / 16 and M / 4)."""
    cap = (0.25 * M / Ts ** 2 if stiffness else 0.5 * M / Ts) * (0.25 if fine and stiffness else 0.5 if fine else 1.0)
    return min(draw(st.floats(lo, hi)), cap)


def _phases(draw, n, arm, duration, Bh, step):
    """A random operator script.  The force steps a phase change makes (a push, a shake whose
    reference starts at full speed under the hand's damping B_h) are kept below ``step`` [N]: the
    shared checker's portwork test compares the exact port work with the trapezoid of the force
    and velocity sampled at the ticks, which puts half a tick of a force step into the tick before
    (a grasp of a moving device steps by B_h v: ``smooth_hand`` keeps B_h <= 0.5 N s/m too)."""
    kinds = st.sampled_from(["hold", "move", "release", "shake", "push"])
    t, out = 0.0, []
    span = 0.6 if arm else 0.08          # joint angles [rad] or positions [m]
    for _ in range(draw(st.integers(1, 4))):
        t += draw(st.floats(0.05, 0.6 * duration))
        k = draw(kinds)
        p = {"until": round(t, 4), "kind": k}
        if k == "move":
            p["target"] = _axes(draw, n, -span, span)
        elif k == "shake":
            freq = draw(st.floats(0.5, 10.0))
            cap = min(0.6 * span, step / (max(Bh) * 2 * np.pi * freq + 1e-9))
            p["amp"] = _axes(draw, n, 0.0, cap)
            p["freq"] = freq
        elif k == "push":
            p["force"] = _axes(draw, n, -step, step)
        out.append(p)
    out.append({"until": round(t + 10.0 * duration, 4), "kind": draw(st.sampled_from(["release", "hold"]))})
    return out


def _toml(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml(e)}" for k, e in v.items()) + "}"
    return repr(float(v)) if isinstance(v, float) else str(v)


@st.composite
def random_config(draw, *, haptic=None, arm=None, duration=(0.5, 2.5), encoder=False,
                  rates=(250.0, 500.0, 1000.0, 2000.0), smooth_hand=False):
    """(base scenario, overrides list of 'key=TOML') of a random valid run (servo rates [Hz]
    drawn from ``rates``; ``smooth_hand``: small force steps at phase changes, see ``_phases``,
    and walls soft enough, k Ts^2 <= 4e-3 kg, that the tick-sampled trapezoid of an impact's work
    misses at most k v^2 Ts^2 / 8 <= 0.5 mJ at 1 m/s: the kink at contact falls inside a tick;
    their damping <= 0.5 N s/m, as its force steps by w_B v when the body leaves the wall)."""
    mode_haptic = draw(st.booleans()) if haptic is None else haptic
    use_arm = (not mode_haptic) and (draw(st.integers(0, 3)) == 0 if arm is None else arm)
    n = 2 if use_arm else (1 if mode_haptic else draw(st.sampled_from([1, 1, 2, 3])))
    dur = round(draw(st.floats(*duration)), 3)
    rate = draw(st.sampled_from(list(rates)))
    Ts = 1.0 / rate
    per_ticks = draw(st.integers(max(1, round(0.001 / Ts)), max(1, int(0.020 / Ts))))
    o = {"dof": n, "duration": dur, "servo_rate": rate, "physics_substeps": draw(st.integers(1, 10)),
         "seed": draw(st.integers(0, 10 ** 6)), "network.period": per_ticks * Ts}
    dmin = draw(st.floats(0.0, 1.0))
    o["network.delay"] = {"kind": "uniform", "min": dmin, "max": dmin + draw(st.floats(0.0, 1.0))}
    o["network.loss"] = draw(st.sampled_from([0.0, 0.0, 0.1, 0.5, 0.9]))
    o["network.duplicate"] = draw(st.sampled_from([0.0, 0.0, 0.3, 1.0]))
    o["pspm.iir"] = (not mode_haptic) and draw(st.booleans())
    o["pspm.iir_cutoff"] = draw(st.floats(0.5, 20.0))
    o["pspm.dmin"] = draw(st.sampled_from(["range", "samples"]))
    o["pspm.echo"] = draw(st.booleans())
    Mmin = {}
    for side in ("master", "slave"):
        proxy = mode_haptic and side == "slave"
        if use_arm:
            lm, ll = _axes(draw, 2, 0.05, 2.0), _axes(draw, 2, 0.1, 0.5)
            M = arm_min_inertia(lm, ll)
            o[f"{side}.model"] = "arm2"
            o[f"{side}.link_mass"], o[f"{side}.link_length"] = lm, ll
            K = [resolved(draw, M, Ts, 0.2, 20.0, stiffness=True) for _ in range(2)]
            B = [min(max(resolved(draw, M, Ts, 0.02, 1.0, stiffness=False), 0.5 * k * Ts), 0.5 * M / Ts) for k in K]
            o[f"{side}.x0"] = _axes(draw, 2, -1.0, 1.0)
        else:
            mass = _axes(draw, n, 0.001, 0.05) if proxy else _axes(draw, n, 0.05, 2.0)
            M = min(mass) if isinstance(mass, list) else mass
            o[f"{side}.mass"] = mass
            if proxy:      # the VE proxy is discrete, (7) is passive for any step: no constraint
                K, B = _axes(draw, n, 20.0, 500.0), _axes(draw, n, 0.5, 10.0)
                K, B = ([K], [B]) if n == 1 else (K, B)
            else:
                K = [resolved(draw, M, Ts, 20.0, 500.0, stiffness=True) for _ in range(n)]
                B = [min(max(resolved(draw, M, Ts, 0.5, 10.0, stiffness=False), 0.5 * k * Ts), 0.5 * M / Ts)
                     for k in K]
            o[f"{side}.x0"] = _axes(draw, n, -0.05, 0.05)
        Mmin[side] = M
        o[f"{side}.K"] = K if len(K) > 1 else K[0]
        o[f"{side}.B"] = B if len(B) > 1 else B[0]
        o[f"{side}.friction"] = 0.0
        o[f"{side}.force_limit"] = draw(st.sampled_from([1000.0, 8.0, 2.0, 0.5]))
        Ebar = 10 ** draw(st.floats(-6.0, 0.0))
        o[f"{side}.Ebar"] = Ebar
        o[f"{side}.E0"] = Ebar * draw(st.sampled_from([0.0, 0.5, 1.0]))
        if draw(st.integers(0, 2)) == 0:
            hi_k, hi_b = (2.0, 1.0) if use_arm else (5.0, 50.0)
            w = {"enabled": True, "axis": draw(st.integers(0, n - 1)), "side": draw(st.sampled_from([1, -1])),
                 "position": draw(st.floats(-0.05, 0.05)),
                 "stiffness": min(10 ** draw(st.floats(0.0 if use_arm else 2.0, hi_k)), M / (16 * Ts ** 2),
                                  4e-3 / Ts ** 2 if smooth_hand else np.inf),
                 "damping": min(draw(st.floats(0.0, hi_b)), 0.25 * M / Ts, 0.5 if smooth_hand else np.inf)}
            o[f"{side}.wall"] = w
        else:
            o[f"{side}.wall"] = {"enabled": False}
        if encoder and not proxy:
            o[f"{side}.encoder"] = draw(st.sampled_from([0.0, 1e-5, 5.5e-5]))
    Mh = Mmin["master"]
    o["operator.K"] = [resolved(draw, Mh, Ts, 0.0, 30.0 if use_arm else 3000.0, stiffness=True, fine=True)
                       for _ in range(n)]
    o["operator.B"] = [resolved(draw, Mh, Ts, 0.0, 0.5 if use_arm or smooth_hand else 20.0, stiffness=False,
                                fine=True) for _ in range(n)]
    o["operator.phases"] = _phases(draw, n, use_arm, dur, o["operator.B"], 0.3 if smooth_hand else 1.0)
    if mode_haptic:
        T_min = draw(st.floats(0.002, 0.05))
        o["ve.T_min"] = T_min
        # varying steps (T_max > T_min): a constant dyadic step can put a VE update exactly a
        # quarter servo period after a servo row, where the shared checker's two tests of "the
        # latest step" round differently
        o["ve.T_max"] = T_min + draw(st.floats(1e-4, 0.05))
    base = "haptic-push" if mode_haptic else ("arm-2link" if use_arm else "contact")
    return base, [f"{k}={_toml(v)}" for k, v in o.items()]
