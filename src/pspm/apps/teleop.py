"""``pspm teleop``: slave, relay and master as three processes on loopback, in real time.

The pair's outputs are those of ``pspm.runtime.teleop`` (merged ``Result``, summary.json,
packets.csv, figure.png); this module launches the three processes (``pspm side``, ``pspm
relay``), the live dashboard (or the live Foxglove bridge, ``pspm.interop.foxglove_live``) when
asked for, and stops them cleanly on SIGINT/SIGTERM.
"""
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from pspm.dashboard.launch import check_mouse
from pspm.runtime.teleop import free_ports, merge, network_figures
from pspm.sim.output import packets_table, write_csv, write_json


def _progress_line(out, t_total):
    parts = []
    for name in ("master", "slave"):
        p = Path(out) / name / "progress.json"
        try:
            r = json.loads(p.read_text())
        except (OSError, ValueError):
            parts.append(f"{name}: waiting")
            continue
        frac = r["accepted"] / max(1, r["arrived"])
        parts.append(f"{name}: {r['elapsed']:5.1f}/{t_total:g} s, sent {r['sent']}, arrived {r['arrived']}, "
                     f"accepted {100 * frac:4.1f} %, E {r['E']:.4f} J")
    return " | ".join(parts)


def teleop(scenario, out, *, overrides=(), seed=None, partitions=(), plot=True, quiet=False,
           python=sys.executable, device="sim", realtime=False, realtime_priority=None, dashboard=None,
           foxglove=None):
    """Run master, relay and slave; returns (merged Result, pair summary dict).

    ``device``: the sides' backend (``sim``, ``simhw``); ``realtime``: both sides with
    ``--realtime`` (and ``--realtime-priority``), the slave pinned to the last CPU this process
    may use and the master to the one before (the same one on a single CPU).  ``dashboard``:
    None, or {"host", "port", "open"}: the live dashboard in a process of its own (its URL
    printed), the sides waiting for its Start, the relay taking its live channel changes.
    ``foxglove``: None, or {"port", "host"}: instead, the live Foxglove bridge (``pspm.interop.foxglove_live``)."""
    from pspm.scenarios import ConfigError, resolve

    cfg = resolve(scenario, overrides, seed=seed)            # bad input fails here, before any process
    try:
        check_mouse(cfg, role="master", dashboard=dashboard is not None, device=device)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    with contextlib.ExitStack() as stack:
        dash = None
        if foxglove is not None:
            from pspm.interop.foxglove_live import FoxgloveLive

            if cfg["operator"]["mode"] == "mouse":
                raise ConfigError("operator.mode: 'mouse' needs --dashboard (Foxglove has no pointer for the hand)")
            dash = stack.enter_context(FoxgloveLive(roles=("master", "slave"), port=foxglove.get("port"),
                                                    host=foxglove.get("host"), python=python))
            print(f"foxglove: {dash.url} (open it in Foxglove: Open connection, Foxglove WebSocket)", flush=True)
        elif dashboard is not None:
            from pspm.dashboard import require
            from pspm.dashboard.launch import Dashboard

            require()
            dash = stack.enter_context(Dashboard(scenario=scenario, overrides=overrides, seed=seed,
                                                 roles=("master", "slave"), host=dashboard.get("host"),
                                                 port=dashboard.get("port"), relay=True, python=python))
            print(f"dashboard: {dash.url} (press Start on the page; Ctrl-C to quit)", flush=True)
            if dashboard.get("open"):
                import webbrowser

                webbrowser.open(dash.url)
        res, pair = _teleop(cfg, scenario, out, overrides, seed, partitions, plot, quiet, python, device, realtime,
                            realtime_priority, dash)
        if dash is not None:
            dash.notify({"message": f"run over: the run directory is {out}; the command has exited"})
            time.sleep(0.5)                       # the page gets it before the server ends
        return res, pair


def _teleop(cfg, scenario, out, overrides, seed, partitions, plot, quiet, python, device, realtime, realtime_priority,
            dash):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    p_master, p_slave, r_master, r_slave = free_ports(4)
    relay_env = {k: v for k, v in os.environ.items() if k != "PSPM_KEY"}
    relay_env["PYTHONUNBUFFERED"] = "1"
    env = dict(relay_env, PSPM_KEY=os.urandom(32).hex())
    sets = [a for o in overrides for a in ("--set", o)]
    if seed is not None:
        sets += ["--seed", str(seed)]
    loop = "127.0.0.1"
    rt = {"master": [], "slave": []}
    if realtime:
        from pspm.runtime.realtime import allowed_cpus

        cpus = allowed_cpus()
        prio = [] if realtime_priority is None else ["--realtime-priority", str(realtime_priority)]
        for role, k in (("slave", -1), ("master", -2)):
            cpu = ["--realtime-cpu", str(cpus[k] if len(cpus) >= -k else cpus[-1])] if cpus else []
            rt[role] = ["--realtime", *prio, *cpu]
    side = lambda role, bind, peer: [python, "-m", "pspm", "side", role, str(scenario), "--bind", f"{loop}:{bind}",
                                     "--peer", f"{loop}:{peer}", "--out", str(out / role), "--progress",
                                     "--device", device, *rt[role], *sets,
                                     *(["--dashboard-link", dash.dir] if dash is not None else [])]
    relay = [python, "-m", "pspm", "relay", "--config", str(scenario), *sets,
             "--listen-master", f"{loop}:{r_master}", "--listen-slave", f"{loop}:{r_slave}",
             "--master", f"{loop}:{p_master}", "--slave", f"{loop}:{p_slave}", "--stats", str(out / "relay.json")]
    if dash is not None and dash.relay_path is not None:
        relay += ["--control", dash.relay_path]
    for t0, t1 in partitions:      # counted from the first datagram: the sides start later
        relay += ["--partition", f"{t0}:{t1}", "--partition-from", "first"]
    for role in ("master", "slave"):
        (out / role / "progress.json").unlink(missing_ok=True)
    procs = {}
    # SIGINT/SIGTERM to teleop: stop the children cleanly (they flush their logs) and merge what
    # they wrote, instead of dying and leaving them orphaned (the relay would run forever)
    stopped = []
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda signum, frame: stopped.append(signum))
    try:
        # each child in its own process group: a Ctrl-C at the terminal reaches teleop alone,
        # which then stops every child with exactly one SIGTERM (a second signal would find a
        # side past its handlers, shutting down, and kill it)
        procs["relay"] = subprocess.Popen(relay, env=relay_env, process_group=0)
        procs["slave"] = subprocess.Popen(side("slave", p_slave, r_slave), env=env, process_group=0)
        procs["master"] = subprocess.Popen(side("master", p_master, r_master), env=env, process_group=0)
        # with the dashboard the run waits for its Start: no deadline then
        deadline = time.monotonic() + cfg["duration"] + 60.0 if dash is None else math.inf
        while any(procs[r].poll() is None for r in ("master", "slave")) and not stopped:
            if time.monotonic() > deadline:
                raise RuntimeError("teleop: the sides did not finish in time")
            if not quiet:
                print("\r" + _progress_line(out, cfg["duration"]), end="", flush=True)
            time.sleep(1.0)
        if not quiet:
            print("\r" + _progress_line(out, cfg["duration"]))
    finally:
        for r in ("master", "slave", "relay"):
            p = procs.get(r)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for sig, h in old.items():
            signal.signal(sig, h)
    codes = {r: p.returncode for r, p in procs.items()}
    bad = {r: c for r, c in codes.items() if r != "relay" and c != 0}
    if bad and stopped:                  # interrupted before the sides could start their loops
        raise KeyboardInterrupt
    if bad:
        raise RuntimeError(f"teleop: side process failed: {bad}")
    res, summaries = merge(out, cfg)
    from pspm.analysis import compute_metrics

    metrics = compute_metrics(res)
    relay_stats = json.loads((out / "relay.json").read_text()) if (out / "relay.json").exists() else None
    _, packets = network_figures(out, summaries)
    if packets is not None:         # the run contract's packets.csv, on the host clock
        write_csv(out / "packets.csv", *packets_table(packets))
    pair = {"scenario": cfg["name"], "layout": "per-side", "config": cfg, "metrics": metrics,
            "sides": {"master": summaries[0]["metrics"], "slave": summaries[1]["metrics"]}, "relay": relay_stats}
    write_json(out / "summary.json", pair)
    if plot:
        from pspm.plotting import plot_run

        plot_run(res, out / "figure.png", title=f"{cfg['name']}: master and slave processes over UDP, in real time")
    return res, pair
