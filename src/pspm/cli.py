"""Command line: ``pspm list | run | reproduce | bench``.

Bad input (unknown scenario or key, wrong type, out-of-range value) prints one line
``pspm: error: ...`` and exits with 2 before anything is written.
"""
import argparse
import json
import sys
from pathlib import Path


def _cmd_list(a):
    from pspm.scenarios import resolve, scenario_names

    for name in scenario_names():
        cfg = resolve(name)
        print(f"{name:<16} {cfg['duration']:>6g} s  {cfg['description']}")
    return 0


def _fmt_summary(m):
    lines = [f"  passivity margin       {m['passivity_margin']:.4g} J (>= 0: passive)"]
    if "hybrid_passivity_margin" in m:
        lines.append(f"  hybrid passivity (8)   min port work + V(0) = {m['hybrid_passivity_margin']:.4g} J (>= 0); "
                     f"{m['ve_steps']} VE steps, mean T {1e3 * m['ve_T_mean']:.1f} ms")
    for s in (1, 2):
        eff = m[f"harvest_efficiency{s}"]
        lines.append(f"  side {s}: events {m[f'events{s}']}, modulated {100 * (m[f'modulated_fraction{s}'] or 0):.1f} %, "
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
    lines.append(f"  energy in flight       max {m['energy_in_flight_max']:.4g} J, final {m['energy_in_flight_final']:.4g} J")
    lines.append(f"  final |x1 - x2|        {m['final_abs_x1_minus_x2']:.4g}")
    return "\n".join(lines)


def run_scenario(name, out, *, seed=None, overrides=(), plot=True, quiet=False):
    """Resolve, simulate, analyse and write one run; returns (result, metrics)."""
    from pspm.analysis import compute_metrics
    from pspm.scenarios import resolve
    from pspm.sim import simulate
    from pspm.sim.output import write_run

    cfg = resolve(name, overrides, seed=seed)
    res = simulate(cfg)
    metrics = compute_metrics(res)
    write_run(res, out, metrics)
    if plot:
        from pspm.plotting import plot_run

        plot_run(res, Path(out) / "figure.png")
    if not quiet:
        print(f"{cfg['name']}: {cfg['duration']:g} s simulated -> {out}")
        print(_fmt_summary(metrics))
    return res, metrics


def _cmd_run(a):
    run_scenario(a.scenario, a.out, seed=a.seed, overrides=a.set, plot=not a.no_plot)
    return 0


def _cmd_reproduce(a):
    from pspm.reproduce import reproduce

    ok = reproduce(a.out, seed=a.seed)
    return 0 if ok else 1


def _cmd_bench(a):
    from pspm.bench import bench

    res = bench(repeat=a.repeat)
    if a.json:
        print(json.dumps(res))
    else:
        for name, r in res.items():
            print(f"{name:<12} {r['simulated_seconds']:>7g} s simulated in {1e3 * r['core_seconds']:.1f} ms "
                  f"core -> {r['realtime_factor']:.0f}x real time; cold start {r['cold_start_seconds']:.2f} s")
    return 0


def _parser():
    p = argparse.ArgumentParser(prog="pspm", description="Passive set-position modulation: simulate, "
                                "reproduce the paper, benchmark.")
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="list the shipped scenarios")
    r = sub.add_parser("run", help="simulate a scenario and write its run directory")
    r.add_argument("scenario", help="scenario name (see `pspm list`) or path to a TOML file")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--seed", type=int, default=None, help="seed of the network's randomness")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key with a TOML value, e.g. network.delay.max=1.5")
    r.add_argument("--no-plot", action="store_true", help="do not write figure.png")
    q = sub.add_parser("reproduce", help="run every Section III and IV scenario and write report.md")
    q.add_argument("--out", required=True, help="output directory")
    q.add_argument("--seed", type=int, default=None, help="seed for every scenario")
    b = sub.add_parser("bench", help="real-time factor of the simulation core")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--repeat", type=int, default=5, help="timed repetitions (best is reported)")
    return p


def main(argv=None):
    from pspm.scenarios import ConfigError

    a = _parser().parse_args(argv)
    try:
        return {"list": _cmd_list, "run": _cmd_run, "reproduce": _cmd_reproduce, "bench": _cmd_bench}[a.cmd](a)
    except ConfigError as exc:
        print(f"pspm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pspm: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:      # e.g. `pspm run ... | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
