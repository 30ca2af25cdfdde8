"""``pspm bench``: speed of the simulation core (no file output) and the cold start.

The real-time factor is simulated seconds per wall second of ``engine.run_loop`` with logging
off, best of ``repeat`` runs after a warm-up (this machine stalls at random, so the best run is
the honest figure of the code).  The cold start is a fresh interpreter's time from start to the
end of its first core run: imports, numba cache load (a compile where there is no cache) and
the run.  The UDP figure is the loopback round trip of one datagram each way through the
runtime's wire format (encode, HMAC, sendto, recvfrom, decode, verify).
"""
import subprocess
import sys
import time

from pspm.scenarios import resolve
from pspm.sim import engine, run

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


def bench(repeat=5, names=BENCH_SCENARIOS, udp=True):
    """{name: {realtime_factor, core_seconds, cold_start_seconds, simulated_seconds}} and, with
    ``udp``, ``udp_loopback``: the round trip of a packet through encode, MAC, socket, decode and
    verify on loopback (p50, p99 [us])."""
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
    if udp:
        from pspm.runtime.wire import loopback_roundtrip

        res["udp_loopback"] = loopback_roundtrip(n=2000)
    return res
