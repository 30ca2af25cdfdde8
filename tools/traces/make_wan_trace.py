"""Write the shipped example trace ``src/pspm/scenarios/wan-ping.txt``: a SYNTHETIC ``ping -D``
log (no measurement: this machine has no network to ping across), in the format iputils' ``ping
-D -i 0.05 HOST`` prints, for ``pspm trace stats`` and the ``teleop-wan`` scenario.

The path it imitates: a 110 ms base round trip wandering slowly by +-20 ms, 2-8 ms of jitter,
queueing spikes (four in the minute, at 9, 23.5, 41 and 52.2 s, +80..200 ms decaying over ~1 s)
and losses in bursts of a Gilbert-Elliott chain (p = 0.01, r = 0.4 per probe).  Reproducible:
``python tools/traces/make_wan_trace.py > src/pspm/scenarios/wan-ping.txt``.
"""
import numpy as np

SEED, N, DT, T0 = 2026, 1200, 0.05, 1734600000.0


def main():
    rng = np.random.default_rng(SEED)
    wander = np.cumsum(rng.normal(0.0, 0.6, N))
    wander = 20.0 * np.tanh(wander / 20.0)                      # ms, bounded
    jitter = rng.gamma(2.0, 2.0, N)                             # ms
    spike = np.zeros(N)
    for i in (int(9.0 / DT), int(23.5 / DT), int(41.0 / DT), int(52.2 / DT)):     # 4 a minute
        h = rng.uniform(80.0, 200.0)
        k = np.arange(N - i)
        spike[i:] += h * np.exp(-k * DT / rng.uniform(0.5, 1.2))
    rtt = 110.0 + wander + jitter + spike
    bad, lost = False, np.zeros(N, bool)
    for i in range(N):
        u = rng.random()
        bad = (u >= 0.4) if bad else (u < 0.01)
        lost[i] = bad
    print("# SYNTHETIC, not a measurement: tools/traces/make_wan_trace.py (seed 2026), in `ping -D` format")
    print("PING wan.example (192.0.2.10) 56(84) bytes of data.")
    for i in range(N):
        t = T0 + i * DT + rng.uniform(0.0, 0.0004)
        if not lost[i]:
            print(f"[{t:.6f}] 64 bytes from wan.example (192.0.2.10): icmp_seq={i + 1} ttl=52 time={rtt[i]:.1f} ms")
    got = int((~lost).sum())
    print()
    print("--- wan.example ping statistics ---")
    print(f"{N} packets transmitted, {got} received, {100 * (N - got) / N:.1f}% packet loss, "
          f"time {int(N * DT * 1e3)}ms")
    r = rtt[~lost]
    print(f"rtt min/avg/max/mdev = {r.min():.3f}/{r.mean():.3f}/{r.max():.3f}/{r.std():.3f} ms")


if __name__ == "__main__":
    main()
