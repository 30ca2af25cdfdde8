"""Command line: ``pspm list | run | compare | reproduce | bench | sweep [run|plot] | zwidth | side | relay |
teleop | keygen | devices | trace stats | export``, one parser tree (``_parser``).

Bad input (unknown scenario or key, wrong type, out-of-range value) prints one line
``pspm: error: ...`` and exits with 2 before anything is written; so does a missing optional
part (``pspm.extras.MissingExtra``, naming the extra to install).  Values of one kind are parsed
by one function each (``pspm.parse``: host:port, durations, partitions T0:T1).  A closed output
pipe (``pspm list | head -1``) ends the command quietly with 0.
"""
import argparse
import json
import math
import os
import sys
import time
from pathlib import Path


def _cmd_list(a):
    from pspm.scenarios import resolve, scenario_names

    for name in scenario_names():
        cfg = resolve(name)
        print(f"{name:<16} {cfg['duration']:>6g} s  {cfg['description']}")
    return 0


def _cmd_run(a):
    from pspm.runner import run_scenario

    run_scenario(a.scenario, a.out, seed=a.seed, overrides=a.set, plot=not a.no_plot, method=a.method)
    return 0


def _cmd_compare(a):
    from pspm.api import compare
    from pspm.comparison import parse_methods

    methods = None if a.methods is None else parse_methods(a.methods)      # None: the scenario's default
    t0 = [time.perf_counter()]

    def progress(m, res):
        print(f"  {m:<5} {time.perf_counter() - t0[0]:5.1f} s (core {1e3 * res.metrics['core_seconds']:.0f} ms)",
              flush=True)
        t0[0] = time.perf_counter()

    cmp = compare(a.scenario, methods=methods, seed=a.seed, overrides=a.set, repeat=a.repeat, progress=progress)
    cmp.save(a.out, plot=not a.no_plot)
    print(cmp.table())
    print(f"-> {a.out}/compare.md, compare.csv" + ("" if a.no_plot else ", compare.png"))
    return 0


def _cmd_reproduce(a):
    from pspm.reproduce import reproduce

    ok = reproduce(a.out, seed=a.seed)
    return 0 if ok else 1


def _cmd_bench(a):
    from pspm.bench import bench, bench_sweep
    from pspm.scenarios import ConfigError

    if a.dashboard:
        from pspm.dashboard import require
        from pspm.dashboard.bench import dashboard_bench

        if not (math.isfinite(a.seconds) and a.seconds > 0) or a.pairs < 1:
            raise ConfigError("--seconds: must be a finite number > 0; --pairs: must be >= 1")
        require()
        res = dashboard_bench(seconds=a.seconds, pairs=a.pairs, realtime=a.realtime)
        if a.json:
            print(json.dumps(res))
            return 0
        print(f"servo loops of pspm teleop teleop-demo{' --realtime' if a.realtime else ''}, {a.seconds:g} s runs, "
              f"{a.pairs} each, alternating; the page open in {res['page']} (medians)")
        for mode in ("without", "with"):
            q = res["summary"][mode]
            print(f"  {mode:<7} dashboard: " + "; ".join(
                f"{s} servo period p99 {1e3 * q[s]['servo_period_p99']:.3f} ms, deadline misses "
                f"{q[s]['deadline_misses']:.0f} ({q[s]['misses_range'][0]}-{q[s]['misses_range'][1]})"
                for s in ("master", "slave")))
        return 0
    if a.lateness:
        from pspm.bench import lateness_bench

        if not (math.isfinite(a.seconds) and a.seconds > 0) or a.pairs < 1:
            raise ConfigError("--seconds: must be a finite number > 0; --pairs: must be >= 1")
        res = lateness_bench(seconds=a.seconds, pairs=a.pairs)
        if a.json:
            print(json.dumps(res))
            return 0
        g = res["granted"] or {}
        got = [f"SCHED_FIFO {g['priority']}" if g.get("sched_fifo") else None,
               "mlockall" if g.get("mlockall") else None, None if g.get("cpu") is None else f"CPU {g['cpu']}"]
        print(f"tick lateness of a side over {a.seconds:g} s ({a.pairs} runs each, medians); --realtime granted "
              f"{', '.join(q for q in got if q) or 'nothing'}" + (f", refused {', '.join(g['refused'])}"
                                                                  if g.get("refused") else ""))
        for mode in ("normal", "realtime"):
            q = res["summary"][mode]
            print(f"  {mode:<9} p50 {1e6 * q['p50']:.1f} us, p99 {1e6 * q['p99']:.1f} us, max {1e3 * q['max']:.2f} ms, "
                  f"deadline misses {q['misses']:.0f} per run, servo period p99 {1e3 * q['period_p99']:.3f} ms")
        return 0
    if a.cold:
        from pspm.bench import COLD_TARGETS, cold_bench

        only = [t for t in (a.only or "").split(",") if t] or None
        bad = [t for t in only or () if t not in COLD_TARGETS]
        if bad:
            raise ConfigError(f"--only: unknown target(s) {', '.join(bad)}; known: {', '.join(COLD_TARGETS)}")
        res = cold_bench(only, progress=None if a.json else
                         (lambda n: print(f"  {n}: {COLD_TARGETS[n][0][0]} ...", file=sys.stderr, flush=True)))
        if a.json:
            print(json.dumps(res))
            return 0
        lb, la = res["load_before"], res["load_after"]
        print(f"first runs, each in a fresh process and numba cache ({res['date']}, {res['cpus']} CPUs, load average "
              f"{lb[0]:.2f} before, {la[0]:.2f} after)")
        print(f"  {'target':<15} {'wall [s]':>9} {'CPU [s]':>8}  command (cache at the start)")
        for name, r in res["targets"].items():
            if "skipped" in r:
                print(f"  {name:<15} skipped: {r['skipped']}")
                continue
            print(f"  {name:<15} {r['wall_seconds']:9.1f} {r['cpu_seconds']:8.1f}  {r['command']} ({r['cache']})")
        return 0
    if a.sweep:
        if a.runs < 1 or a.duration <= 0 or (a.workers is not None and a.workers < 1):
            raise ConfigError("--runs, --duration, --workers: must be positive")
        res = bench_sweep(runs=a.runs, duration=a.duration, workers=a.workers)
        r = res["sweep"]
        if a.json:
            print(json.dumps(res))
        else:
            print(f"sweep: {r['runs']} runs x {a.duration:g} s of contact ({r['simulated_seconds']:g} simulated s) in "
                  f"{r['wall_seconds']:.1f} s wall on {r['workers']} workers ({r['runs_per_second']:.0f} runs/s in the "
                  f"fan-out); one run {1e3 * r['run_seconds_serial']:.1f} ms serial "
                  f"({1e3 * r['core_seconds_serial']:.1f} ms of core); parallel efficiency "
                  f"{r['parallel_efficiency']:.2f} (fan-out {r['fanout_efficiency']:.2f}, against the core alone "
                  f"{r['core_efficiency']:.2f})")
        return 0
    res = bench(repeat=a.repeat, flood=not a.no_flood, sim=not a.transport)
    if a.json:
        print(json.dumps(res))
    else:
        for name, r in res.items():
            if name == "host":
                print(f"{'host':<12} {r['date']}, {r['cpus']} CPUs, load average {r['load_before'][0]:.2f} before, "
                      f"{r['load_after'][0]:.2f} after")
                continue
            if name == "c_loop":
                if "skipped" in r:
                    print(f"{'c loop':<12} skipped: {r['skipped']}")
                else:
                    print(f"{'c loop':<12} the same contact model in plain C ({r['compiler']} {r['flags']}): "
                          f"{1e3 * r['core_seconds']:.1f} ms for {r['simulated_seconds']:g} s; pspm's loop at "
                          f"{r['ratio']:.2f}x its speed (goal >= 1.0)")
                continue
            if name == "udp_loopback":
                print(f"{'udp':<12} loopback round trip (seal, socket, replay window, open, both ways): "
                      f"p50 {r['roundtrip_us_p50']:.0f} us, p99 {r['roundtrip_us_p99']:.0f} us over {r['n']}")
                continue
            if name == "crypto":
                print(f"{'crypto':<12} per data datagram: seal {r['seal_us']:.1f} us, open {r['open_us']:.1f} us; "
                      f"per handshake (both ends) {r['handshake_us']:.0f} us; a replayed hello refused in "
                      f"{r['hello_replay_us']:.0f} us")
                continue
            if name == "compare":
                per = ", ".join(f"{m} {1e3 * t:.0f}" for m, t in r["methods"].items())
                print(f"{'compare':<12} {len(r['methods'])} methods on {r['scenario']} ({r['simulated_seconds']:g} s "
                      f"each): {r['core_seconds']:.2f} s of core ({per} ms; goal < 2 s)")
                continue
            if name == "flood":
                q, f, d = r["quiet"], r["flooded"], r["decoy"]
                print(f"{'flood':<12} servo period p99 {1e3 * q['servo_period_p99']:.3f} ms quiet, "
                      f"{1e3 * f['servo_period_p99']:.3f} ms under {r['rate']:.0f} datagrams/s "
                      f"({r['ratio']:.2f}x; goal <= 2x); {1e3 * d['servo_period_p99']:.3f} ms with the same flood "
                      f"sent elsewhere (the flooder's cost to the host; the flood {r['ratio_decoy']:.2f}x of it); "
                      f"deadline misses {q['deadline_misses']} / {d['deadline_misses']} / {f['deadline_misses']}; "
                      f"flood datagrams read {f['flood_read']} of {r['flood_sent']}, genuine delivered "
                      f"{f['ok']} of {f['packets_sent_genuine']}"
                      + ("; side on CPU 0, flooder on CPU 1" if r.get("pinned") else ""))
                continue
            what = f" (MuJoCo VE, T_k = {1e3 * r['ve_T']:g} ms, with logs; goal >= 100x)" if "ve_T" in r else ""
            print(f"{name:<12} {r['simulated_seconds']:>7g} s simulated in {1e3 * r['core_seconds']:.1f} ms "
                  f"core -> {r['realtime_factor']:.0f}x real time; cold start {r['cold_start_seconds']:.2f} s{what}")
    return 0


def _cmd_keygen(a):
    from pspm.runtime.wire import keygen
    from pspm.scenarios import ConfigError

    try:
        keygen(a.file)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    print(f"pspm keygen: wrote a fresh 32-byte key to {a.file} (mode 0600); give it to both sides with "
          f"--key-file {a.file}", file=sys.stderr)
    return 0


def _arg(parse, name):
    """An argparse ``type`` from a parser of ``pspm.parse`` (ValueError -> argparse's usage error)."""
    def typ(text):
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    typ.__name__ = name
    return typ


def _hostport_arg(allow_zero):
    from pspm.parse import hostport

    return _arg(lambda text: hostport(text, allow_zero=allow_zero), "HOST:PORT")


def _duration_arg():
    from pspm.parse import duration

    return _arg(duration, "duration")


def _partition_arg():
    from pspm.parse import partition

    return _arg(partition, "T0:T1")


def _int_arg(name):
    def parse(text):
        try:
            return int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    parse.__name__ = name
    return parse


def _realtime_args(p):
    from pspm.runtime.realtime import DEFAULT_PRIORITY, priority_range

    lo, hi = priority_range()
    p.add_argument("--realtime", action="store_true",
                   help="run the servo loop(s) with SCHED_FIFO, memory locked (mlockall) and pinned to a CPU, as far "
                   "as the OS grants them (what it refuses is said in one line; the run summary says what was granted)")
    p.add_argument("--realtime-priority", type=_int_arg("--realtime-priority"), default=None, metavar="P",
                   help=f"with --realtime: the SCHED_FIFO priority, {lo}..{hi} (default {DEFAULT_PRIORITY})")


def _dashboard_args(p):
    p.add_argument("--dashboard", action="store_true",
                   help="serve the live dashboard (a local web page: plots, the mouse operator, controls); the run "
                   "waits for Start on the page")
    p.add_argument("--port", type=_int_arg("--port"), default=None, metavar="P",
                   help="with --dashboard: the page's TCP port (default 8765; 0: any free port)")
    p.add_argument("--dashboard-host", default=None, metavar="H",
                   help="with --dashboard: the address to bind (default 127.0.0.1); anywhere but loopback the URL "
                   "carries a random access token, and a request without it gets 403")
    p.add_argument("--open", action="store_true", help="with --dashboard: open the page in the web browser")
    p.add_argument("--foxglove", action="store_true", help="instead of --dashboard: stream the run live to Foxglove "
                   "(a WebSocket server, on 127.0.0.1 unless --foxglove-host; the 'foxglove' extra); the run "
                   "starts at once")
    p.add_argument("--foxglove-port", type=_int_arg("--foxglove-port"), default=None, metavar="P",
                   help="with --foxglove: its TCP port (default 8766; 0: any free port)")
    p.add_argument("--foxglove-host", default=None, metavar="H",
                   help="with --foxglove: the address to listen on (default 127.0.0.1); anywhere but loopback the "
                   "URL carries a random access token, and a connection without it gets 403")


def _cmd_sweep(a):
    from pspm.scenarios import ConfigError
    from pspm.sweep.spec import load_spec

    if a.workers is not None and a.workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {a.workers}")
    if a.workers is not None and a.scheduler:
        raise ConfigError("--workers: not with --scheduler (the cluster has its own workers)")
    spec = load_spec(a.spec)
    from pspm.sweep.cluster import run_sweep

    run_sweep(spec, a.out, workers=a.workers, scheduler=a.scheduler, resume=a.resume, progress=not a.no_progress)
    print(f"maps: pspm sweep plot {a.out}")
    return 0


def _cmd_sweep_plot(a):
    from pspm.plotting.sweep import plot_sweep
    from pspm.sweep.maps import read_maps

    title, figures = read_maps(a.dir, x=a.x, y=a.y, metrics=a.metric or None, methods=a.method or None,
                               largest=a.largest)
    for path in plot_sweep(figures, Path(a.out) if a.out else Path(a.dir) / "maps", title=title):
        print(path)
    return 0


def _cmd_zwidth(a):
    from pspm.api import zwidth
    from pspm.scenarios import ConfigError
    from pspm.sweep.zwidth import parse_methods, parse_range

    if a.workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {a.workers}")
    if a.refine < 0:
        raise ConfigError(f"--refine: must be >= 0, got {a.refine}")
    methods = parse_methods(a.methods)
    K = parse_range(a.K, "--K", log=True) if a.K else None
    B = parse_range(a.B, "--B", log=False) if a.B else None
    zw = zwidth(a.scenario, methods=methods, K=K, B=B, refine=a.refine, workers=a.workers, overrides=a.set,
                excitation=a.excitation, progress=not a.no_progress)
    zw.save(a.out, plot=not a.no_plot)
    print(f"{zw.config['name']}: b = {zw.b:g} N s/m, T = {1e3 * zw.T:g} ms, velocity {zw.velocity}; "
          f"largest passive K per B [N/m] (Colgate's 2 (b - |B|) / T in brackets)")
    for m, s in zw.summary.items():
        cells = []
        for q in s["boundary"]:
            k = "none" if math.isnan(q["K_passive"]) else (f">= {q['K_passive']:.0f}" if math.isnan(q["K_active"])
                                                          else f"{q['K']:.0f}")
            cells.append(f"B {q['B']:+.2g}: {k} ({q['K_analytic']:.0f})")
        print(f"  {m:<13} " + "; ".join(cells))
        print(f"  {'':<13} stiffest wall displayed by a passive, stable run: {s['K_displayed_max']:.0f} N/m")
    print(f"-> {a.out}/zwidth.csv, zwidth.json" + ("" if a.no_plot else ", zwidth.png"))
    return 0


def _cmd_side(a):
    from pspm.apps.side import side_main
    from pspm.interop.foxglove_live import check, run_side

    return run_side(a, side_main) if check(a) else side_main(a)


def _cmd_relay(a):
    from pspm.apps.relay import relay_main

    return relay_main(a)


def _cmd_teleop(a):
    from pspm.apps.teleop import teleop
    from pspm.interop.foxglove_live import check as fox_check
    from pspm.runner import format_summary
    from pspm.scenarios import ConfigError

    parts = list(a.partition)
    if a.realtime_priority is not None and not a.realtime:
        raise ConfigError("--realtime-priority: only with --realtime")
    if a.realtime:
        from pspm.runtime.realtime import DEFAULT_PRIORITY, check_priority

        try:
            check_priority(DEFAULT_PRIORITY if a.realtime_priority is None else a.realtime_priority)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    from pspm.dashboard.launch import check_options

    try:
        check_options(dashboard=a.dashboard, port=a.port, host=a.dashboard_host, open_browser=a.open)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if a.out is None:
        if not a.dashboard:
            raise ConfigError("--out: required (only with --dashboard it defaults to a new runs/SCENARIO-TIME)")
        # a person trying the page: a fresh directory each time, never one written before
        a.out = os.path.join("runs", f"{Path(a.scenario).stem}-{time.strftime('%Y%m%d-%H%M%S')}")
        print(f"run directory: {a.out}", flush=True)
    dashboard = None
    if a.dashboard:
        dashboard = {"host": a.dashboard_host, "port": a.port, "open": a.open}
    foxglove = {"port": a.foxglove_port, "host": a.foxglove_host} if fox_check(a) else None
    res, pair = teleop(a.scenario, a.out, overrides=a.set, seed=a.seed, partitions=parts, plot=not a.no_plot,
                       device=a.device, realtime=a.realtime, realtime_priority=a.realtime_priority,
                       dashboard=dashboard, foxglove=foxglove)
    print(f"{res.config['name']}: {res.config['duration']:g} s in real time over UDP -> {a.out}")
    print(format_summary(pair["metrics"]))
    for d, st in pair["metrics"]["network"].items():
        r = st.get("relay") or {}
        rel = "-" if r.get("dropped") is None else f"{r['dropped']} of {r['data']}"
        print(f"  loss {d}: {st['lost']} of {st['sent']} packets never delivered ({100 * st['lost_fraction']:.1f} %; "
              f"distinct sequence numbers), {st['duplicates']} duplicate copies; the relay dropped {rel}")
    for name, m in pair["sides"].items():
        g = m.get("realtime")
        if g is not None:
            got = [f"SCHED_FIFO {g['priority']}" if g["sched_fifo"] else None, "mlockall" if g["mlockall"] else None,
                   None if g["cpu"] is None else f"CPU {g['cpu']}"]
            print(f"  {name}: --realtime granted {', '.join(q for q in got if q) or 'nothing'}"
                  + (f"; refused {', '.join(g['refused'])}" if g["refused"] else ""))
        d = m["one_way_delay_p50"]
        print(f"  {name}: servo period p50/p99/max {1e3 * m['servo_period_p50']:.3f}/{1e3 * m['servo_period_p99']:.3f}/"
              f"{1e3 * m['servo_period_max']:.1f} ms, tick lateness p50/p99/max {1e6 * m['tick_lateness_p50']:.0f}/"
              f"{1e6 * m['tick_lateness_p99']:.0f}/{1e6 * m['tick_lateness_max']:.0f} us, deadline misses "
              f"{m['deadline_misses']}, watchdog cuts {m['watchdog_cuts']}, one-way delay p50 "
              f"{'-' if d is None else f'{1e3 * d:.1f} ms'}, rejected datagrams "
              f"{sum(v for k, v in m['decode'].items() if k not in ('ok', 'handshake'))}")
    return 0


def _cmd_export(a):
    from pspm.interop.mcap_export import cli

    return cli(a)


def _cmd_devices(a):
    from pspm.runtime.device_status import cli

    return cli(a)


def _cmd_trace(a):
    from pspm.network.recorded import format_stats, trace_stats
    from pspm.scenarios import ConfigError

    if not (math.isfinite(a.one_way) and 0 < a.one_way <= 1):
        raise ConfigError(f"--one-way: must be in (0, 1], got {a.one_way:g}")
    try:
        print("\n".join(format_stats(trace_stats(a.file, one_way=a.one_way))))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return 0


def _allow_active_arg(p, dest="set"):
    """``--allow-active``: ``--set pspm.allow_active=true`` (run a held control that cannot be
    passive at its servo rate instead of refusing it; reported NOT PASSIVE)."""
    p.add_argument("--allow-active", action="append_const", const="pspm.allow_active=true", dest=dest,
                   help="run a config whose held control cannot be passive at its servo rate (refused "
                   "otherwise: B < K T / 2 or B T >= 2 M); the run is reported NOT PASSIVE")


def _parser():
    p = argparse.ArgumentParser(prog="pspm", description="Passive set-position modulation: simulate, "
                                "reproduce the paper, benchmark.")
    from pspm._version import __version__

    p.add_argument("--version", action="version", version=f"pspm {__version__}")
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="list the shipped scenarios")
    r = sub.add_parser("run", help="simulate a scenario and write its run directory")
    r.add_argument("scenario", help="scenario name (see `pspm list`) or path to a TOML file")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--seed", type=int, default=None, help="seed of the network's randomness")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key with a TOML value, e.g. network.delay.max=1.5")
    r.add_argument("--method", default=None, metavar="M",
                   help="a coupling method of pspm.coupling.METHODS (default: pspm, or pd with pspm.enabled = false), "
                   "its own keys by --set, e.g. --method tdpa --set tdpa.kind=rkh on a haptic or wall scenario")
    _allow_active_arg(r)
    r.add_argument("--no-plot", action="store_true", help="do not write figure.png")
    c = sub.add_parser("compare", help="one scenario with several coupling methods on identical traces: "
                       "DIR/METHOD/, compare.csv, compare.md, compare.png")
    c.add_argument("scenario", help="scenario name (see `pspm list`) or path to a TOML file (teleoperation, or a "
                   "servo-rate wall: mode = 'wall', e.g. haptic-wall)")
    c.add_argument("--methods", default=None,
                   help="comma-separated coupling methods (those of pspm.coupling.METHODS, e.g. pspm,pd,tdpa; "
                   "default all; on a mode = 'wall' scenario pd,pspm,tdpa, tdpa as tdpa.kind = 'rkh')")
    c.add_argument("--out", required=True, help="output directory")
    c.add_argument("--seed", type=int, default=None, help="seed of the network's randomness (every method)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (a method's own key, e.g. tdpa.reflection=true, goes to it alone)")
    _allow_active_arg(c)
    c.add_argument("--repeat", type=int, default=3, help="timed runs of each method's core (best is reported)")
    c.add_argument("--no-plot", action="store_true", help="do not write compare.png")
    q = sub.add_parser("reproduce", help="run every Section III and IV scenario and write report.md")
    q.add_argument("--out", required=True, help="output directory")
    q.add_argument("--seed", type=int, default=None, help="seed for every scenario")
    sd = sub.add_parser("side", help="one side of a real networked teleoperator (a UDP servo loop)")
    sd.add_argument("role", choices=("master", "slave"))
    sd.add_argument("scenario", help="scenario name or TOML path (as in `pspm run`)")
    sd.add_argument("--bind", required=True, metavar="HOST:PORT", help="local UDP address")
    sd.add_argument("--peer", required=True, metavar="HOST:PORT", help="the peer's (or the relay's) address")
    sd.add_argument("--out", required=True, help="output directory of this side")
    sd.add_argument("--key-file", default=None,
                    help="pre-shared key, >= 64 hex digits, mode 0600 (`pspm keygen FILE`; else $PSPM_KEY)")
    sd.add_argument("--insecure", action="store_true",
                    help="no key (a public one): loopback only, energy credit capped")
    sd.add_argument("--device", default="sim", choices=("sim", "simhw", "openhaptics", "forcedimension"),
                    help="device backend: sim (simulated time), simhw (the simulated plant as hardware: its "
                    "physics follow the host clock, a stall is a long tick under the held force, cut by "
                    "device.watchdog), openhaptics, forcedimension")
    sd.add_argument("--seed", type=int, default=None)
    sd.add_argument("--duration", type=_duration_arg(), default=None, help="override the scenario's duration [s]")
    sd.add_argument("--progress", action="store_true", help="write OUT/progress.json twice a second")
    sd.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    _allow_active_arg(sd)
    _realtime_args(sd)
    _dashboard_args(sd)
    sd.add_argument("--dashboard-link", default=None, help=argparse.SUPPRESS)   # pspm teleop's own dashboard
    sd.add_argument("--realtime-cpu", type=_int_arg("--realtime-cpu"), default=None, metavar="N",
                    help="with --realtime: the CPU to pin the loop to (default: the last one allowed)")
    tp = sub.add_parser("teleop", help="slave, relay and master on loopback in real time")
    tp.add_argument("scenario")
    tp.add_argument("--out", default=None,
                    help="output directory (required; with --dashboard default: a new runs/SCENARIO-TIME)")
    tp.add_argument("--seed", type=int, default=None)
    tp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    _allow_active_arg(tp)
    tp.add_argument("--partition", action="append", default=[], type=_partition_arg(), metavar="T0:T1",
                    help="the relay drops everything between T0 and T1 [s] after the first datagram")
    tp.add_argument("--no-plot", action="store_true")
    tp.add_argument("--device", default="sim", choices=("sim", "simhw"),
                    help="the two sides' device backend (see pspm side --help)")
    _realtime_args(tp)
    _dashboard_args(tp)
    _relay_parser(sub)
    b = sub.add_parser("bench", help="real-time factor of the simulation core, costs of the transport")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--repeat", type=int, default=5, help="timed repetitions (best is reported)")
    b.add_argument("--no-flood", action="store_true", help="skip the flood benchmark (two 4 s side runs)")
    b.add_argument("--transport", action="store_true",
                   help="only the transport's figures (loopback round trip, crypto, the flood unless --no-flood), "
                   "with the date and the load average")
    b.add_argument("--lateness", action="store_true",
                   help="instead: a side's tick lateness (p50, p99, max) and deadline misses without and with "
                   "--realtime")
    b.add_argument("--dashboard", action="store_true",
                   help="instead: the servo loops' period p99 and deadline misses of pspm teleop runs without and "
                   "with the live dashboard open (in headless Chromium when installed), alternating")
    b.add_argument("--realtime", action="store_true", help="with --dashboard: the sides with --realtime")
    b.add_argument("--seconds", type=_duration_arg(), default=10.0,
                   help="seconds of each --lateness or --dashboard run")
    b.add_argument("--pairs", type=int, default=2, help="--lateness (--dashboard) runs without and with --realtime "
                   "(the dashboard), alternating")
    b.add_argument("--sweep", action="store_true",
                   help="instead: a sweep of --runs runs of `contact` with random network draws, on Dask")
    b.add_argument("--cold", action="store_true",
                   help="instead: the compile time of first runs (contact, pspm compare's methods, haptic-push, "
                   "a MuJoCo scene), each in a fresh process with an empty numba cache, wall and CPU seconds")
    b.add_argument("--only", default=None, metavar="T1,T2",
                   help="with --cold: only these targets (startup, contact, compare-after, compare-after-serial "
                   "(PSPM_COMPILE_PROCESSES=1), haptic-push, method-M, mj-wall)")
    b.add_argument("--runs", type=int, default=10000, help="runs of the --sweep bench")
    b.add_argument("--duration", type=_duration_arg(), default=20.0,
                   help="simulated seconds per run of the --sweep bench")
    b.add_argument("--workers", type=int, default=None, help="local Dask workers of the --sweep bench (default: "
                   "the cores)")
    sweep = sub.add_parser("sweep", help="robustness maps: a scenario over many conditions, on Dask "
                           "(`pspm sweep [run] SPEC --out DIR`; `pspm sweep plot DIR` draws them)")
    ssub = sweep.add_subparsers(dest="sweep_cmd", required=True, metavar="{run,plot}")
    sw = ssub.add_parser("run", help="run a sweep (`pspm sweep SPEC ...` is short for `pspm sweep run SPEC ...`)")
    sw.add_argument("spec", help="sweep SPEC: a TOML path or a shipped name (delay-gain, ve-wall)")
    sw.add_argument("--out", required=True, help="sweep directory (spec.json, rows/*.parquet)")
    sw.add_argument("--workers", type=int, default=None, help="local cluster processes (default: the cores)")
    sw.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    sw.add_argument("--resume", action="store_true", help="run only the runs DIR does not hold yet")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    _sweep_plot_parser(ssub)
    zw = sub.add_parser("zwidth", help="the Colgate-Brown Z-width of a servo-rate wall: a grid over wall.K x wall.B "
                        "per method, passive and stable, the displayed stiffness and damping; DIR/zwidth.csv, .json, .png")
    zw.add_argument("scenario", help="a mode = 'wall' scenario (name or TOML path), e.g. haptic-wall")
    zw.add_argument("--out", required=True, help="output directory")
    zw.add_argument("--methods", default="pd,pspm",
                    help="comma-separated: pd, pspm, pspm-trusted (master.friction_trusted = master.friction), rkh "
                    "(tdpa.kind = 'rkh'); default pd,pspm")
    zw.add_argument("--workers", type=_int_arg("--workers"), default=1,
                    help="1: in this process; > 1: a local Dask cluster of N processes (the sweep extra)")
    zw.add_argument("--K", default=None, metavar="LO:HI:N",
                    help="wall.K grid [N/m], log-spaced (default 0.25 to 4 x 2 b / T, 9 values)")
    zw.add_argument("--B", default=None, metavar="LO:HI:N",
                    help="wall.B grid [N s/m], linear, any sign (default -0.75 b to 0.75 b, 7 values; a negative lo as --B=-1.5:1.5:7)")
    zw.add_argument("--refine", type=_int_arg("--refine"), default=6,
                    help="bisection steps of the passive boundary at each B (default 6)")
    zw.add_argument("--excitation", default="standard", choices=("standard", "scenario"),
                    help="standard: push in, a 1-20 Hz chirp of the hand in contact, hold; scenario: the "
                    "scenario's own operator phases")
    zw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config key for every point, e.g. master.velocity=exact")
    zw.add_argument("--no-plot", action="store_true", help="do not write zwidth.png")
    zw.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    k = sub.add_parser("keygen", help="write a fresh random pre-shared key to a new file (mode 0600)")
    k.add_argument("file", help="the key file to create (never overwritten)")
    sub.add_parser("devices", help="the device backends and whether each can run here")
    trace = sub.add_parser("trace", help="`pspm trace stats FILE`: what a ping -D log or a t, rtt CSV holds")
    tsub = trace.add_subparsers(dest="trace_cmd", required=True, metavar="{stats}")
    tr = tsub.add_parser("stats", help="what a ping -D log or a t, rtt CSV holds (samples, delays, losses)")
    tr.add_argument("file", help="a `ping -D` output or a two-column CSV t, rtt [s]")
    tr.add_argument("--one-way", type=float, default=0.5, help="one-way delay as a fraction of the round trip (0.5)")
    ex = sub.add_parser("export", help="a run directory as one MCAP file (Foxglove opens it)")
    ex.add_argument("run_dir", help="a run directory of pspm run, pspm side or pspm teleop")
    ex.add_argument("--format", default="mcap", help="the file format (mcap)")
    ex.add_argument("--out", default=None, help="the file to write (default RUN_DIR/run.mcap)")
    return p


def _relay_parser(sub):
    p = sub.add_parser("relay", help="UDP relay applying a scenario's channel model (delay, loss, duplication)",
                       description="UDP relay applying a scenario's network model (delay, loss, duplication: the "
                       "simulator's channel code) to real datagrams in both directions.")
    p.add_argument("--config", required=True, metavar="SCENARIO",
                   help="scenario name (see `pspm list`) or path to a TOML file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a config key with a TOML value, e.g. network.loss=0.1")
    p.add_argument("--seed", type=int, default=None, help="seed of the relay's randomness")
    p.add_argument("--listen-master", required=True, type=_hostport_arg(True), metavar="HOST:PORT",
                   help="address the master sends to")
    p.add_argument("--listen-slave", required=True, type=_hostport_arg(True), metavar="HOST:PORT",
                   help="address the slave sends to")
    p.add_argument("--master", required=True, type=_hostport_arg(False), metavar="HOST:PORT",
                   help="master's address (slave -> master datagrams go there)")
    p.add_argument("--slave", required=True, type=_hostport_arg(False), metavar="HOST:PORT",
                   help="slave's address (master -> slave datagrams go there)")
    p.add_argument("--duration", type=_duration_arg(), default=None, metavar="S",
                   help="stop after S seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--partition", action="append", default=[], type=_partition_arg(), metavar="T0:T1",
                   help="drop every datagram arriving between T0 and T1 s after start (repeatable)")
    p.add_argument("--partition-from", choices=("start", "first"), default="start",
                   help="count the partition windows from the relay's start or its first datagram")
    p.add_argument("--stats", metavar="FILE", default=None, help="write the counts as JSON on exit")
    p.add_argument("--control", metavar="PATH", default=None,
                   help="a Unix datagram socket to bind for live changes of delay, loss and duplication (JSON "
                   "commands; put it in a directory only you can reach)")
    return p


def _sweep_plot_parser(ssub):
    p = ssub.add_parser("plot", help="draw a sweep directory's maps",
                        description="Heatmaps of a sweep's rows over two axes, one panel per method (the mean over "
                        "seeds and the other axes).")
    p.add_argument("dir", help="a sweep directory (pspm sweep ... --out DIR)")
    p.add_argument("--x", default=None, help="axis on x (default: the SPEC's [plot] x, or the first varied axis)")
    p.add_argument("--y", default=None, help="axis on y (default: the SPEC's [plot] y, or the second varied axis)")
    p.add_argument("--metric", action="append", default=[], metavar="NAME",
                   help="a kept metric (repeatable; default: stable, passivity margin, tracking RMS, settling "
                   "time)")
    p.add_argument("--method", action="append", default=[], metavar="M", help="only these methods (repeatable)")
    p.add_argument("--largest", default=None, metavar="AXIS",
                   help="instead: the largest AXIS value whose runs are all stable and passive (e.g. the stiffest VE wall)")
    p.add_argument("--out", default=None, help="figure directory (default: DIR/maps)")
    return p


#: exit code of a command whose output pipe was closed (``pspm list | head -1``): not an error
_PIPE_CLOSED = 0


def _argv(argv):
    """``pspm sweep SPEC ...`` is short for ``pspm sweep run SPEC ...``."""
    if argv[:1] == ["sweep"] and len(argv) > 1 and argv[1] not in ("run", "plot", "-h", "--help"):
        return ["sweep", "run", *argv[1:]]
    return argv


def _quiet_stdout():
    """After a broken pipe: stdout to /dev/null, so the interpreter's last flush does not fail too."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError):
        pass


def main(argv=None):
    from pspm.scenarios import ConfigError

    argv = _argv(sys.argv[1:] if argv is None else list(argv))
    try:
        a = _parser().parse_args(argv)
    except SystemExit as exc:        # argparse printed the usage and a one-line error (or the help)
        return exc.code if isinstance(exc.code, int) else 2
    cmd = "sweep-plot" if a.cmd == "sweep" and a.sweep_cmd == "plot" else a.cmd
    cmds = {"list": _cmd_list, "run": _cmd_run, "compare": _cmd_compare, "reproduce": _cmd_reproduce,
            "bench": _cmd_bench, "side": _cmd_side, "relay": _cmd_relay, "teleop": _cmd_teleop, "keygen": _cmd_keygen,
            "sweep": _cmd_sweep, "sweep-plot": _cmd_sweep_plot, "zwidth": _cmd_zwidth, "export": _cmd_export, "devices": _cmd_devices,
            "trace": _cmd_trace}
    try:
        code = cmds[cmd](a)
        sys.stdout.flush()          # a closed pipe shows here, not in the interpreter's exit
        return code
    except ConfigError as exc:
        print(f"pspm: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:       # an optional part (extra) or its native library is missing
        from pspm.extras import MissingExtra

        if not isinstance(exc, MissingExtra):
            raise
        print(f"pspm: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:      # e.g. `pspm list | head -1`: before OSError, of which it is one
        _quiet_stdout()
        return _PIPE_CLOSED
    except OSError as exc:
        print(f"pspm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pspm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
