"""``pspm reproduce``: run every Section III and IV scenario and write ``report.md``.

Each scenario is run into ``OUT/<name>/`` (the run contract, with its figure).  The report puts
each of the paper's claims beside the figure measured here and a pass/fail.  Where the
independent checker ``verify_run.py`` is found (``$PSPM_VERIFIER`` or ``../shared/tools/`` from
the working directory or the package's checkout), it is run on every output too.
"""
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

#: Section III scenarios in report order
SCENARIOS = ("contact", "contact-iir", "takeoff", "stabilize", "stabilize-off", "stabilize-echo",
             "contact-3dof", "arm-2link", "haptic-contact", "haptic-push", "haptic-push-off")


def _passive(m, r, runs):
    tol = 1e-3 + 0.02 * m["stored_energy_max"]
    return f"margin {m['passivity_margin']:.3g} J, max excess {m['passivity_excess_max']:.2g} J (tol {tol:.2g} J)", \
        m["passivity_excess_max"] <= tol


def _force(m, r, runs):
    if m["force_ratio"] is None:
        return "no steady contact found", False
    return (f"f1/f2 = {m['force_ratio']:.3f} vs -K1/K2 = {m['force_ratio_expected']:.3f} "
            f"({100 * m['force_ratio_error']:.2f} %)", m["force_ratio_error"] <= 0.10)


def _coord(m, r, runs):
    c = [q for q in m["coordination"] if q["t_start"] > 0] or m["coordination"]
    if not c:
        return "no release phase", False
    worst = max(q["error_end"] for q in c)
    errs = ", ".join(f"{1e3 * q['error_end']:.3f}" for q in c)
    return f"x1 - x2 distance at the end of each release: {errs} mm", \
        worst < 2e-3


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
    tol = 1e-3 + 0.02 * m["stored_energy_max"]
    return (f"(8) with d^2 = V(0): min_t [int f1 v1 dt + sum f_k vhat_k T_k] + V(0) = "
            f"{m['hybrid_passivity_margin']:.3g} J; max excess of V(t) - V(0) over the port work "
            f"{m['passivity_excess_max']:.2g} J (tol {tol:.2g} J)"), (m["hybrid_passivity_margin"] >= 0
                                                                     and m["passivity_excess_max"] <= tol)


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


CLAIMS = {
    "contact": [("Fig. 2", "closed loop passive", _passive),
                ("Fig. 2", "force reflected, f1 = -K1 K2^-1 f2 in steady contact", _force),
                ("Fig. 2", "positions coordinate when released", _coord),
                ("Sec. III", "stale packets dropped: a sparse set-position sequence", _network)],
    "contact-iir": [("Fig. 3", "closed loop passive", _passive),
                    ("Fig. 3", "force reflected, f1 = -K1 K2^-1 f2", _force),
                    ("Fig. 3", "positions coordinate when released", _coord),
                    ("Sec. III", "IIR: a PSPM event every 5 ms", _iir_interval),
                    ("eq. (6)", "IIR improves the harvesting efficiency", _iir_efficiency)],
    "takeoff": [("Fig. 4", "slave still until E1 hits its ceiling and energy is shuffled, then follows",
                 _takeoff), ("Fig. 4", "closed loop passive", _passive)],
    "stabilize": [("Fig. 5", "closed loop passive", _passive),
                  ("Fig. 5", "system settles after the release at 3.5 s", _settles)],
    "stabilize-off": [("Sec. III", "without PSPM the teleoperator goes unstable", _unstable)],
    "stabilize-echo": [("Alg. 1", "closed loop passive (letter of Algorithm 1, echo on)", _passive),
                       ("-", "energy bouncing between full reservoirs", _echo)],
    "contact-3dof": [("Sec. III", "n-DOF: passive", _passive),
                     ("Sec. III", "n-DOF: force reflected on the contact axis", _force)],
    "haptic-contact": [("Fig. 6", "hybrid passivity (8)", _hybrid),
                       ("Fig. 6", "force reflected during contact, f1 = -K1 K2^-1 f2", _force),
                       ("Fig. 6", "coordination outside the wall", _coord)],
    "haptic-push": [("Fig. 8", "hybrid passivity (8)", _hybrid),
                    ("Fig. 8", "with PSPM the push dies out: stable", _push_decays)],
    "haptic-push-off": [("Fig. 7", "without PSPM: wild oscillation, bounded by the force saturation",
                         _push_oscillates)],
    "arm-2link": [("Sec. II", "nonlinear arm (1): passive", _passive),
                  ("Sec. II", "nonlinear arm: coordination when released", _coord),
                  ("Sec. II", "nonlinear arm: force (torque) reflection", _force)],
}


def find_verifier():
    """Path of verify_run.py, or None."""
    cands = [os.environ.get("PSPM_VERIFIER", "")]
    roots = (Path.cwd().parent, Path(__file__).resolve().parents[3])
    cands += [str(p / "shared" / "tools" / "verify_run.py") for p in roots]
    for c in cands:
        if c and Path(c).is_file():
            return Path(c)
    return None


def reproduce(out, *, seed=None, names=SCENARIOS):
    """Run the scenarios into ``out`` and write ``out/report.md``; True if every claim passes."""
    from pspm.runner import run_scenario

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    verifier = find_verifier()
    runs, rows = {}, []
    t_all = time.perf_counter()
    for i, name in enumerate(names):
        t0 = time.perf_counter()
        print(f"[{i + 1}/{len(names)}] {name} ...", end="", flush=True)
        res, m = run_scenario(name, out / name, seed=seed, quiet=True)
        runs[name] = {"result": res, "metrics": m}
        ver = None
        if verifier is not None:
            p = subprocess.run([sys.executable, str(verifier), str(out / name)], capture_output=True, text=True)
            ver = (p.returncode == 0, p.stdout.strip().splitlines()[-1] if p.stdout.strip() else p.stderr.strip())
        runs[name]["verify"] = ver
        print(f" {time.perf_counter() - t0:.1f} s" + (f"; {ver[1]}" if ver else ""))
    for name in names:
        m, r = runs[name]["metrics"], runs[name]["result"]
        for fig, claim, fn in CLAIMS.get(name, []):
            text, ok = fn(m, r, runs)
            rows.append((name, fig, claim, text, ok))
        ver = runs[name]["verify"]
        if ver is not None and runs[name]["result"].config["pspm"]["enabled"]:
            rows.append((name, "-", "independent check (verify_run.py)", ver[1], ver[0]))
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
             "| scenario | paper | claim | measured | result |", "|---|---|---|---|---|"]
    for name, fig, claim, text, ok in rows:
        lines.append(f"| `{name}` | {fig} | {claim} | {text} | {'pass' if ok else '**FAIL**'} |")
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
    lines.append("")
    for name in names:
        cfg = runs[name]["result"].config
        lines += [f"## `{name}`", "", cfg["description"], "", f"![{name}]({name}/figure.png)", ""]
    lines += compare_section(out, seed=seed)
    (out / "report.md").write_text("\n".join(lines) + "\n")
    print(f"report: {out / 'report.md'} ({'all claims pass' if ok_all else 'some claims FAIL'})")
    return ok_all


#: the scenarios of the comparison section
COMPARE_SCENARIOS = ("contact", "stabilize", "track")


def compare_section(out, *, seed=None, names=COMPARE_SCENARIOS):
    """The report's last section: ``pspm compare`` of every method on ``names`` into
    ``out/compare/<name>/``; returns its Markdown lines.  Measured, not claims of the paper: it
    does not change ``reproduce``'s result."""
    from pspm.compare import DEFAULT_METHODS, compare, legend_markdown, table_markdown

    out = Path(out)
    lines = ["## The methods compared (`pspm compare`)", "",
             "Every scenario run with each coupling method (" + ", ".join(f"`{m}`" for m in DEFAULT_METHODS) +
             ") on the same robots, gains, operator script, walls and channel realisation.", ""]
    for name in names:
        t0 = time.perf_counter()
        print(f"[compare] {name} ...", end="", flush=True)
        rows, _ = compare(name, out / "compare" / name, methods=DEFAULT_METHODS, seed=seed, quiet=True)
        print(f" {time.perf_counter() - t0:.1f} s")
        passive = [r["method"] for r in rows if r["method"] != "pd" and (r["passivity_margin"] or 0.0) < -1e-6]
        lines += [table_markdown(rows, title=f"`{name}`"), "",
                  "Passive methods whose margin went below -1 uJ: " + (", ".join(passive) if passive else "none") + ".",
                  "", f"![compare {name}](compare/{name}/compare.png)", ""]
    lines += [legend_markdown(), ""]
    return lines
