"""Metrics that compare coupling methods on one run each (``pspm compare``): the same numbers,
computed the same way, from what every method logs (servo ``x, f, tau, S, Nin, Nout, W``).

All in SI units.  ``COLUMNS`` is the table of ``compare.csv`` / ``compare.md``: name, unit, what.
"""
import math

import numpy as np

from pspm.analysis.metrics import _phase_windows, coordination, energy_in_flight, pending_credit, windowed_excess

#: (column, unit, meaning) of the comparison table
COLUMNS = (
    ("method", "", "coupling method (haptic mode: rkh is tdpa as tdpa.kind = 'rkh', Ryu, Kwon & Hannaford's "
     "observer and controller at the device port)"),
    ("passivity_margin", "J", "min over t of V(0) + W(t) - V(t), V = kinetic + controller storages S1 + S2 + energy "
     "in flight, W the exact port work (>= 0: the closed loop passive)"),
    ("passivity_margin_windowed", "J", "minus the largest V(t2) - V(t1) - (W(t2) - W(t1)) over every window [t1, t2], "
     "crediting at t1 what a side booked to harvest later (PSPM and pd: the held dissipation since its last event; "
     "the other methods book every tick) (0 up to round-off: passive over every window)"),
    ("controller_excess", "J", "max over t of sum_s sum_j tau_s,j . dx_s,j + S1 + S2 - S(0), tau the force applied "
     "(<= 0: the controllers never generated energy)"),
    ("debt_max", "J", "largest energy a controller gave without holding it (booked, paid first)"),
    ("tracking_rms", "m", "RMS of |x1 - x2| in free motion (the slave off the wall)"),
    ("tracking_max", "m", "max of |x1 - x2| in free motion"),
    ("force_error_rms", "N", "RMS of |f1 + (K1/K2) f2| in steady contact (both still, operator grasping)"),
    ("coordination", "m", "largest |x1 - x2| at the end of a release (after the first grasp)"),
    ("coordination_each", "m", "|x1 - x2| at the end of each release after the first grasp, in order "
     "(';'-separated)"),
    ("settling_time", "s", "from the start of the final release until both stay within 1 mm of their final "
     "positions (None: not settled 1 s before the end)"),
    ("tail_peak_to_peak", "m", "largest peak-to-peak of x1, x2 over the last 2 s"),
    ("chatter_rms", "N", "RMS above 10 Hz of the force the master's actuator applies (what the hand feels through "
     "the device; the hand's force f1 itself is dominated by the operator's own scripted motion)"),
    ("mechanism_energy", "J", "how hard the passivity mechanism worked: the energy it withheld or dissipated, summed "
     "over its actions (PSPM: the jump energy (3) its modulation did not apply, event by event, and the overflow it "
     "discarded; TDPA: what its series dampers absorbed; wave: what its reconstruction held back and, with "
     "wave.C_max, the overflow above it; tank: the predicted outflow its force scaling withheld and the overflow "
     "above H_max)"),
    ("cost_per_tick_us", "us", "core time per servo tick (both sides), best of the timed runs"),
)

#: (column, unit, meaning) of the comparison table in haptic mode: ``COLUMNS`` and the energy that
#: entered the device port, the same measure for every method
HAPTIC_COLUMNS = COLUMNS[:3] + (
    ("port_energy_min", "J", "min over t of the energy that entered the device's port, -sum u . dx over the ticks "
     "(u the force applied, dx the device's motion; RKH's criterion, computed the same way for every method: < 0 "
     "the coupling, network and VE behind the port gave out more than they took)"),) + COLUMNS[3:]

#: per-packet schemes lose a lost packet's energy (PSPM, pd, tank); TDPA and wave send cumulative
#: numbers, which the next packet carries
PER_PACKET = ("pspm", "pd", "tank")


def _K(cfg, side):
    return np.broadcast_to(np.asarray(cfg[side]["K"], float), (cfg["dof"],))


def method_name(res):
    if res.method is not None:
        return res.method
    return "pspm" if res.config["pspm"]["enabled"] else "pd"


def in_flight(res):
    """Energy in the channel F(t) [J] on the servo ticks: handed to the network and not yet
    credited by the other side, less what lost packets carried (per-packet schemes)."""
    name = method_name(res)
    if name in ("pspm", "pd"):
        return energy_in_flight(res)
    sv = res.servo
    F = (sv["Nout"] - sv["Nin"]).sum(axis=0)
    if name in PER_PACKET and res.packets is not None:
        pk = res.packets
        lost = pk["arrivals"] <= 0
        tl, el = pk["t_send"][lost], pk["dE"][lost]
        o = np.argsort(tl)
        cum = np.concatenate([[0.0], np.cumsum(el[o])])
        F = F - cum[np.searchsorted(tl[o], res.t + 0.25 / res.config["servo_rate"], side="right")]
    return F


def applied_force(res, s):
    lim = res.config[("master", "slave")[s]]["force_limit"]
    return np.clip(res.servo["tau"][s], -lim, lim)


def delivered_work(res, s):
    """sum_j tau_j . dx_j up to each tick [J]: the work the held, saturated force did on robot s
    (true positions)."""
    x, tau = res.servo["x"][s], applied_force(res, s)
    return np.concatenate([[0.0], np.cumsum((tau[:-1] * np.diff(x, axis=0)).sum(axis=1))])


def passivity(res):
    """(V, W): stored energy and port work [J] per tick (see ``COLUMNS``); a wall's and a haptic
    run's, whatever the method, are ``analysis.metrics.passivity_series``' (the wall's rkh: with
    its PC's bank; haptic mode: the proxy at its update times, (8), rkh: what entered the device
    port)."""
    if res.config["mode"] in ("wall", "haptic"):
        from pspm.analysis.metrics import passivity_series

        return passivity_series(res)
    sv = res.servo
    V = sv["ke"].sum(axis=0) + sv["S"].sum(axis=0) + in_flight(res)
    return V, sv["W"].sum(axis=0)


def controller_excess_series(res):
    """sum_s sum_j tau_s,j . dx_s,j + S1(t) + S2(t) - S(0) [J] per tick."""
    S = res.servo["S"].sum(axis=0)
    return delivered_work(res, 0) + delivered_work(res, 1) + S - S[0]


def free_motion(res):
    """Ticks of free motion: the slave touches nothing (its external force is 0)."""
    return np.all(res.servo["f"][1] == 0.0, axis=1)


def steady_contact(res, *, v_tol=1e-3):
    """Ticks of steady contact: both still, the operator grasping, the slave pressing (|f2| > 0.05 N)."""
    cfg, sv = res.config, res.servo
    if not cfg["slave"]["wall"]["enabled"]:
        return np.zeros(len(res.t), bool)
    a = cfg["slave"]["wall"]["axis"]
    still = (np.abs(sv["v"][0]).max(axis=1) < v_tol) & (np.abs(sv["v"][1]).max(axis=1) < v_tol)
    grasp = np.zeros(len(res.t), bool)
    t0 = 0.0
    for p in cfg["operator"]["phases"]:
        if p["kind"] != "release":
            grasp |= (res.t >= t0) & (res.t < p["until"])
        t0 = p["until"]
    return still & grasp & (np.abs(sv["f"][1][:, a]) > 0.05)


def settling_time(res, *, band=1e-3, hold=1.0):
    """Seconds from the start of the final release until every axis of both sides stays within
    ``band`` [m] of its final position; None if there is no final release or it did not settle
    ``hold`` [s] before the end."""
    rel = _phase_windows(res.config, "release")
    if not rel or rel[-1][1] < res.t[-1] - 1e-9:
        return None
    t0 = rel[-1][0]
    x = res.servo["x"]
    if not np.all(np.isfinite(x)):
        return None
    far = (np.abs(x - x[:, -1:, :]) > band).any(axis=(0, 2))
    idx = np.flatnonzero(far)
    ts = res.t[0] if len(idx) == 0 else res.t[min(idx[-1] + 1, len(res.t) - 1)]
    if ts > res.t[-1] - hold:
        return None
    return float(max(0.0, ts - t0))


def chatter(f, Ts, *, f_cut=10.0):
    """RMS [N] of the components of f (N,) above f_cut [Hz] (the spectrum of the mean-free signal)."""
    f = np.asarray(f, float) - np.mean(f)
    F = np.fft.rfft(f)
    freq = np.fft.rfftfreq(len(f), Ts)
    F[freq < f_cut] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(F, len(f)) ** 2)))


def mechanism_energy(res):
    """Energy [J] the method's passivity mechanism withheld or dissipated (see ``COLUMNS``)."""
    name = method_name(res)
    if name == "pd":
        return 0.0
    if name == "pspm":
        total = 0.0
        for e in res.events:
            total += float(np.sum(np.maximum(e["dP_raw"] - e["dP"], 0.0)) + np.sum(e["dEd"]))
        return total
    tot = res.method_log["totals"]
    return float(np.sum(tot["withheld"]) + np.sum(tot.get("overflow", 0.0)))


def windowed_margin(res, V, W):
    """Minus the largest energy made over a window [J] (``analysis.metrics.windowed_excess``):
    PSPM and pd credit the held dissipation each side booked since its last event; TDPA, wave
    and tank book every tick into their storage S, so nothing is pending.  A wall's and a haptic
    run's are ``analysis.metrics.windowed_passivity``'s, whatever the method."""
    if res.config["mode"] in ("wall", "haptic"):
        from pspm.analysis.metrics import windowed_passivity

        return windowed_passivity(res, V, W)["passivity_margin_windowed"]
    credit = 0.0
    if method_name(res) in ("pspm", "pd"):
        credit = sum(pending_credit(res, s) for s in (0, 1))
    return -windowed_excess(V - W, credit + np.zeros(len(V)))[0]


def compare_metrics(res, *, cost_per_tick_us=None):
    """The row of the comparison table for one run (``COLUMNS``; haptic mode ``HAPTIC_COLUMNS``),
    JSON-ready (None: undefined)."""
    cfg = res.config
    V, W = passivity(res)
    d = np.linalg.norm(res.servo["x"][0] - res.servo["x"][1], axis=1)
    free = free_motion(res)
    contact = steady_contact(res)
    a = cfg["slave"]["wall"]["axis"]
    K1, K2 = _K(cfg, "master")[a], _K(cfg, "slave")[a]
    ferr = res.servo["f"][0][:, a] + (K1 / K2) * res.servo["f"][1][:, a]
    coord = [q["error_end"] for q in coordination(res) if q["t_start"] > 0]
    tail = res.t >= res.t[-1] - 2.0
    pp = max(float(np.ptp(res.servo["x"][s][tail], axis=0).max()) for s in range(2))
    fin = lambda v: None if v is None or not math.isfinite(v) else float(v)
    acct = res.accounting if res.accounting is not None else np.zeros((2, 4))
    name = method_name(res)
    row = {
        "method": "rkh" if name == "tdpa" and cfg["mode"] == "haptic" else name,
        "passivity_margin": fin(np.min(V[0] + W - V)),
        "passivity_margin_windowed": fin(windowed_margin(res, V, W)),
        "controller_excess": fin(np.max(controller_excess_series(res))),
        "debt_max": float(acct[:, 2].max()),
        "tracking_rms": fin(np.sqrt(np.mean(d[free] ** 2))) if free.any() else None,
        "tracking_max": fin(d[free].max()) if free.any() else None,
        "force_error_rms": fin(np.sqrt(np.mean(ferr[contact] ** 2))) if contact.sum() >= 10 else None,
        "coordination": fin(max(coord)) if coord else None,
        "coordination_each": [fin(c) for c in coord] if coord else None,
        "settling_time": settling_time(res),
        "tail_peak_to_peak": fin(pp),
        "chatter_rms": fin(chatter(applied_force(res, 0)[:, 0], 1.0 / cfg["servo_rate"])),
        "mechanism_energy": fin(mechanism_energy(res)),
        "cost_per_tick_us": fin(cost_per_tick_us),
    }
    if cfg["mode"] == "haptic":         # ``HAPTIC_COLUMNS``
        from pspm.analysis.metrics import port_energy

        row["port_energy_min"] = fin(float(port_energy(res).min()))
    return row


#: (column, unit, meaning) of the comparison table on a servo-rate wall (mode wall)
WALL_COLUMNS = (
    ("method", "", "the wall's method: pd (the plain wall), pspm (the wall as PSPM's set-position), rkh (tdpa.kind = "
     "'rkh': Ryu, Kwon & Hannaford's passivity observer and controller at the wall's port)"),
    ("passive", "", "yes: the windowed margin >= -(passivity_tolerance + damper_memory), as pspm zwidth judges"),
    ("passivity_margin_windowed", "J", "minus the largest energy made over a window, the run's own storage "
     "(analysis.metrics.windowed_passivity; rkh: with the PC's bank, analysis.metrics.pc_bank)"),
    ("passivity_tolerance", "J", "round-off allowance of the margin"),
    ("damper_memory", "J", "one tick of the wall damper's work, which pspm zwidth also allows (analysis.zwidth)"),
    ("wall_penetration_max", "m", "deepest penetration of the device into the wall (true position)"),
    ("wall_penetration_final", "m", "penetration at the end of the run (0: out of contact)"),
    ("wall_ybar_past_max", "m", "how far the set-position went past the wall (PSPM giving way; 0 for pd, rkh)"),
    ("K_displayed", "N/m", "stiffness the device displays: least squares of the wall force on penetration and "
     "velocity in contact (analysis.zwidth.fit_displayed)"),
    ("B_displayed", "N s/m", "damping of the same fit (b + B_displayed < 0: the device and wall together active)"),
    ("fit_r2", "", "R^2 of that fit"),
    ("energy_final", "J", "PSPM: the reservoir E at the end; rkh: the observer's energy E_obs at the end; pd: -"),
    ("energy_min", "J", "PSPM: the reservoir's minimum; rkh: E_obs's minimum (>= 0: the PC held it); pd: -"),
    ("mechanism_energy", "J", "how hard the passivity mechanism worked (PSPM: the jump energy it withheld and the "
     "overflow; rkh: what the PC's damper took, sum alpha v^2 T)"),
    ("chatter_rms", "N", "RMS above 10 Hz of the force the actuator applies"),
    ("saturated_ticks", "", "servo ticks at which the actuator saturated"),
    ("cost_per_tick_us", "us", "core time per servo tick, best of the timed runs"),
)


def wall_compare_metrics(res, *, cost_per_tick_us=None):
    """The row of the comparison table for one wall run (``WALL_COLUMNS``), JSON-ready (None:
    undefined).  The passivity numbers are the run's own (``analysis.compute_metrics``)."""
    from pspm.analysis import compute_metrics
    from pspm.analysis.zwidth import damper_memory, fit_displayed, wall_series

    cfg = res.config
    m = compute_metrics(res)
    t, p, f = wall_series(res)
    fit = fit_displayed(t, p, f)
    name = method_name(res)
    fin = lambda v: None if v is None or not math.isfinite(v) else float(v)
    if name == "tdpa":
        eo = res.method_log["table"]["E_obs"]
        e_final, e_min = float(eo[-1]), float(eo.min())
    elif name == "pspm":
        e_final, e_min = float(res.servo["E"][0][-1]), float(res.servo["E"][0].min())
    else:
        e_final = e_min = None
    mem = damper_memory(res)
    margin, tol = m["passivity_margin_windowed"], m["passivity_tolerance"]
    return {
        "method": "rkh" if name == "tdpa" else name,
        "passive": "yes" if math.isfinite(margin) and margin >= -(tol + mem) else "no",
        "passivity_margin_windowed": fin(margin),
        "passivity_tolerance": fin(tol),
        "damper_memory": fin(mem),
        "wall_penetration_max": fin(m["wall_penetration_max"]),
        "wall_penetration_final": fin(max(float(p[-1]), 0.0)),
        "wall_ybar_past_max": fin(m["wall_ybar_past_max"]),
        "K_displayed": fin(fit.K),
        "B_displayed": fin(fit.B),
        "fit_r2": fin(fit.r2),
        "energy_final": e_final,
        "energy_min": e_min,
        "mechanism_energy": fin(mechanism_energy(res)),
        "chatter_rms": fin(chatter(applied_force(res, 0)[:, 0], 1.0 / cfg["servo_rate"])),
        "saturated_ticks": int(res.saturated_ticks[0]),
        "cost_per_tick_us": fin(cost_per_tick_us),
    }
