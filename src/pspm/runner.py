"""One scenario run from name to run directory: resolve, simulate, analyse, write, plot.

The driver behind ``pspm run`` and ``pspm reproduce``, over the public API (``pspm.api``); may
import every layer below it.
"""

__all__ = ["format_summary", "run_scenario"]


def _method_lines(m):
    """A named method's lines (``pspm run --method``): its comparison row's passivity and what its
    mechanism did, and, for RKH's observer at a device port, E_obs and its controller."""
    row, tot = m.get("compare", {}), m.get("method_totals", {})
    lines = []
    if "passivity_margin" not in m:
        margins = ", ".join(f"{k} {row[k]:.4g} J" for k in ("passivity_margin", "passivity_margin_windowed")
                            if row.get(k) is not None)
        lines.append(f"  method {row.get('method')}: {margins} (its comparison row, pspm.analysis.compare)")
    if "E_obs_min" in tot:
        lines.append(f"  rkh at the device port  E_obs min {tot['E_obs_min'][0]:.4g} J, final "
                     f"{tot['E_obs_final'][0]:.4g} J; the PC acted on {int(tot['pc_ticks'][0])} ticks and took "
                     f"{tot['withheld'][0]:.4g} J" + (f"; its one-sample f v T missed up to "
                                                      f"{m['rkh_prediction_error']:.3g} J"
                                                      if "rkh_prediction_error" in m else ""))
    elif row.get("mechanism_energy") is not None:
        lines.append(f"  mechanism energy       {row['mechanism_energy']:.4g} J (withheld or dissipated)")
    return lines


def format_summary(m):
    """The summary lines of a run's metrics, as `pspm run` prints them (a named method's run: its
    comparison row's lines, ``_method_lines``)."""
    from pspm.analysis.metrics import passivity_verdict

    if "passivity_margin" not in m:
        return "\n".join(_method_lines(m))
    lines = [f"  passivity margin       {m['passivity_margin']:.4g} J from t = 0, "
             f"{m['passivity_margin_windowed']:.4g} J over every window (>= 0 up to round-off: passive)"]
    if "passivity_margin_windowed2" in m:
        lines.append(f"  per side, windowed     {m['passivity_margin_windowed1']:.4g} / "
                     f"{m['passivity_margin_windowed2']:.4g} J (the network as an energy port)")
    lines.append(f"  {passivity_verdict(m)}")
    if "hybrid_passivity_margin" in m:
        lines.append(f"  hybrid passivity (8)   min port work + V(0) = {m['hybrid_passivity_margin']:.4g} J (>= 0); "
                     f"{m['ve_steps']} VE steps, mean T {1e3 * m['ve_T_mean']:.1f} ms")
    if "ve_generated_energy" in m:
        lines.append(f"  MuJoCo energy audit    generated {m['ve_generated_energy']:.4g} J over "
                     f"{m['ve_generated_steps']} steps (net {m['ve_generated_net']:.4g} J), charged "
                     f"{m['ve_audit_charged']:.4g} J; coupling work on the world {m['ve_coupling_work']:.4g} J")
    for s in (1, 2):
        eff = m[f"harvest_efficiency{s}"]
        mod = 100 * (m[f"modulated_fraction{s}"] or 0)
        lines.append(f"  side {s}: events {m[f'events{s}']}, modulated {mod:.1f} %, "
                     f"harvest efficiency {'-' if eff is None else f'{eff:.3f}'}, "
                     f"sent/received/discarded {m[f'energy_sent{s}']:.4g}/{m[f'energy_received{s}']:.4g}/"
                     f"{m[f'energy_discarded{s}']:.4g} J")
    for d, st in m["network"].items():
        mi = st["mean_accepted_interval"]
        lines.append(f"  network {d}: sent {st['sent']}, arrived {st['arrived']}, accepted {st['accepted']} "
                     f"({100 * st['accepted_fraction']:.1f} %), stale {st['stale']}, duplicates {st['duplicates']}, "
                     f"lost {st['lost']}, mean accepted interval {'-' if mi is None else f'{1e3 * mi:.1f} ms'}")
    if m.get("force_ratio") is not None:
        lines.append(f"  force ratio f1/f2      {m['force_ratio']:.4g} (expected {m['force_ratio_expected']:.4g})")
    lines.append(f"  energy in flight       max {m['energy_in_flight_max']:.4g} J, "
                 f"final {m['energy_in_flight_final']:.4g} J")
    lines.append(f"  final |x1 - x2|        {m['final_abs_x1_minus_x2']:.4g}")
    if "compare" in m:
        lines += _method_lines(m)
    return "\n".join(lines)


def warn_active(cfg):
    """With ``pspm.allow_active``: one line on stderr per condition of passivity the config breaks."""
    import sys

    from pspm.scenarios.conditions import held_violations

    if cfg["pspm"].get("allow_active"):
        for v in held_violations(cfg):
            print(f"warning: {v.message} (pspm.allow_active = true: run anyway, reported NOT PASSIVE)", file=sys.stderr)


def run_scenario(name, out, *, seed=None, overrides=(), plot=True, quiet=False, method=None):
    """Resolve, simulate, analyse and write one run (``pspm run``); returns (result, metrics).
    ``method``: a coupling method (``pspm.api.load_config``'s; None: pspm, or pd by
    ``pspm.enabled``).

    The public API's steps (``pspm.api``): ``load_config``, ``simulate``, ``Result.save``."""
    from pspm.api import load_config, simulate

    cfg = load_config(name, seed=seed, overrides=overrides, method=method)
    warn_active(cfg)
    res = simulate(cfg)
    res.save(out, plot=plot)
    if not quiet:
        print(f"{cfg['name']}: {cfg['duration']:g} s simulated -> {out}")
        print(format_summary(res.metrics))
    return res, res.metrics
