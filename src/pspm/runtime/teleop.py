"""``pspm teleop``: slave, relay and master as three processes on loopback, in real time.

A fresh random key (passed to the two sides in ``PSPM_KEY``, never written to disk, never given
to the relay, which forwards sealed datagrams it cannot read), free
loopback ports, the scenario's operator script as the human on the simulated master; a progress
line while it runs; then the two per-side run directories ``DIR/master``, ``DIR/slave``, the
relay's statistics, ``DIR/summary.json`` for the pair (its loss figures counted on distinct
sequence numbers from the sides' packet logs, the relay's own drop count beside them),
``DIR/packets.csv`` (the run contract's: a row per packet a side sent, with its authenticated
arrivals) and one ``DIR/figure.png``.
"""
import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from pspm.runtime.packetlog import RECEIVED_FILE, SENT_FILE, pair_packets, read_received, read_sent
from pspm.sim.output import PACKET_COLS, SERVO_AXES, packets_table, read_csv, write_csv, write_json
from pspm.sim.run import Result


def free_ports(n, host="127.0.0.1"):
    """n distinct free UDP ports on host (bound, read, released)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _load_side(d):
    summ = json.loads((d / "summary.json").read_text())
    return summ, read_csv(d / "servo.csv"), read_csv(d / "events.csv")


def merge(out, cfg):
    """A two-sided ``Result`` from the per-side directories: the master's time base (from 0),
    the slave's servo columns interpolated onto it (for the figure and the pair's summary)."""
    out = Path(out)
    n = cfg["dof"]
    sides = [_load_side(out / name) for name in ("master", "slave")]
    t_m = sides[0][1]["t"]
    t0 = t_m[0]
    t = t_m - t0
    servo = {c: np.zeros((2, len(t), n)) for c in SERVO_AXES}
    servo.update(E=np.zeros((2, len(t))), ke=np.zeros((2, len(t))))
    if all(f"W{s + 1}" in sv for s, (_, sv, _) in enumerate(sides)):     # simulated devices: exact port work
        servo["W"] = np.zeros((2, len(t)))
    events = []
    for s, (_, sv, ev) in enumerate(sides):
        ts = sv["t"] - t0
        for c in SERVO_AXES:
            for j in range(n):
                col = f"{c}{s + 1}" if n == 1 else f"{c}{s + 1}_{j}"
                servo[c][s, :, j] = np.interp(t, ts, sv[col])
        servo["E"][s] = np.interp(t, ts, sv[f"E{s + 1}"])
        servo["ke"][s] = np.interp(t, ts, sv[f"ke{s + 1}"])
        if "W" in servo:
            servo["W"][s] = np.interp(t, ts, sv[f"W{s + 1}"] - sv[f"W{s + 1}"][0])
        e = {c: ev[c] for c in ("k", "E_prev", "dEy", "Dmin_prev", "dP", "E", "dEx", "dEd", "Dmin_range",
                                "Dmin_samples", "D")}
        e["t"] = ev["t"] - t0
        for c in ("x", "y", "ybar_prev", "ybar"):
            e[c] = np.stack([ev[c] if n == 1 else ev[f"{c}_{j}"] for j in range(n)], axis=1) if len(ev["t"]) \
                else np.zeros((0, n))
        events.append(e)
    net, packets = network_figures(out, [s[0] for s in sides])
    if packets is not None:
        packets = dict(packets, t_send=packets["t_send"] - t0, t_arrival=packets["t_arrival"] - t0)
    return Result(config=cfg, t=t, servo=servo, events=events, network=net, saturated_ticks=[0, 0],
                  sent_dE=np.zeros((2, 0)), packets=packets), [s[0] for s in sides]


def network_figures(out, summaries):
    """Per direction ``"1->2"``, ``"2->1"``: the loss figures of the pair from the two sides' packet
    logs (``packetlog.pair_packets``: distinct sequence numbers), the receiver's judgement
    (accepted, stale, rejected datagrams by reason) and, under ``relay``, the relay's own counts
    (``dropped``: data datagrams none of whose copies it queued).  Also the rows of packets.csv
    (host clock), or None for side directories without packet logs (then ``lost`` is the
    receiver's count of datagrams opened subtracted from the packets sent)."""
    out = Path(out)
    names = ("master", "slave")
    logs = all((out / n / f).exists() for n in names for f in (SENT_FILE, RECEIVED_FILE))
    relay = None
    if (out / "relay.json").exists():
        relay = json.loads((out / "relay.json").read_text()).get("stats")
    net, blocks = {}, []
    for d, (snd, rcv) in (("1->2", (0, 1)), ("2->1", (1, 0))):
        ms, mr = summaries[snd]["metrics"], summaries[rcv]["metrics"]
        rec = mr["receiver"]
        acc = rec.get("accepted", 0)
        if logs:
            rows, fig = pair_packets(read_sent(out / names[snd] / SENT_FILE), read_received(out / names[rcv] /
                                                                                            RECEIVED_FILE))
            blocks.append(dict(rows, side=np.full(len(rows["seq"]), snd + 1)))
        else:
            ok = mr["decode"].get("ok", 0)
            fig = dict(sent=ms["packets_sent"], unsent=ms.get("packets_unsent", 0), delivered=ok,
                       lost=max(0, ms["packets_sent"] - ok), copies=None, duplicates=None, foreign=None)
        net[d] = dict(sent=fig["sent"], arrived=fig["delivered"], accepted=acc, stale=rec.get("stale", 0),
                      duplicates=fig["duplicates"], lost=fig["lost"], lost_fraction=fig["lost"] / max(1, fig["sent"]),
                      copies=fig["copies"], unsent=fig["unsent"], foreign=fig["foreign"],
                      accepted_fraction=acc / max(1, fig["sent"]),
                      mean_accepted_interval=mr.get("mean_accepted_interval"),
                      rejected={k: v for k, v in mr["decode"].items() if k not in ("ok", "handshake")})
        if relay is not None and d in relay:
            r = relay[d]
            net[d]["relay"] = dict(data=r.get("data"), dropped=r.get("data_dropped"), lost_copies=r["lost"],
                                   duplicated=r["duplicated"], partitioned=r["partitioned"], overflow=r["overflow"],
                                   errors=r["errors"])
    packets = None
    if blocks:
        packets = {c: np.concatenate([b[c] for b in blocks]) for c in PACKET_COLS}
    return net, packets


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
    ``foxglove``: None, or {"port"}: instead, the live Foxglove bridge (``pspm.interop.foxglove_live``)."""
    from pspm.dashboard.launch import check_mouse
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
                                                    python=python))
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
