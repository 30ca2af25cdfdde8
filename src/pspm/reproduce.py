"""``pspm reproduce``: run every Section III and IV scenario and write ``report.md``.

Each scenario is run into ``OUT/<name>/`` (the run contract, with its figure).  The report puts
each of the paper's claims beside the figure measured here and a pass/fail.  Where the
independent checker ``verify_run.py`` is found (``$PSPM_VERIFIER`` or ``../shared/tools/`` from
the working directory or the package's checkout), it is run on every output too.
"""
import importlib.util
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pspm.analysis.motion import (
    FREE_TAIL,
    JITTER_CUTOFF,
    force_jitter,
    free_motion,
    free_motion_load,
    modulated_fraction,
    reach_lows,
    reservoir_dip,
)

#: Section IV with a MuJoCo scene as the VE (the ``mujoco`` extra; left out without it)
MUJOCO_SCENARIOS = ("mj-wall", "mj-box", "mj-peg")
HAVE_MUJOCO = importlib.util.find_spec("mujoco") is not None
#: Section III scenarios in report order
SCENARIOS = ("contact", "contact-iir", "takeoff", "stabilize", "stabilize-off", "stabilize-echo",
             "contact-3dof", "arm-2link", "haptic-contact", "haptic-push", "haptic-push-off",
             "release-free") + (MUJOCO_SCENARIOS if HAVE_MUJOCO else ())
#: the shared checker's checks that take the VE for the point proxy of (7): they cannot apply to a MuJoCo VE
#: (README, "A MuJoCo scene as the VE")
MUJOCO_NA_CHECKS = ("ve-step", "ve-energy", "dmin-ve", "passivity", "passivity-w")
#: haptic-push's push and network (Fig. 8) on mj-wall, with and without PSPM
MJ_PUSH = [("operator.phases", [{"until": 0.5, "kind": "release"}, {"until": 0.6, "kind": "push", "force": 6.0},
                                {"until": 30.0, "kind": "release"}]),
           ("network.delay", {"kind": "uniform", "min": 1.0, "max": 2.0}), ("duration", 30.0)]
#: scenarios run again with pspm.sampling = "continuous" (the letter of (5)) for the cost table
SAMPLING_TABLE = ("contact", "contact-iir", "takeoff", "stabilize", "stabilize-echo", "contact-3dof", "arm-2link",
                  "haptic-contact", "haptic-push", "release-free")
#: the encoder of a 3D Systems Touch at the tip [m]: what booking its reading errors costs
TOUCH_ENCODER = 55e-6
ENCODER_TABLE = ("contact", "contact-iir", "stabilize")


def exact_tol(m):
    """Passivity tolerance with the exact port work and the energy in flight: 10 uJ + 0.01 % of the
    largest stored energy (the shared checker's, for runs with W1, W2 and packets.csv) [J]."""
    return 1e-5 + 1e-4 * m["stored_energy_max"]


def _passive(m, r, runs):
    tol = exact_tol(m)
    return (f"max_t V(t) - V(0) - W(t) = {m['passivity_excess_max']:.2g} J (tol {tol:.2g} J; V with the energy in "
            f"flight, W the exact port work); unpaid debt {m['debt_final']:.2g} J"), \
        m["passivity_excess_max"] <= tol


def _force(m, r, runs):
    if m["force_ratio"] is None:
        return "no steady contact found", False
    return (f"f1/f2 = {m['force_ratio']:.3f} vs -K1/K2 = {m['force_ratio_expected']:.3f} "
            f"({100 * m['force_ratio_error']:.3f} %; within 0.1 %)", m["force_ratio_error"] <= 1e-3)


def _coord(m, r, runs):
    c = [q for q in m["coordination"] if q["t_start"] > 0] or m["coordination"]
    if not c:
        return "no release phase", False
    worst = max(q["error_end"] for q in c)
    errs = ", ".join(f"{1e6 * q['error_end']:.3g}" for q in c)
    return f"x1 - x2 distance at the end of each release: {errs} um (within 1 um)", \
        worst < 1e-6


def _network(m, r, runs):
    st = m["network"]["2->1"]
    mi = st["mean_accepted_interval"]
    return (f"accepted {100 * st['accepted_fraction']:.1f} % of packets (paper 7.8 %), mean interval "
            f"{'-' if mi is None else f'{1e3 * mi:.0f}'} ms (paper 106 ms)"), st["accepted_fraction"] < 0.5


def _iir_interval(m, r, runs):
    e = r.events[1]["t"]
    dt = float(np.mean(np.diff(e))) if len(e) > 1 else float("nan")
    return f"mean interval between PSPM events {1e3 * dt:.2f} ms (paper 5 ms)", abs(dt - 0.005) < 1e-4


def _iir_efficiency(m, r, runs):
    if "contact" not in runs:
        return "needs the contact run", False
    a, b = m["harvest_efficiency2"], runs["contact"]["metrics"]["harvest_efficiency2"]
    return f"slave harvesting efficiency sum D_min / sum D = {a:.4f} with IIR vs {b:.4f} without", a > b


def _takeoff(m, r, runs):
    e = r.events[1]
    first = np.flatnonzero(e["dEy"] > 0)
    if not len(first):
        return "slave never received energy", False
    t1 = e["t"][first[0]]
    x2 = r.servo["x"][1][:, 0]
    before = np.abs(x2[r.t < t1] - x2[0]).max(initial=0.0)
    moved = np.abs(x2 - x2[0]).max()
    e1 = r.events[0]
    full = e1["t"][np.flatnonzero(e1["dEx"] > 0)]
    return (f"E1 first full at {full[0]:.2f} s, first energy at the slave {t1:.2f} s; slave moved "
            f"{1e3 * before:.2g} mm before, {1e3 * moved:.1f} mm after"), before < 1e-6 and moved > 0.01


def _settles(m, r, runs):
    pp = max(m["tail_peak_to_peak1"], m["tail_peak_to_peak2"])
    return f"peak-to-peak of x1, x2 over the last 2 s: {1e3 * pp:.3f} mm", pp < 2e-3


def _unstable(m, r, runs):
    pp = max(m["tail_peak_to_peak1"], m["tail_peak_to_peak2"])
    sat = m["saturated_ticks1"] + m["saturated_ticks2"]
    return (f"peak-to-peak over the last 2 s: {1e3 * pp:.0f} mm; actuators saturated on {sat} ticks; "
            f"passivity excess {m['passivity_excess_max']:.3g} J"), pp > 0.05


def _echo(m, r, runs):
    pp = max(m["tail_peak_to_peak1"], m["tail_peak_to_peak2"])
    return (f"energy in flight max {m['energy_in_flight_max']:.3g} J, final {m['energy_in_flight_final']:.3g} J; "
            f"sent {m['energy_sent1']:.3g} / {m['energy_sent2']:.3g} J; last-2-s peak-to-peak {1e3 * pp:.1f} mm "
            "(measured, not a claim of the paper)"), True


def _hybrid(m, r, runs):
    tol = exact_tol(m)
    return (f"hybrid (8): max_t V(t) - V(0) - W(t) = {m['hybrid_passivity_excess']:.2g} J (tol {tol:.2g} J); "
            f"margin min_t W + V(0) = {m['hybrid_passivity_margin']:.3g} J"), m["hybrid_passivity_excess"] <= tol


def _hybrid_broken(m, r, runs):
    tol = exact_tol(m)
    return (f"hybrid (8) excess max_t V(t) - V(0) - W(t) = {m['hybrid_passivity_excess']:.3g} J > tol {tol:.2g} J "
            f"(its margin min_t W + V(0) = {m['hybrid_passivity_margin']:.3g} J cannot see it: no port takes energy "
            f"out)"), m["hybrid_passivity_excess"] > tol


def _held_passive(m, r, runs):
    c = runs.get("release-free@continuous")
    if c is None:
        return "needs the continuous run", False
    mc = c["metrics"]
    tol = exact_tol(m)
    return (f"frictionless: held (default) max excess {m['passivity_excess_max']:.2g} J (tol {tol:.2g} J); "
            f"continuous (5): {mc['passivity_excess_max']:.3g} J generated, margin {mc['passivity_margin']:.3g} J "
            f"against V(0) = {r.servo['E'][:, 0].sum():.3g} J"), (m["passivity_excess_max"] <= tol
                                                                    and mc["passivity_excess_max"] > 10 * tol)


def _window_pp(r, t0, t1):
    m = (r.t >= t0) & (r.t < t1)
    x = r.servo["x"][:, m, 0]
    return float((x.max(axis=1) - x.min(axis=1)).max())


def _push_decays(m, r, runs):
    T = r.t[-1]
    a, b = _window_pp(r, 2.0, 6.0), _window_pp(r, T - 4.0, T)
    return (f"peak-to-peak of x1, x2: {1e3 * a:.1f} mm over 2-6 s, {1e3 * b:.2f} mm over the last 4 s"), b < 0.2 * a


def _push_oscillates(m, r, runs):
    T = r.t[-1]
    a, b = _window_pp(r, 2.0, 6.0), _window_pp(r, T - 4.0, T)
    sat = m["saturated_ticks1"]
    return (f"peak-to-peak of x1, x2: {1e3 * a:.0f} mm over 2-6 s, {1e3 * b:.0f} mm over the last 4 s; "
            f"device force saturated on {sat} ticks"), b >= 0.5 * a and b > 0.02


def _mj_passive(m, r, runs):
    tol = exact_tol(m)
    return (f"max_t V(t) - V(0) - W(t) = {m['passivity_excess_max']:.2g} J with the MuJoCo world's energy in V "
            f"(tol {tol:.2g} J); the world generated {1e3 * m['ve_generated_energy']:.3g} mJ over "
            f"{m['ve_generated_steps']} of {m['ve_steps']} steps (net {1e3 * m['ve_generated_net']:.3g} mJ)"), \
        m["passivity_excess_max"] <= tol + m["ve_generated_energy"]


def _mj_force(m, r, runs):
    ref = runs.get("haptic-contact")
    if m["force_ratio"] is None or ref is None or ref["metrics"]["force_ratio"] is None:
        return "no steady contact found (or haptic-contact not run)", False
    p = ref["metrics"]["force_ratio"]
    err = abs(m["force_ratio"] / m["force_ratio_expected"] - 1.0)
    return (f"f1/f2 = {m['force_ratio']:.4f} vs -K1/K2 = {m['force_ratio_expected']:.3f} ({100 * err:.2f} %), "
            f"haptic-contact's point proxy {p:.4f} (within 2 %)"), err <= 0.02 and abs(m["force_ratio"] / p - 1) <= 0.02


def _mj_push(on):
    def claim(m, r, runs):
        v = runs.get(f"mj-wall@push{'' if on else '-off'}")
        if v is None:
            return "needs the push runs", False
        return (_push_decays if on else _push_oscillates)(v["metrics"], v["result"], runs)
    return claim


def _mj_box(m, r, runs):
    x = r.ve["x"][:, 0]
    d = float(x.max())
    mu_mg = 0.5 * 0.5 * 9.81
    W = m["ve_coupling_work"]
    return (f"the proxy pushed the box {1e3 * d:.1f} mm: coupling work on the world {1e3 * W:.1f} mJ against "
            f"mu m g d = {1e3 * mu_mg * d:.1f} mJ of sliding friction; E2 dipped to {1e3 * m['E_min2']:.0f} mJ"), \
        abs(W / (mu_mg * d) - 1.0) < 0.1


def _mj_peg(m, r, runs):
    ve = r.ve
    hold = (ve["t"] > 10.5) & (ve["t"] < 13.0)
    x, z, fz = ve["x"][hold, 0], ve["x"][hold, 1], ve["f"][hold, 1]
    return (f"peg in the hole over 10.5-13 s: x {1e3 * x.min():.2f}..{1e3 * x.max():.2f} mm (hole +-1 mm), tip "
            f"{1e3 * z.mean():.1f} mm (floor -40 mm), the floor's push {fz.mean():.2f} N; f1/f2 = "
            f"{m['force_ratio']:.3f} on z"), bool(np.all(np.abs(x) <= 1e-3) and abs(z.mean() + 0.04) < 1e-3
                                                   and fz.mean() > 0.5)


def _mj_charge(m, r, runs):
    v = runs.get("mj-box@charge")
    if v is None:
        return "needs the charge run", False
    mc = v["metrics"]
    return (f"ve.audit = charge: {1e3 * mc['ve_audit_charged']:.3g} mJ charged (= the generated energy), "
            f"{1e3 * mc['charge_paid2']:.3g} mJ paid, unpaid debt {mc['debt_final2']:.2g} J; excess "
            f"{mc['passivity_excess_max']:.2g} J <= unpaid debt"), \
        mc["passivity_excess_max"] <= mc["debt_final2"] + exact_tol(mc) and mc["ve_audit_charged"] > 0


def _pair(runs, name):
    """The result of run ``name`` (None if it was not run)."""
    return runs[name]["result"] if name in runs else None


def _windows(w):
    return ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in w)


def _jitter(m, r, runs):
    """Figs. 2, 3: the force rendered in free motion jitters without the IIR, not with it."""
    r0 = _pair(runs, "contact")
    if r0 is None:
        return "needs the contact run", False
    (a, af), (b, bf) = force_jitter(r0), force_jitter(r)
    w0, w1 = free_motion(r0)[1], free_motion(r)[1]
    return (f"RMS above {JITTER_CUTOFF:g} Hz in free motion (without the IIR {_windows(w0)}; with it "
            f"{_windows(w1)}) of the force the master renders, tau1 of (2): {1e3 * a:.1f} mN without the IIR vs "
            f"{1e3 * b:.1f} mN with it (x{a / b:.1f}); of the hand's force f1: {1e3 * af:.2f} vs {1e3 * bf:.2f} mN "
            f"(x{af / bf:.1f}); both runs make the same hand motion"), bool(a > b and af > bf)


def _heavier(m, r, runs):
    """Fig. 3: with the IIR, a larger force and a wider x1 - x2 gap in free motion."""
    r0 = _pair(runs, "contact")
    if r0 is None:
        return "needs the contact run", False
    (f0, g0), (f1, g1) = free_motion_load(r0), free_motion_load(r)
    return (f"in free motion, mean |f1| {f1:.3f} N with the IIR vs {f0:.3f} N without (x{f1 / f0:.2f}); "
            f"max |x1 - x2| {1e3 * g1:.1f} mm vs {1e3 * g0:.1f} mm (x{g1 / g0:.2f})"), bool(f1 > f0 and g1 > g0)


def _e2_drop(m, r, runs):
    """Figs. 2, 3, eq. (6): E2 drops without the IIR, less with it; and what the drop is made of."""
    r0 = _pair(runs, "contact")
    if r0 is None:
        return "needs the contact run", False
    a, b = reservoir_dip(r0, 1), reservoir_dip(r, 1)
    mj = lambda v: f"{1e3 * v:.2f}"
    two = lambda k: f"{mj(a[k])} / {mj(b[k])} mJ"
    text = (f"lowest E2 {mj(a['E_min'])} mJ without the IIR (a drop of {mj(a['drop'])} mJ from {mj(a['E_before'])} "
            f"mJ, at {a['t_min']:.2f} s) vs {mj(b['E_min'])} mJ with it (a drop of {mj(b['drop'])} mJ, at "
            f"{b['t_min']:.2f} s). Over each dip (without / with the IIR): the spring energy jumps paid, sum dP, "
            f"{two('dP')}; harvested, sum D_min, {two('Dmin')}; the harvesting error of (6), sum (D - D_min), "
            f"{two('loss')}; at the lowest point {two('spring')} in the coupling spring and {two('kinetic')} in the "
            f"slave's motion. Lowest E2 over each reach and the {FREE_TAIL:g} s after it: "
            f"{', '.join(mj(v) for v in reach_lows(r0, 1))} mJ without the IIR vs "
            f"{', '.join(mj(v) for v in reach_lows(r, 1))} mJ with it")
    if max(a["loss"], b["loss"]) < 0.1 * min(a["drop"], b["drop"]):
        text += (". So the dip is not the harvesting error of (6): it is the energy the reservoir lends the coupling "
                 "spring to pull the slave along, returned by its damping later; the IIR makes ybar2 advance "
                 "smoothly instead of in jumps, so less is lent at once")
    if b["drop"] > 0.1 * b["E_before"]:
        text += (f". With the IIR E2 still dips {100 * b['drop'] / b['E_before']:.0f} % in the first reach: not the "
                 f"paper's \"no significant drop\"")
        Ebar = r.config["slave"]["Ebar"]
        later_a, later_b = reach_lows(r0, 1)[1:], reach_lows(r, 1)[1:]
        if b["dEy"] == 0.0 and later_b and min(later_b) > 0.9 * Ebar:
            e1, e2 = r.events[0], r.events[1]
            full = e1["t"][(e1["t"] >= b["t_from"]) & (e1["dEx"] > 0)]
            got = e2["t"][(e2["t"] >= b["t_from"]) & (e2["dEy"] > 0)]
            when = (f": E1 reached its ceiling at {full[0]:.2f} s, its overflow first reached the slave at "
                    f"{got[0]:.2f} s, after E2's lowest point" if len(full) and len(got) else "")
            text += (f"; there E2 starts from E2(0) = {mj(r.config['slave']['E0'])} mJ and no energy is shuffled to "
                     f"it over the dip (dE_y = 0{when}), while in the later reaches, with E1 full, "
                     f"the master's overflow arrives as dE_y and with the IIR E2 stays within "
                     f"{mj(Ebar - min(later_b))} mJ of its ceiling (no significant drop), without it it falls by "
                     f"up to {mj(Ebar - min(later_a))} mJ")
    return text, bool(a["drop"] > b["drop"])


def _modulation(m, r, runs):
    """Fig. 5: y1, y2 modulated (ybar != y) when too aggressive, on both sides."""
    ph = r.config["operator"]["phases"]
    t_rel = max((p["until"] for p in ph if p["kind"] == "shake"), default=0.0)
    after = t_rel + MODULATION_AFTER
    shake = [modulated_fraction(r, s, 0.0, t_rel) for s in (0, 1)]
    post = [modulated_fraction(r, s, t_rel, after) for s in (0, 1)]
    both = [modulated_fraction(r, s, 0.0, after)[0] or 0.0 for s in (0, 1)]
    pct = lambda q: "-" if q[0] is None else f"{100 * q[0]:.1f} % (up to {1e3 * q[1]:.1f} mm)"
    why = ""
    e = r.events[0]
    w = e["t"] < t_rel
    if (shake[0][0] or 0.0) == 0.0 and w.any():
        margin = e["E_prev"][w] + e["dEy"][w] + e["Dmin_prev"][w] - e["dP"][w]
        late = (r.t >= t_rel) & (r.t < after)
        why = (f"; the master's ybar1 = y1 throughout the shaking: at each of its events there E1 + dE_y + D_min "
               f"covered the spring energy jump dP that y1 asked (smallest margin {1e3 * margin.min():.1f} mJ;"
               f" jumps up to {1e3 * e['dP'][w].max():.1f} mJ, paid from the {e['Dmin_prev'][w].sum():.2f} J it "
               f"harvested of the shaken master's damping), so no y1 was too aggressive for it; after the release E1 "
               f"runs out (lowest {1e3 * r.servo['E'][0][late].min():.2f} mJ) and y1 (the slave's delayed swings) "
               f"is modulated")
    return (f"events with ybar != y (master / slave): during the shaking (0-{t_rel:g} s) {pct(shake[0])} / "
            f"{pct(shake[1])}; in the {MODULATION_AFTER:g} s after the release {pct(post[0])} / {pct(post[1])}{why}"), \
        bool(both[0] > 0 and both[1] > 0)


#: the window after the release of ``stabilize`` in which the modulation claim also looks [s]
MODULATION_AFTER = 5.0

#: (paper, claim, measure, the paper's words) per scenario
CLAIMS = {
    "contact": [("Fig. 2", "closed loop passive", _passive,
                 "the closed-loop system is energetically passive and stable (Sec. II, property 1)"),
                ("Fig. 2", "force reflected, f1 = -K1 K2^-1 f2 in steady contact", _force,
                 "the human can feel the two-times scaled contact force of the slave while contacting with the wall "
                 "which is predicted by PSPM property (i.e. f1 = -K1 K2^-1 f2)"),
                ("Fig. 2", "positions coordinate when released", _coord,
                 "the positions of the master and the slave are coordinated when both sides are released (0-10s and "
                 "40-50s in Fig. 2)"),
                ("Sec. III", "stale packets dropped: a sparse set-position sequence", _network,
                 "portion of the packets are lost (loss rate is 92.2% in the experiments) ... time intervals between "
                 "two consecutive available packets is 106ms in average")],
    "contact-iir": [("Fig. 3", "closed loop passive", _passive,
                     "the closed-loop system is energetically passive and stable (Sec. II, property 1)"),
                    ("Fig. 3", "force reflected, f1 = -K1 K2^-1 f2", _force,
                     "the human can feel the two-times scaled contact force of the slave"),
                    ("Fig. 3", "positions coordinate when released", _coord,
                     "coordinated when both sides are released (... 0-25s and 110-140s in Fig. 3)"),
                    ("Sec. III", "IIR: a PSPM event every 5 ms", _iir_interval,
                     "After the interpolation, the time interval between two successive packets becomes 5ms"),
                    ("eq. (6)", "IIR improves the harvesting efficiency", _iir_efficiency,
                     "with the IIR filtering, the energy re-harvesting efficiency is improved"),
                    ("Figs. 2, 3", "without the IIR the force jitters in free motion; the IIR smooths it", _jitter,
                     "In Fig. 2, during the motion in free space, the jittering force perception can be observed "
                     "(10s-15s, 33s-37s) ... In Fig. 3, the human perception is smoothed by IIR (27s-42s, 90s-108s)"),
                    ("Fig. 3", "with the IIR it is heavier: larger force and x1 - x2 gap in free motion", _heavier,
                     "yet, the extra delay (see the gap between x1 and x2) yields \"heavier\" experience (i.e. larger "
                     "force during the motion in the free space) (Fig. 3, 27s-42s, 90s-108s)"),
                    ("Figs. 2, 3, eq. (6)", "E2 drops without the IIR, less with it", _e2_drop,
                     "Comparing the virtual energy reservoir profiles in Fig. 2 and Fig. 3, with the IIR filtering, "
                     "the energy re-harvesting efficiency is improved (e.g. E2 has no significant drop in Fig. 3) as "
                     "predicted by (6)")],
    "takeoff": [("Fig. 4", "slave still until E1 hits its ceiling and energy is shuffled, then follows", _takeoff,
                 "In the beginning, the slave does not move, since there is no available energy (i.e., E2(0) = 0) "
                 "... as human injects energy, E1 reaches to Ebar, and extra energy is shuffled to the slave side"),
                ("Fig. 4", "closed loop passive", _passive, "energetically passive (Sec. II, property 1)")],
    "stabilize": [("Fig. 5", "closed loop passive", _passive,
                   "how PSPM passifies the teleoperator system by the set-position signal modulation"),
                  ("Fig. 5", "system settles after the release at 3.5 s", _settles,
                   "wildly shaking the master haptic device, then, releasing the master at 3.5s. Fig. 5 shows that "
                   "the system is stabilized by the PSPM"),
                  ("Fig. 5", "y1 and y2 modulated when too aggressive (ybar != y on both sides)", _modulation,
                   "We can see that the raw signals y1, y2 were modulated when they become too aggressive (Fig. 5, "
                   "shaking to 3.5s)")],
    "stabilize-off": [("Sec. III", "without PSPM the teleoperator goes unstable", _unstable,
                       "When the PSPM is turned off, the aggressive position signal made the system unstable (not "
                       "shown here)")],
    "stabilize-echo": [("Alg. 1", "closed loop passive (letter of Algorithm 1, echo on)", _passive,
                        "if E(k) > Ebar then dE_x(k) <= E(k) - Ebar, E(k) <= Ebar (Algorithm 1, lines 8-9)"),
                       ("-", "energy bouncing between full reservoirs", _echo, "-")],
    "contact-3dof": [("Sec. III", "n-DOF: passive", _passive,
                      "for the multi-DOF experiment, the result of each axis is very similar to the result of the "
                      "1-DOF experiment"),
                     ("Sec. III", "n-DOF: force reflected on the contact axis", _force, "(as above)")],
    "haptic-contact": [("Fig. 6", "hybrid passivity (8)", _hybrid,
                        "we can then achieve the 2-port hybrid passivity for the closed-loop system (8)"),
                       ("Fig. 6", "force reflected during contact, f1 = -K1 K2^-1 f2", _force,
                        "The force is reflected to the master side from the slave side during hard contact (6s-13s)"),
                       ("Fig. 6", "coordination outside the wall", _coord,
                        "the position coordination between the master and the slave is achieved if outside of the wall "
                        "(0s-4.5s, 15.5s-20s)")],
    "haptic-push": [("Fig. 8", "hybrid passivity (8)", _hybrid, "the PSPM can still enforce passivity in this case"),
                    ("Fig. 8", "with PSPM the push dies out: stable", _push_decays,
                     "from Fig. 8, it is clear that the haptic system with the PSPM maintains stability")],
    "haptic-push-off": [("Fig. 7", "without PSPM: wild oscillation, bounded by the force saturation",
                         _push_oscillates,
                         "Without the PSPM, as shown in Fig. 7, we can observe wild oscillation of the master and the "
                         "slave. ... the control is saturated due to the force saturation of the device"),
                        ("Fig. 7", "without PSPM: the hybrid (8) passivity is broken", _hybrid_broken,
                         "the virtual coupling in general can not ensure passivity")],
    "mj-wall": [("Fig. 6", "MuJoCo wall: force reflected as with the point proxy", _mj_force,
                 "The force is reflected to the master side from the slave side during hard contact (6s-13s)"),
                ("Fig. 6", "MuJoCo wall: coordination outside the wall", _coord,
                 "the position coordination between the master and the slave is achieved if outside of the wall"),
                ("(8)", "MuJoCo wall: passive with the world's energy as storage", _mj_passive,
                 "we can then achieve the 2-port hybrid passivity for the closed-loop system (8)"),
                ("Fig. 8", "MuJoCo wall, the push behind 2-4 s: stable with PSPM", _mj_push(True),
                 "from Fig. 8, it is clear that the haptic system with the PSPM maintains stability"),
                ("Fig. 7", "MuJoCo wall, the push: oscillates without PSPM", _mj_push(False),
                 "Without the PSPM, as shown in Fig. 7, we can observe wild oscillation")],
    "mj-box": [("Sec. IV", "a 0.5 kg box pushed across a table with friction", _mj_box,
                "in some haptic simulation systems with complex virtual environment ..., the update-rate from the "
                "virtual world can be much slower w.r.t. the device servo-rate and possibly varying"),
               ("(8)", "passive with the world's energy as storage", _mj_passive, "-"),
               ("-", "the energy audit charged to the VE reservoir", _mj_charge, "-")],
    "mj-peg": [("Sec. IV", "a peg into a hole with contact (2 DOF, gravity)", _mj_peg, "-"),
               ("(8)", "passive with the world's energy as storage", _mj_passive, "-")],
    "release-free": [("Sec. II", "sampled-data: harvesting what the held control (2) really dissipated is passive; "
                      "(5) as if (2) were continuous is not", _held_passive,
                      "D_min(k) <= D(k) ... This result is important because if not, extra energy (i.e. D_min(k) - "
                      "D(k)) can be generated and enter the virtual energy reservoir, resulting in the violation of "
                      "passivity")],
    "arm-2link": [("Sec. II", "nonlinear arm (1): passive", _passive,
                   "Consider an n-degree-of-freedom (n-DOF) nonlinear robotic system (1)"),
                  ("Sec. II", "nonlinear arm: coordination when released", _coord,
                   "the master and slave will coordinate with each other (x1(t) -> x2(t)) if the virtual energy "
                   "reservoirs are not empty and both sides are released (property 2)"),
                  ("Sec. II", "nonlinear arm: force (torque) reflection", _force,
                   "The slave force is reflected to the human operator (i.e. f1 = -K1 K2^-1 f2) (property 3)")],
}


def _variants(names, seed):
    """In-memory runs (no files): each SAMPLING_TABLE scenario with pspm.sampling = "continuous",
    and each ENCODER_TABLE scenario with a Touch's encoder on both devices."""
    from pspm.analysis import compute_metrics
    from pspm.scenarios import resolve
    from pspm.sim import simulate

    out = {}
    todo = [(n, "continuous", ['pspm.sampling="continuous"']) for n in SAMPLING_TABLE if n in names]
    todo += [(n, "encoder", [f"master.encoder={TOUCH_ENCODER}", f"slave.encoder={TOUCH_ENCODER}"])
             for n in ENCODER_TABLE if n in names]
    t0 = time.perf_counter()
    for n, tag, sets in todo:
        res = simulate(resolve(n, sets, seed=seed))
        out[f"{n}@{tag}"] = {"result": res, "metrics": compute_metrics(res)}
    print(f"[+] {len(todo)} variant runs (pspm.sampling = continuous, {1e6 * TOUCH_ENCODER:.0f} um encoders) "
          f"{time.perf_counter() - t0:.1f} s")
    mj = []
    if "mj-wall" in names:
        mj += [("mj-wall", "push", MJ_PUSH), ("mj-wall", "push-off", MJ_PUSH + [("pspm.enabled", False)])]
    if "mj-box" in names:
        mj += [("mj-box", "charge", [("ve.audit", "charge")])]
    t0 = time.perf_counter()
    for n, tag, sets in mj:
        res = simulate(resolve(n, sets, seed=seed))
        out[f"{n}@{tag}"] = {"result": res, "metrics": compute_metrics(res)}
    if mj:
        print(f"[+] {len(mj)} MuJoCo variant runs (the push with and without PSPM, the audit charged) "
              f"{time.perf_counter() - t0:.1f} s")
    return out


def _mujoco_section(runs, names):
    """The MuJoCo VE's energy audit per scene, as a table."""
    mj = [n for n in (*MUJOCO_SCENARIOS, "mj-wall@push", "mj-wall@push-off", "mj-box@charge") if n in runs]
    if not mj:
        return [] if HAVE_MUJOCO else ["", "## A MuJoCo scene as the VE", "",
                                       "Left out: MuJoCo is not installed (`pip install 'pspm[mujoco]'`)."]
    lines = ["", "## A MuJoCo scene as the VE: the energy audit", "",
             "Per VE step k, G_k = E_w(t_k + T_k) - E_w(t_k) - W_k: the change of MuJoCo's energy of the world "
             "(kinetic + potential, `mjENBL_ENERGY`) less the coupling's work on it.  G_k > 0 is energy the "
             "world made (Euler's and the soft contacts' errors; soft-constraint energy released); dissipation "
             "(friction, contact and joint damping) makes it negative.  The shared checker's checks of (7) "
             f"({', '.join(MUJOCO_NA_CHECKS)}) take the VE for the point proxy and do not apply here.", "",
             "| run | VE steps | generated sum (G_k)+ | steps with G_k > 0 | largest G_k | net sum G_k | coupling work "
             "| world energy change | charged | unpaid debt |", "|---|---|---|---|---|---|---|---|---|---|"]
    for n in mj:
        m = runs[n]["metrics"]
        mj_ = lambda v: f"{1e3 * v:.4g} mJ"
        lines.append(f"| `{n}` | {m['ve_steps']} | {mj_(m['ve_generated_energy'])} | {m['ve_generated_steps']} | "
                     f"{mj_(m['ve_generated_max_step'])} | {mj_(m['ve_generated_net'])} | "
                     f"{mj_(m['ve_coupling_work'])} | "
                     f"{mj_(m['ve_world_energy_change'])} | {mj_(m['ve_audit_charged'])} | "
                     f"{m['debt_final2']:.2g} J |")
    return lines


def _sampling_section(runs, names):
    f3 = lambda v: "-" if v is None else f"{v:.3f}"
    lines = ["", "## Sampled-data accounting: what exactness costs", "",
             "The control (2) is held over each servo tick, and over a tick the sampled spring releases "
             "1/2 dx'K dx that the continuous dissipation of (5) does not know about.  `pspm.sampling = held` "
             "(the default) harvests at most what the held control really dissipated, from the positions read "
             "(passive); `continuous` harvests (5) as if (2) were continuous, the letter of the paper (active with "
             "a held control).  Harvesting efficiency sum D_min / sum D (side 1 / side 2, D the continuous "
             "int B v^2) and the largest energy the closed loop made, max_t V(t) - V(0) - W(t):", "",
             "| scenario | efficiency, held | efficiency, continuous | energy made, held | energy made, continuous |",
             "|---|---|---|---|---|"]
    for n in names:
        c = runs.get(f"{n}@continuous")
        if c is None:
            continue
        mh, mc = runs[n]["metrics"], c["metrics"]
        pair = lambda m: " / ".join(f3(m[f"harvest_efficiency{s}"]) for s in (1, 2))
        lines.append(f"| `{n}` | {pair(mh)} | {pair(mc)} | {mh['passivity_excess_max']:.2g} J | "
                     f"{mc['passivity_excess_max']:.2g} J |")
    return lines


def _force_hf(r, cut=20.0):
    """RMS of the operator's force f1 above ``cut`` [Hz] [N] (FFT high-pass of the servo samples)."""
    f = r.servo["f"][0][:, 0] - r.servo["f"][0][:, 0].mean()
    F = np.fft.rfft(f)
    fr = np.fft.rfftfreq(len(f), r.t[1] - r.t[0])
    F[fr < cut] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(F, len(f)) ** 2)))


def _encoder_section(runs, names):
    lines = ["", "## Encoders: what booking reading errors costs", "",
             f"Both devices read positions rounded to {1e6 * TOUCH_ENCODER:.0f} um (a 3D Systems Touch at the tip), "
             "velocity from the readings through the default 20 Hz low-pass.  The accounting books a lower bound "
             "valid for any reading error within one count: it subtracts count x |change of force| at every tick "
             "and shrinks the ranges of (5) by two counts.  Harvesting efficiency (side 1 / side 2), the operator's "
             "force f1 against the exact-reading run (RMS of the difference) and its content above 20 Hz:", "",
             "| scenario | efficiency, exact | efficiency, encoder | f1 RMS difference | f1 above 20 Hz, exact / "
             "encoder | energy made, encoder |", "|---|---|---|---|---|---|"]
    f3 = lambda v: "-" if v is None else f"{v:.3f}"
    for n in names:
        c = runs.get(f"{n}@encoder")
        if c is None:
            continue
        me, mc, re_, rc = runs[n]["metrics"], c["metrics"], runs[n]["result"], c["result"]
        pair = lambda m: " / ".join(f3(m[f"harvest_efficiency{s}"]) for s in (1, 2))
        d = float(np.sqrt(np.mean((rc.servo["f"][0] - re_.servo["f"][0]) ** 2)))
        lines.append(f"| `{n}` | {pair(me)} | {pair(mc)} | {1e3 * d:.1f} mN | {1e3 * _force_hf(re_):.1f} / "
                     f"{1e3 * _force_hf(rc):.1f} mN | {mc['passivity_excess_max']:.2g} J |")
    return lines


#: scenarios with a human-like hand, run again with the tremor up to the release (``_human_variants``)
HUMAN_TABLE = ("contact", "contact-iir")


def _trembling(cfg):
    """The operator's phases of ``cfg`` with the tremor also in the holds it steadies (amp = 0)."""
    out = []
    for q in cfg["operator"]["phases"]:
        q = dict(q)
        if q["kind"] == "hold" and not np.any(q.get("amp", 1.0)):
            del q["amp"]
            q.pop("freq", None)
        out.append(q)
    return out


def _human_variants(names, seed):
    """In-memory runs: each HUMAN_TABLE scenario with the tremor up to the release."""
    from pspm.analysis import compute_metrics
    from pspm.scenarios import resolve
    from pspm.sim import simulate

    out = {}
    for n in HUMAN_TABLE:
        if n in names:
            res = simulate(resolve(n, [("operator.phases", _trembling(resolve(n, seed=seed)))], seed=seed))
            out[f"{n}@trembling"] = {"result": res, "metrics": compute_metrics(res)}
    return out


def _release_gaps(res):
    """|x1 - x2| [m] at the start and at the end of the last release phase."""
    ph = res.config["operator"]["phases"]
    t0 = ph[-2]["until"] if len(ph) > 1 and ph[-1]["kind"] == "release" else res.t[-1]
    d = np.linalg.norm(res.servo["x"][0] - res.servo["x"][1], axis=1)
    return float(d[min(np.searchsorted(res.t, t0), len(d) - 1)]), float(d[-1])


def _steady_before_release(cfg):
    """How long the hand holds without a tremor right before the final release [s] (0 if not)."""
    ph = cfg["operator"]["phases"]
    if len(ph) < 2 or ph[-1]["kind"] != "release":
        return 0.0
    t, i = ph[-2]["until"], len(ph) - 2
    while i >= 0 and ph[i]["kind"] == "hold" and not np.any(ph[i].get("amp", 0.0)):
        i -= 1
    return t - (ph[i]["until"] if i >= 0 else 0.0)


def _human_section(runs, names):
    from pspm.analysis import reach_speeds

    lines = ["", "## The human-like operator", "",
             "`contact` and `contact-iir` follow Figs. 2 and 3's own timelines and make the same hand motion: "
             "minimum-jerk reaches (`kind = \"minjerk\"`, peak speed 1.875 distance / duration), held positions, and "
             "a physiological tremor on the grasped phases (sub-millimetre, one frequency per phase drawn from the "
             "seed, under an envelope that starts and ends each phase at rest), through the hand's impedance (K_h, "
             "B_h).  Peak hand speeds are measured from the hand's replayed reference (tremor included); the gap "
             "|x1 - x2| at the start and at the end of the final release, as shipped (a steady hand before it lets "
             "go) and with the tremor up to the release:", "",
             "| scenario | reach peak speeds | tremor | steady before the release | gap at the release / at the end "
             "| trembling to the release: gap at the release / at the end |", "|---|---|---|---|---|---|"]
    grew = {}
    for n in HUMAN_TABLE:
        if n not in names or f"{n}@trembling" not in runs:
            continue
        r, rt = runs[n]["result"], runs[f"{n}@trembling"]["result"]
        op = r.config["operator"]
        fq = [q["freq"] for q in op["phases"] if q["kind"] in ("hold", "minjerk") and q.get("freq")]
        trem = f"{1e3 * op['tremor']['amp']:.2g} mm, {min(fq):.1f}-{max(fq):.1f} Hz" if fq else "none"
        (a0, a1), (b0, b1) = _release_gaps(r), _release_gaps(rt)
        grew[n] = b1 / b0 if b0 > 0 else float("nan")
        lines.append(f"| `{n}` | {', '.join(f'{v:.2f}' for v in reach_speeds(r))} m/s | {trem} | "
                     f"{_steady_before_release(r.config):g} s | {1e6 * a0:.3g} / {1e6 * a1:.3g} um | "
                     f"{1e6 * b0:.3g} / {1e6 * b1:.3g} um (x{grew[n]:.3g}) |")
    if grew.get("contact", 0.0) > 1.0:
        lines += ["", f"Released, the teleoperator without the IIR is not asymptotically stable with these 0.6 kg "
                  f"devices and delays while its reservoirs are full (it imitates the plain delayed PD coupling, "
                  f"unstable: `stabilize-off`): a gap left at the release by the tremor grows (x{grew['contact']:.3g} "
                  f"over `contact`'s release) until the reservoirs are spent and PSPM modulates it away.  So the "
                  f"coordination claims at 1 um hold for a hand that is steady before it lets go, and would fail "
                  f"for one that trembles up to the release"
                  + (f"; with the IIR the released loop settles either way (x{grew['contact-iir']:.3g})."
                     if grew.get("contact-iir", 2.0) < 1.0 else ".")]
    return lines


def _mujoco_verify(verifier, rundir):
    """(ok, line): the shared checker on a MuJoCo VE's run, with --strict-controller; ok if every check
    passes but those that take the VE for the point proxy of (7) (``MUJOCO_NA_CHECKS``, reported)."""
    p = subprocess.run([sys.executable, str(verifier), str(rundir), "--strict-controller", "--json"],
                       capture_output=True, text=True)
    try:
        res = json.loads(p.stdout)["checks"]
    except (ValueError, KeyError):
        return False, (p.stdout.strip() or p.stderr.strip()).splitlines()[-1:] or "no output"
    fail = [c["name"] for c in res if c["status"] == "FAIL" and c["name"] not in MUJOCO_NA_CHECKS]
    na = ", ".join(f"{c['name']} {c['status']}" for c in res if c["name"] in MUJOCO_NA_CHECKS)
    n_ok = sum(c["status"] == "pass" for c in res if c["name"] not in MUJOCO_NA_CHECKS)
    line = (f"verify (--strict-controller): {n_ok} checks pass{'; FAIL ' + ', '.join(fail) if fail else ''}; "
            f"not applicable to a MuJoCo VE: {na}")
    return not fail, line


def find_verifier():
    """Path of verify_run.py, or None."""
    cands = [os.environ.get("PSPM_VERIFIER", "")]
    roots = (Path.cwd().parent, Path(__file__).resolve().parents[3])
    cands += [str(p / "shared" / "tools" / "verify_run.py") for p in roots]
    for c in cands:
        if c and Path(c).is_file():
            return Path(c)
    return None


def _show_compile(line):
    """A compile's notice (``sim.jitcache``) in the progress line of the step that compiles."""
    print(f" ({line})", end="", flush=True)


def _precompile(names, compare_names, zwidth, seed):
    """Compile what the steps will need and the cache lacks, in parallel processes (two or more
    due on two or more CPUs, ``sim.precompile``), before the first step: the scenarios' own
    methods, the comparison's and the Z-width's (the specialisations are per method and mode, so
    one scenario of the comparison stands for all)."""
    from pspm.comparison import DEFAULT_METHODS, resolve_methods
    from pspm.scenarios import resolve
    from pspm.sim.precompile import compile_due

    items = [(resolve(n, seed=seed), None) for n in names]
    names_c = COMPARE_SCENARIOS if compare_names is None else tuple(compare_names)
    if names_c:
        items += [(c, m) for m, c in resolve_methods(names_c[0], DEFAULT_METHODS, (), seed).items()]
    if zwidth:
        items += [(c, m) for m, c in resolve_methods("haptic-wall", ("pd", "pspm", "tdpa"), (), seed).items()]
    t0 = time.perf_counter()
    say = lambda n, w: print(f"[compile] {n} specialisations of the simulation core, {w} at a time ...", end="",
                             flush=True)
    if compile_due(items, progress=say):
        print(f" {time.perf_counter() - t0:.1f} s", flush=True)


def reproduce(out, *, seed=None, names=SCENARIOS, compare_names=None, zwidth=True):
    """Run the scenarios into ``out`` and write ``out/report.md``; True if every claim passes.
    ``compare_names``: the scenarios of the comparison section (None: ``COMPARE_SCENARIOS``; ()
    none); ``zwidth``: the Z-width section (``zwidth_section``).  A step that must compile the
    simulation core says so in its progress line."""
    from pspm.sim import jitcache

    with jitcache.showing(_show_compile):
        return _reproduce(out, seed=seed, names=names, compare_names=compare_names, zwidth=zwidth)


def _reproduce(out, *, seed, names, compare_names, zwidth=True):
    from pspm.runner import run_scenario

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    verifier = find_verifier()
    runs, rows = {}, []
    t_all = time.perf_counter()
    _precompile(names, compare_names, zwidth, seed)
    for i, name in enumerate(names):
        t0 = time.perf_counter()
        print(f"[{i + 1}/{len(names)}] {name} ...", end="", flush=True)
        res, m = run_scenario(name, out / name, seed=seed, quiet=True)
        runs[name] = {"result": res, "metrics": m}
        ver = None
        if verifier is not None:
            cfg = res.config
            # point-mass teleoperation: the friction-blind controller checks too
            strict = ["--strict-controller"] if cfg["mode"] == "teleop" and cfg["master"]["model"] == "point" else []
            p = subprocess.run([sys.executable, str(verifier), str(out / name), *strict], capture_output=True,
                               text=True)
            line = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else p.stderr.strip()
            ver = (p.returncode == 0, line + (" (--strict-controller)" if strict else ""))
            if cfg["ve"]["engine"] == "mujoco":
                ver = _mujoco_verify(verifier, out / name)
        runs[name]["verify"] = ver
        print(f" {time.perf_counter() - t0:.1f} s" + (f"; {ver[1]}" if ver else ""))
    variants = _variants(names, seed)
    runs.update(variants)
    runs.update(_human_variants(names, seed))
    for name in names:
        m, r = runs[name]["metrics"], runs[name]["result"]
        for fig, claim, fn, *said in CLAIMS.get(name, []):
            text, ok = fn(m, r, runs)
            rows.append((name, fig, said[0] if said else "-", claim, text, ok))
        ver = runs[name]["verify"]
        if ver is not None and runs[name]["result"].config["pspm"]["enabled"]:
            rows.append((name, "-", "-", "independent check (verify_run.py)", ver[1], ver[0]))
    ok_all = all(r[-1] for r in rows)
    lines = ["# pspm: reproduction of Sections III and IV", "",
             "Passive set-position modulation for Internet teleoperation (Lee & Huang): every experiment of "
             "Section III simulated with the paper's parameters, (E1(0), Ebar1, E2(0), Ebar2) = "
             "(0.015, 0.03, 0.015, 0.03) J, (K1, K2) = (100, 50) N/m, (B1, B2) = (5, 5) N s/m, 5 ms packets, "
             "one-way delay uniform 0.1-0.7 s (round trip 0.2-1.4 s), stale packets dropped; and every "
             "experiment of Section IV: device (B1, K1, Ebar) = (5 N s/m, 200 N/m, 0.2 J), virtual proxy "
             "(B2, K2, Ebar) = (5 N s/m, 500 N/m, 0.2 J), M2 = 1 g, VE updates every 10-50 ms, the pushes "
             "behind a 2.0-4.0 s round trip.", "",
             f"Generated by `pspm reproduce` in {time.perf_counter() - t_all:.0f} s; "
             f"{sum(r[-1] for r in rows)}/{len(rows)} claims pass.", "",
             "| scenario | paper | the paper's words | claim | measured | result |", "|---|---|---|---|---|---|"]
    cell = lambda v: v.replace("|", "\\|")      # a table cell: |f1| would end it
    for name, fig, said, claim, text, ok in rows:
        lines.append(f"| `{name}` | {fig} | {cell(said)} | {cell(claim)} | {cell(text)} | "
                     f"{'pass' if ok else '**FAIL**'} |")
    lines += ["", "Measured in every run (side 1 / side 2): PSPM events, events with ybar != y, the "
              "harvesting efficiency sum D_min / sum D of eq. (5) ('range', in use unless `pspm.dmin = "
              "samples`) and of the servo-samples bound, the energy in flight (sent as dE_x, not yet "
              "credited) and the final distance of the two positions.", "",
              "| scenario | events | modulated | efficiency (5) | efficiency samples | in flight max | final x1 - x2 |",
              "|---|---|---|---|---|---|---|"]
    f3 = lambda v: "-" if v is None else f"{v:.3f}"
    for name in names:
        m = runs[name]["metrics"]
        pair = lambda key, fmt=f3, m=m: " / ".join(fmt(m[f"{key}{s}"]) for s in (1, 2))
        pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"
        lines.append(f"| `{name}` | {pair('events', str)} | {pair('modulated_fraction', pct)} | "
                     f"{pair('harvest_efficiency_range')} | {pair('harvest_efficiency_samples')} | "
                     f"{m['energy_in_flight_max']:.3g} J | {m['final_abs_x1_minus_x2']:.2g} |")
    lines += _sampling_section(runs, names) + _encoder_section(runs, names)
    lines += _human_section(runs, names)
    lines += _mujoco_section(runs, names)
    lines.append("")
    for name in names:
        cfg = runs[name]["result"].config
        lines += [f"## `{name}`", "", cfg["description"], "", f"![{name}]({name}/figure.png)", ""]
    if zwidth:
        lines += zwidth_section(out)
    names_c = COMPARE_SCENARIOS if compare_names is None else tuple(compare_names)
    if names_c:
        lines += compare_section(out, seed=seed, names=names_c)
    (out / "report.md").write_text("\n".join(lines) + "\n")
    print(f"report: {out / 'report.md'} ({'all claims pass' if ok_all else 'some claims FAIL'})")
    return ok_all


#: the scenarios of the comparison section
COMPARE_SCENARIOS = ("contact", "stabilize", "track")


def compare_section(out, *, seed=None, names=COMPARE_SCENARIOS, overrides=()):
    """The report's last section: ``pspm compare`` of every method on ``names`` (with
    ``overrides``, ``KEY=VALUE`` items) into ``out/compare/<name>/``; returns its Markdown lines.
    Measured, not claims of the paper: it does not change ``reproduce``'s result."""
    from pspm.api import compare
    from pspm.comparison import DEFAULT_METHODS, legend_markdown, table_markdown

    out = Path(out)
    lines = ["## The methods compared (`pspm compare`)", "",
             "Every scenario run with each coupling method (" + ", ".join(f"`{m}`" for m in DEFAULT_METHODS) +
             ") on the same robots, gains, operator script, walls and channel realisation.", ""]
    for name in names:
        t0 = time.perf_counter()
        print(f"[compare] {name} ...", end="", flush=True)
        cmp = compare(name, methods=DEFAULT_METHODS, seed=seed, overrides=overrides)
        cmp.save(out / "compare" / name)
        rows = cmp.rows
        print(f" {time.perf_counter() - t0:.1f} s")
        passive = [r["method"] for r in rows if r["method"] != "pd" and (r["passivity_margin"] or 0.0) < -1e-6]
        lines += [table_markdown(rows, title=f"`{name}`"), "",
                  "Passive methods whose margin went below -1 uJ: " + (", ".join(passive) if passive else "none") + ".",
                  "", f"![compare {name}](compare/{name}/compare.png)", ""]
    lines += [legend_markdown(), ""]
    return lines


#: the Z-width section's methods
ZWIDTH_METHODS = ("pd", "pspm", "pspm-trusted", "rkh")


def zwidth_section(out):
    """The Z-width of ``haptic-wall`` (``pspm zwidth``, a coarse grid and 5 bisection steps per B)
    into ``out/zwidth/``, and the agreement of pd's boundary with the analytic bounds; returns its
    Markdown lines.  Measured, not claims of the paper: it does not change ``reproduce``'s result."""
    from pspm.api import zwidth
    from pspm.sweep.zwidth import ZMETHODS

    t0 = time.perf_counter()
    print("[zwidth] haptic-wall ...", end="", flush=True)
    zw = zwidth("haptic-wall", methods=ZWIDTH_METHODS, K=(1000.0, 16000.0, 5), B=(-1.5, 1.5, 5), refine=5)
    zw.save(Path(out) / "zwidth")
    print(f" {time.perf_counter() - t0:.1f} s")
    b, T = zw.b, zw.T
    lines = ["## The Z-width of a servo-rate wall (`pspm zwidth haptic-wall`)", "",
             f"The device (b = {b:g} N s/m, 1/T = {1 / T:g} Hz, velocity `{zw.velocity}`) against a one-sided "
             "wall in its own servo loop; a push in, a 1-20 Hz chirp of the hand in contact, a hold; K log-spaced "
             "1000-16000 N/m, B from -1.5 to 1.5 N s/m, 5 bisection steps of the boundary per B. Methods: "
             + "; ".join(f"`{m}`: {ZMETHODS[m].doc}" for m in ZWIDTH_METHODS) + ".", "",
             "| B [N s/m] | pd: largest passive K [N/m] | Colgate 2 (b - abs(B)) / T | agreement | 2 (b + B) / T | "
             "pspm | pspm-trusted | rkh |", "|---|---|---|---|---|---|---|---|"]
    s = zw.summary
    fmt = lambda q: ("none" if math.isnan(q["K_passive"]) else
                     f">= {q['K_passive']:.0f}" if math.isnan(q["K_active"]) else f"{q['K']:.0f}")
    for q, qp, qt, qr in zip(s["pd"]["boundary"], s["pspm"]["boundary"], s["pspm-trusted"]["boundary"],
                             s["rkh"]["boundary"], strict=True):
        kc, ke = 2 * (b - abs(q["B"])) / T, 2 * (b + q["B"]) / T
        agree = f"{100 * (q['K'] / kc - 1):+.1f} %" if kc > 0 and math.isfinite(q["K"]) else "-"
        lines.append(f"| {q['B']:+.2f} | {fmt(q)} | {kc:.0f} | {agree} | {ke:.0f} | {fmt(qp)} | {fmt(qt)} | "
                     f"{fmt(qr)} |")
    lines += ["", "For B <= 0, pd's boundary is Colgate's. For B > 0 it is the first-order b + B = K T / 2: "
              "Colgate's |B| there is a worst case at the Nyquist rate (alternating samples, straight "
              "between them) that a hand on an inertial device does not produce. PSPM's region beyond pd's is "
              "paid from its reservoir (E0 = 10 mJ) unless it may count the device's damping "
              "(`master.friction_trusted`); past it, PSPM gives way (the set-position follows the device).", "",
              "![zwidth](zwidth/zwidth.png)", ""]
    return lines
