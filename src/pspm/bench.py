"""``pspm bench``: speed of the simulation core (no file output) and the cold start.

The real-time factor is simulated seconds per wall second of ``engine.run_loop`` with logging
off, best of ``repeat`` runs after a warm-up (this machine stalls at random, so the best run is
the honest figure of the code).  The cold start is a fresh interpreter's time from start to the
end of its first core run: imports, numba cache load (a compile where there is no cache) and
the run.  The UDP figure is the loopback round trip of one datagram each way through the
runtime's wire format 3 (seal, sendto, recvfrom, replay window, open); ``crypto`` the cost of
sealing and opening one data datagram and of one whole handshake, in-process; ``flood`` a side's
servo period p99 without and under a bounded loopback flood (two ~4 s side runs).
``lateness_bench`` (``pspm bench --lateness``): a side's tick lateness (p50, p99, max) and
deadline misses without and with ``--realtime`` (SCHED_FIFO, mlockall, one CPU).
``c_loop``: a plain C loop of ``contact``'s model (``pspm.bench_c``, compiled with ``cc -O2``
when a compiler is there) over the same simulated time, and its time over pspm's (``ratio``).

``compare``: the compiled loop of every coupling method of ``pspm compare`` on ``contact`` run for
140 s (its 50 s script, then released), best of ``repeat`` each, and their sum (the goal: under 2 s
of core time for the five).

``bench_sweep`` (``pspm bench --sweep``): a sweep of ``contact`` runs with random network draws
(delay, loss, duplication) on a local Dask cluster, timed end to end, with the parallel
efficiency against the same runs timed one after the other in this process.
"""
import os
import socket
import shutil
import subprocess
import sys
import tempfile
import time

from pspm.scenarios import resolve
from pspm.sim import engine, run


# -- the transport's costs (wire format 3, ``pspm.runtime.wire``) --------------------------------
def crypto_costs(n=5000, n_handshakes=200, dof=1):
    """Cost of the cryptography alone, in this process (no socket).

    Returns
    -------
    dict
        ``seal_us``, ``open_us``: one data datagram sealed / opened and checked [us] (mean of
        ``n``); ``handshake_us``: a whole handshake, both ends (hello written and read, reply
        written and read, the session keys derived) [us] (mean of ``n_handshakes``);
        ``hello_replay_us``: a replayed hello read and refused by the responder [us].
    """
    from pspm.runtime.session import Transport

    key, cfg_pro = os.urandom(32), b"bench"
    x = tuple(0.01 * (i + 1) for i in range(dof))
    t0 = time.perf_counter()
    pairs = []
    for _ in range(n_handshakes):
        a = Transport(key, initiator=True, prologue=cfg_pro, dof=dof)
        b = Transport(key, initiator=False, prologue=cfg_pro, dof=dof)
        hello = a.poll(0.0)[0]
        reply = b.receive(hello, 0.0)[2]
        a.receive(reply, 0.0)
        pairs.append((a, b, hello))
    handshake = (time.perf_counter() - t0) / n_handshakes * 1e6
    a, b, hello = pairs[-1]
    t0 = time.perf_counter()
    for i in range(n_handshakes):
        # 1 ms apart: a replay is refused on its stamp before the hello rate, and all within
        # session.FORGET of the hello taken (a second apart, the responder forgot the stamp after
        # 30 s, as for a restarted peer, took the replay again and voided the pending session)
        why = b.receive(hello, 1.0 + 1e-3 * i)[0]
    hello_replay = (time.perf_counter() - t0) / n_handshakes * 1e6
    if why != "hello_replay":
        raise RuntimeError(f"crypto bench: a replayed hello was not refused as such ({why})")
    datagrams = []
    t0 = time.perf_counter()
    for i in range(n):
        datagrams.append(a.seal(float(i), x, 1e-6))
    seal = (time.perf_counter() - t0) / n * 1e6
    t0 = time.perf_counter()
    for d in datagrams:
        reason = b.receive(d, 0.0)[0]
    open_ = (time.perf_counter() - t0) / n * 1e6
    if reason != "ok":
        raise RuntimeError(f"crypto bench: data rejected ({reason})")
    return {"seal_us": seal, "open_us": open_, "handshake_us": handshake, "hello_replay_us": hello_replay,
            "n": n, "n_handshakes": n_handshakes}


def loopback_roundtrip(n=2000, dof=1):
    """Round trip of a packet on 127.0.0.1 through wire format 3: seal, sendto, recvfrom, replay
    window, open and check, seal the reply, send it back, receive and open it.

    Returns
    -------
    dict
        ``roundtrip_us_p50``, ``roundtrip_us_p99`` [us] over ``n`` round trips (after a short
        untimed warm-up), and ``n``.
    """
    import numpy as np

    from pspm.runtime.session import Transport
    from pspm.runtime.wire import data_size

    key, pro = os.urandom(32), b"bench"
    a = Transport(key, initiator=True, prologue=pro, dof=dof)
    b = Transport(key, initiator=False, prologue=pro, dof=dof)
    a.receive(b.receive(a.poll(0.0)[0], 0.0)[2], 0.0)      # the handshake; a's first packet confirms it
    x = tuple(0.01 * (i + 1) for i in range(dof))
    size = data_size(dof)
    us = np.empty(n)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sa, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sb:
        sa.bind(("127.0.0.1", 0))
        sb.bind(("127.0.0.1", 0))
        sa.settimeout(2.0)             # loopback does not lose one datagram in flight; never hang
        sb.settimeout(2.0)
        a_addr, b_addr = sa.getsockname(), sb.getsockname()
        warm = min(50, n)
        for i in range(-warm, n):
            t0 = time.perf_counter_ns()
            sa.sendto(a.seal(time.monotonic(), x, 1e-6), b_addr)
            got, _ = sb.recvfrom(size + 1)
            why, pkt, _ = b.receive(got, 0.0)
            if pkt is None:
                raise RuntimeError(f"loopback round trip: forward packet rejected ({why})")
            sb.sendto(b.seal(pkt.t_send, pkt.x, pkt.dE), a_addr)
            got, _ = sa.recvfrom(size + 1)
            why, back, _ = a.receive(got, 0.0)
            if back is None:
                raise RuntimeError(f"loopback round trip: reply rejected ({why})")
            if i >= 0:
                us[i] = (time.perf_counter_ns() - t0) / 1e3
    return {"roundtrip_us_p50": float(np.percentile(us, 50)) if n else float("nan"),
            "roundtrip_us_p99": float(np.percentile(us, 99)) if n else float("nan"), "n": int(n)}


BENCH_SCENARIOS = ("contact", "haptic-push")

_COLD = """
import time
t0 = time.perf_counter()
from pspm.scenarios import resolve
from pspm.sim import engine, run
args, _ = run.prepare(resolve({name!r}))
engine.run_loop(*args, False)
print(time.perf_counter() - t0)
"""


def cold_start(name):
    """Seconds from a fresh interpreter's start to the end of its first core run of ``name``."""
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _COLD.format(name=name)], capture_output=True, text=True, check=True)
    inner = float(out.stdout.strip().splitlines()[-1])
    return inner, time.perf_counter() - t0


#: ``pspm bench --cold``'s targets: name -> (the ``pspm`` command, the target whose cache it
#: starts from (None: an empty one), what it needs).  ``startup`` compiles nothing (the CLI's own
#: start-up, for scale); ``compare-after`` is the first ``pspm compare contact`` after a first
#: ``pspm run contact`` (its cache; its methods' compiles in parallel processes, ``sim.precompile``),
#: ``compare-after-serial`` the same one after the other (``PSPM_COMPILE_PROCESSES=1``), the others
#: each start from an empty cache.  The environment a target sets: ``COLD_ENV``.
COLD_TARGETS = {
    "startup": (["list"], None, None),
    "contact": (["run", "contact", "--no-plot"], None, None),
    "compare-after": (["compare", "contact", "--no-plot", "--repeat", "1"], "contact", None),
    "compare-after-serial": (["compare", "contact", "--no-plot", "--repeat", "1"], "contact", None),
    "haptic-push": (["run", "haptic-push", "--no-plot"], None, None),
    **{f"method-{m}": (["compare", "contact", "--methods", m, "--no-plot", "--repeat", "1"], None, None)
       for m in ("pspm", "pd", "tdpa", "wave", "tank")},
    "mj-wall": (["run", "mj-wall", "--no-plot"], None, "mujoco"),
}


#: the environment variables a target of ``COLD_TARGETS`` runs with
COLD_ENV = {"compare-after-serial": {"PSPM_COMPILE_PROCESSES": "1"}}


def _children_cpu():
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def cold_run(argv, cache_dir, out, env=None):
    """Wall and CPU seconds (user + system, its children's included) of ``pspm ARGV --out OUT`` in
    a fresh interpreter with ``NUMBA_CACHE_DIR=cache_dir`` (and ``env``), and the compile notice
    it printed to stderr (None: none)."""
    from pspm.sim.jitcache import WORDS

    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), **(env or {}))
    cmd = [sys.executable, "-m", "pspm", *argv] + ([] if argv == ["list"] else ["--out", str(out)])
    c0, t0 = _children_cpu(), time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({p.returncode}): {p.stderr.strip()[-400:]}")
    said = [ln for ln in p.stderr.splitlines() if ln.startswith(WORDS)]
    return {"wall_seconds": wall, "cpu_seconds": cpu, "notice": said[0] if said else None,
            "command": "pspm " + " ".join(argv)}


def cold_bench(only=None, progress=None):
    """``pspm bench --cold``: the first run of each target of ``COLD_TARGETS`` (``only``: those
    names) in a fresh process, each with an empty numba cache directory (``compare-after``: the
    ``contact`` run's), its wall and CPU seconds; with the date, the load average before and
    after and the CPUs.  ``progress(name)``: called before each target."""
    import datetime
    import importlib.util

    names = list(COLD_TARGETS) if not only else list(only)
    bad = [n for n in names if n not in COLD_TARGETS]
    if bad:
        raise ValueError(f"--only: unknown target(s) {', '.join(bad)}; known: {', '.join(COLD_TARGETS)}")
    res = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "cpus": os.cpu_count(), "load_before": list(os.getloadavg()), "targets": {}}
    with tempfile.TemporaryDirectory(prefix="pspm-cold-") as tmp:
        caches = {}
        for name in names:
            argv, base, needs = COLD_TARGETS[name]
            if needs and importlib.util.find_spec(needs) is None:
                res["targets"][name] = {"skipped": f"needs the {needs!r} extra", "command": "pspm " + " ".join(argv)}
                continue
            if progress:
                progress(name)
            cache = os.path.join(tmp, f"cache-{name}")
            if base is not None:
                if base not in caches:                 # its starting cache, not timed
                    caches[base] = os.path.join(tmp, f"cache-{base}")
                    cold_run(COLD_TARGETS[base][0], caches[base], os.path.join(tmp, f"out-{base}"))
                cache = os.path.join(tmp, f"cache-{name}")       # a copy: each target starts from the same
                shutil.copytree(caches[base], cache)
            r = cold_run(argv, cache, os.path.join(tmp, f"out-{name}"), COLD_ENV.get(name))
            r["cache"] = "empty" if base is None else f"{base}'s"
            res["targets"][name] = r
            caches.setdefault(name, cache)
    res["load_after"] = list(os.getloadavg())
    return res


def bench_compare(scenario="contact", repeat=5, duration=140.0):
    """{"scenario", "simulated_seconds", "methods": {m: core seconds}, "core_seconds": their sum}:
    the compiled loop of each method of ``pspm compare`` without logs, best of ``repeat``, on
    ``scenario`` run for ``duration`` [s] (None: its own; 140 s, the issue's goal, runs
    ``contact``'s 50 s script on in its final release)."""
    from pspm.comparison import DEFAULT_METHODS, core_time, resolve_methods

    cfgs = resolve_methods(scenario, DEFAULT_METHODS, () if duration is None else (("duration", duration),))
    per = {m: core_time(cfgs[m], m, repeat) for m in DEFAULT_METHODS}
    return {"scenario": scenario, "simulated_seconds": cfgs["pspm"]["duration"], "methods": per,
            "core_seconds": sum(per.values())}


def bench(repeat=5, names=BENCH_SCENARIOS, udp=True, flood=True, compare=True, sim=True):
    """{name: {realtime_factor, core_seconds, cold_start_seconds, simulated_seconds}} and, with
    ``compare``, ``compare`` (``bench_compare``); with ``udp``, ``udp_loopback``: the round trip
    of a packet through seal, socket, replay window and open on loopback (p50, p99 [us]) and
    ``crypto`` (``crypto_costs``); with ``flood``, ``flood`` (``flood_bench``).  ``sim=False``
    (``pspm bench --transport``): the transport's figures only, with ``host`` (the date, the
    CPUs and the load average before and after)."""
    if not sim:
        load0 = os.getloadavg()
        res = {}
        if udp:
            res["udp_loopback"] = loopback_roundtrip(n=2000)
            res["crypto"] = crypto_costs()
        if flood:
            res["flood"] = flood_bench()
        res["host"] = {"date": time.strftime("%Y-%m-%d"), "cpus": os.cpu_count(), "load_before": list(load0),
                       "load_after": list(os.getloadavg())}
        return res
    res = {}
    for name in names:
        cfg = resolve(name)
        args, _ = run.prepare(cfg)
        engine.run_loop(*args, False)            # warm-up (compile or cache load)
        best = float("inf")
        for _ in range(max(1, repeat)):
            t0 = time.perf_counter()
            engine.run_loop(*args, False)
            best = min(best, time.perf_counter() - t0)
        inner, whole = cold_start(name)
        res[name] = dict(simulated_seconds=cfg["duration"], core_seconds=best,
                         realtime_factor=cfg["duration"] / best, cold_start_seconds=inner,
                         cold_start_process_seconds=whole)
    if "contact" in res:
        res["c_loop"] = c_loop_ratio(res["contact"], repeat)
    mj = mujoco_bench(repeat)
    if mj is not None:
        res["mj-box"] = mj
    if compare:
        res["compare"] = bench_compare(repeat=repeat)
    if udp:
        res["udp_loopback"] = loopback_roundtrip(n=2000)
        res["crypto"] = crypto_costs()
    if flood:
        res["flood"] = flood_bench()
    return res


def c_loop_ratio(contact, repeat=5):
    """The plain C loop of ``contact``'s model (``pspm.bench_c``) over the same simulated time,
    and ``ratio``: its core time over pspm's (>= 1: pspm's compiled loop is as fast as C)."""
    from pspm.bench_c import c_loop

    r = c_loop(contact["simulated_seconds"], repeat)
    if "core_seconds" in r:
        r["ratio"] = r["core_seconds"] / contact["core_seconds"]
    return r


#: the MuJoCo VE's bench: mj-box with every VE update T_k = 20 ms (issue 14's goal: >= 100x real time)
MUJOCO_BENCH = ("mj-box", 0.020)

_COLD_MJ = """
import time
t0 = time.perf_counter()
from pspm.scenarios import resolve
from pspm.sim import simulate
simulate(resolve({name!r}, [("ve.T_min", {T!r}), ("ve.T_max", {T!r})]))
print(time.perf_counter() - t0)
"""


def mujoco_bench(repeat=5):
    """Real-time factor of ``mj-box`` at 20 ms VE updates (the whole MuJoCo driver: the device's
    compiled chunks, MuJoCo's substeps and the audit, with its logs), best of ``repeat`` after a
    warm-up, and its cold start; None without the ``mujoco`` extra."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return None
    from pspm.sim import simulate

    name, T = MUJOCO_BENCH
    cfg = resolve(name, [("ve.T_min", T), ("ve.T_max", T)])
    simulate(cfg)
    best = float("inf")
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        simulate(cfg)
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _COLD_MJ.format(name=name, T=T)], capture_output=True, text=True,
                         check=True)
    return dict(simulated_seconds=cfg["duration"], core_seconds=best, realtime_factor=cfg["duration"] / best,
                cold_start_seconds=float(out.stdout.strip().splitlines()[-1]),
                cold_start_process_seconds=time.perf_counter() - t0, ve_T=T)


def _peer_socket(port):
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    return s


def flood_run(seconds=4.0, rate=0.0, scenario="teleop-demo", workdir=None, realtime=False, kind="mixed",
              decoy=False, pin=False):
    """One ``pspm side slave`` process for ``seconds`` with this process as its master (a key
    holder: the handshake, then a packet every period), and, with ``rate`` > 0, a flood from the
    master's own address at ``rate`` datagrams per second: ``kind`` "mixed", a third each of
    forgeries in the live session (fresh sequence numbers, random ciphertext: each would cost a
    decryption), replays of one genuine datagram and random bytes; "forged", forgeries only, half
    of them aimed at the next sequence numbers of the genuine stream (as an injector that sees
    the traffic would), half far ahead.  ``decoy``: the same flood made and sent, but to a socket
    of this process that never reads it, not to the side (the host bears the flooder and the
    kernel's work; the side reads nothing of it): the control that tells the side's own cost of
    a flood from the host's.  ``realtime``: the side runs with ``--realtime``.  ``pin``: the side
    runs on CPU 0 and this process (the master and the flooder) on CPU 1, as a flood from another
    host would leave the side's core to it (Linux; needs two CPUs).  Returns
    the side's servo period and tick lateness percentiles, deadline misses, receive counts and
    what ``--realtime`` was granted."""
    import json
    import os
    import tempfile
    import time
    from pathlib import Path

    import numpy as np

    from pspm.runtime import wire
    from pspm.runtime.session import Transport
    from pspm.runtime.teleop import free_ports

    cfg = resolve(scenario)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        key_file = Path(tmp) / "key"
        wire.keygen(str(key_file))
        key = wire.load_key(str(key_file), {})
        port, peer_port = free_ports(2)
        out = Path(tmp) / "slave"
        cmd = [sys.executable, "-m", "pspm", "side", "slave", scenario, "--bind", f"127.0.0.1:{port}", "--peer",
               f"127.0.0.1:{peer_port}", "--out", str(out), "--key-file", str(key_file), "--duration", str(seconds)]
        if realtime:
            cmd.append("--realtime")
        env = {k: v for k, v in os.environ.items() if k != "PSPM_KEY"}
        sock = _peer_socket(peer_port)
        sink = _peer_socket(0) if decoy else None        # the decoy's flood goes there, unread
        flood_to = sink.getsockname() if decoy else ("127.0.0.1", port)
        own = os.sched_getaffinity(0) if pin else None
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                preexec_fn=(lambda: os.sched_setaffinity(0, {0})) if pin else None)
        if pin:
            os.sched_setaffinity(0, {1})
        t = Transport(key, initiator=True, prologue=wire.prologue(cfg), dof=cfg["dof"])
        to = ("127.0.0.1", port)
        sent_flood, sent_genuine, genuine, hdr = 0, 0, None, None
        size = wire.data_size(cfg["dof"])
        x = tuple([float(np.atleast_1d(cfg["master"]["x0"])[0])] * cfg["dof"])
        period = cfg["network"]["period"]
        chunk = int(round(rate * period))
        try:
            deadline = time.monotonic() + seconds + 60.0
            next_t = time.monotonic()
            while proc.poll() is None and time.monotonic() < deadline:
                now = time.monotonic()
                for d in t.poll(now):
                    try:
                        sock.sendto(d, to)
                    except OSError:
                        pass
                while True:
                    try:
                        data = sock.recv(4096)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        continue
                    reply = t.receive(data, now)[2]
                    if reply is not None:
                        sock.sendto(reply, to)
                if t.session is not None:
                    d = t.seal(now, x, 0.0)
                    sent_genuine += 1
                    try:
                        sock.sendto(d, to)
                    except OSError:
                        pass
                    if genuine is None:
                        genuine, hdr = d, wire.header(wire.DATA, cfg["dof"], t.session)
                    for _ in range(chunk if genuine is not None else 0):
                        which = sent_flood % 3 if kind == "mixed" else 0
                        if kind == "forged" and sent_flood % 2:
                            nxt = t.live.next_seq + sent_flood % 8
                            f = hdr + int(nxt).to_bytes(8, "little") + rng.bytes(size - 24)
                        elif which == 0:
                            f = hdr + int(10 ** 7 + sent_flood).to_bytes(8, "little") + rng.bytes(size - 24)
                        elif which == 1:
                            f = genuine
                        else:
                            f = rng.bytes(int(rng.integers(1, 200)))
                        try:
                            sock.sendto(f, flood_to)
                            sent_flood += 1
                        except OSError:
                            pass
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
            proc.wait(timeout=60)
        finally:
            if own is not None:
                os.sched_setaffinity(0, own)
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            sock.close()
            if sink is not None:
                sink.close()
        m = json.loads((out / "summary.json").read_text())["metrics"]
    dec = m["decode"]
    return {"servo_period_p50": m["servo_period_p50"], "servo_period_p99": m["servo_period_p99"],
            "servo_period_max": m["servo_period_max"], "deadline_misses": m["deadline_misses"],
            "ticks": m["ticks"], "ok": dec["ok"], "packets_sent_genuine": sent_genuine,
            "flood_read": sum(dec[r] for r in wire.REASONS), "decode": dec,
            "flood_sent": sent_flood, "receive_budget_hits": m["receive_budget_hits"],
            "tick_lateness_p50": m["tick_lateness_p50"], "tick_lateness_p99": m["tick_lateness_p99"],
            "tick_lateness_max": m["tick_lateness_max"], "realtime": m["realtime"], "pinned": bool(pin)}


def lateness_bench(seconds=10.0, pairs=2):
    """Tick lateness of a ``pspm side slave`` (with a genuine master in this process, as
    ``flood_run`` without the flood) without and with ``--realtime``, ``pairs`` times each,
    alternating (the host's load drifts).  Lateness: how long after its deadline a tick starts
    (the loop sleeps, then spins for the last 0.3 ms).  Returns ``{"seconds", "normal": [runs],
    "realtime": [runs], "granted": what --realtime got, "summary": {mode: {p50, p99, max
    (medians over the runs) [s], misses (mean per run)}}}``."""
    import statistics

    runs = {"normal": [], "realtime": []}
    for _ in range(max(1, pairs)):
        runs["normal"].append(flood_run(seconds, 0.0))
        runs["realtime"].append(flood_run(seconds, 0.0, realtime=True))
    summary = {mode: {"p50": statistics.median(r["tick_lateness_p50"] for r in rs),
                      "p99": statistics.median(r["tick_lateness_p99"] for r in rs),
                      "max": statistics.median(r["tick_lateness_max"] for r in rs),
                      "misses": statistics.mean(r["deadline_misses"] for r in rs),
                      "period_p99": statistics.median(r["servo_period_p99"] for r in rs)}
               for mode, rs in runs.items()}
    return {"seconds": seconds, **runs, "granted": runs["realtime"][-1]["realtime"], "summary": summary}


def flood_bench(seconds=4.0, rate=20000.0, kind="mixed", pin=None):
    """Tick lateness of a side under a bounded loopback flood: ``flood_run`` quiet, then the
    decoy (the same flood sent elsewhere: what the flooder costs the host), then at ``rate``
    datagrams per second of ``kind`` to the side.  The goal: the servo period p99 under the
    flood within 2x of the quiet one (``ratio``); ``ratio_decoy`` is the flood's p99 over the
    decoy's, the side's own share (on 2 cores the flooder's share dominates).  ``pin`` (None: when
    the host has two CPUs or more, Linux): the three runs with the side on CPU 0 and the flooder on
    CPU 1 (``flood_run``), the flooder's work kept off the side's core as from another host; the
    result says ``pinned``."""
    import os

    if pin is None:
        pin = hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) >= 2 and \
            {0, 1} <= os.sched_getaffinity(0)
    quiet = flood_run(seconds, 0.0, pin=pin)
    decoy = flood_run(seconds, rate, kind=kind, decoy=True, pin=pin)
    flooded = flood_run(seconds, rate, kind=kind, pin=pin)
    return {"seconds": seconds, "rate": rate, "pinned": bool(pin), "quiet": quiet, "decoy": decoy, "flooded": flooded,
            "flood_sent": flooded["flood_sent"], "ratio": flooded["servo_period_p99"] / quiet["servo_period_p99"],
            "ratio_decoy": flooded["servo_period_p99"] / decoy["servo_period_p99"]}


#: the random network conditions of ``bench_sweep``
SWEEP_AXES = {
    "network.delay.max": {"lo": 0.1, "hi": 1.5, "dist": "uniform"},
    "network.loss": {"lo": 0.0, "hi": 0.3, "dist": "uniform"},
    "network.duplicate": {"lo": 0.0, "hi": 0.1, "dist": "uniform"},
}


def bench_sweep(runs=10000, duration=20.0, workers=None, serial_sample=40, progress=True, echo=None):
    """Time a sweep of ``runs`` runs x ``duration`` [s] of ``contact`` with random network draws.

    Returns
    -------
    dict
        ``runs``, ``simulated_seconds`` (runs x duration), ``wall_seconds`` (the whole sweep:
        validation, cluster start, warm-up, fan-out, Parquet), ``fanout_seconds`` (first submit to
        last chunk), ``setup_seconds``, ``workers``, ``batch``, ``runs_per_second`` (of the
        fan-out), ``run_seconds_serial`` (one row's run, ``sweep.points.run_point``: the loop
        without logs folding the row metrics, and the row; mean of ``serial_sample`` of the runs
        timed one after the other here), ``core_seconds_serial`` (the same runs' compiled loop
        alone, no logs, no metrics), ``parallel_efficiency`` (runs x
        run_seconds_serial / (wall_seconds x workers)), ``fanout_efficiency`` (the same over the
        fan-out) and ``core_efficiency`` (runs x core_seconds_serial / (wall_seconds x workers)).
    """
    from pspm.sweep.cluster import run_sweep
    from pspm.sweep.points import run_point
    from pspm.sweep.spec import apply_diff, parse_spec

    echo = echo or (lambda line: print(line, file=sys.stderr))
    spec = parse_spec({"scenario": "contact", "methods": ["pspm"], "seeds": 1, "samples": runs,
                       "set": {"duration": duration}, "axes": SWEEP_AXES}, source="pspm bench --sweep")
    base = spec.base_config()
    sample = []
    for r in spec.runs(base):
        sample.append(apply_diff(base, r.diff))
        if len(sample) == serial_sample:
            break
    run_point(sample[0], "pspm", spec.metrics)             # warm-up (cache load or compile)
    t0 = time.perf_counter()
    for cfg in sample:
        run_point(cfg, "pspm", spec.metrics)
    t_run = (time.perf_counter() - t0) / len(sample)
    core = 0.0
    for cfg in sample:
        args, _ = run.prepare(cfg)
        t0 = time.perf_counter()
        engine.run_loop(*args, False)
        core += time.perf_counter() - t0
    t_core = core / len(sample)
    with tempfile.TemporaryDirectory(prefix="pspm-bench-sweep-") as out:
        t0 = time.perf_counter()
        s = run_sweep(spec, out, workers=workers, progress=progress, echo=echo)
        wall = time.perf_counter() - t0
    w = s["workers"]
    return {"sweep": dict(
        runs=runs, simulated_seconds=runs * duration, wall_seconds=wall, fanout_seconds=s["wall_seconds"],
        setup_seconds=s["setup_seconds"], workers=w, batch=s["batch"],
        runs_per_second=runs / s["wall_seconds"], run_seconds_serial=t_run, core_seconds_serial=t_core,
        parallel_efficiency=runs * t_run / (wall * w), fanout_efficiency=runs * t_run / (s["wall_seconds"] * w),
        core_efficiency=runs * t_core / (wall * w))}
