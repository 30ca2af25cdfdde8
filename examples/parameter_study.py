"""A parameter study: PSPM against plain delayed PD coupling (PSPM off) on `stabilize` (the
master shaken wildly, then released at 3.5 s), over the network's largest one-way delay; the
passivity margin and the master's oscillation over the last 2 s of each run, plotted.

    python examples/parameter_study.py --out runs/study.png [--duration 15]
"""
import argparse

import numpy as np

import pspm

DELAYS = (0.1, 0.3, 0.5, 0.7)         # network.delay.max [s] (network.delay.min stays 0.1 s)


def study(duration, delays=DELAYS, seed=1):
    """{method: {"margin": (d,) [J], "swing": (d,) [m]}} over ``delays``."""
    rows = {}
    for name, enabled in (("pspm", True), ("pd", False)):
        margin, swing = [], []
        for d in delays:
            cfg = pspm.load_config("stabilize", seed=seed, overrides={
                "duration": duration, "pspm.enabled": enabled, "network.delay.max": d})
            m = pspm.simulate(cfg).metrics
            margin.append(m["passivity_margin"])          # >= 0: passive [J]
            swing.append(m["tail_peak_to_peak1"])        # the master's peak to peak, last 2 s [m]
        rows[name] = {"margin": np.array(margin), "swing": np.array(swing)}
    return rows


def plot(rows, delays=DELAYS):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 3.5))
    ax1, ax2 = fig.subplots(1, 2)
    for name, r in rows.items():
        ax1.plot(delays, r["margin"], "o-", label=name)
        ax2.semilogy(delays, np.maximum(r["swing"], 1e-9), "o-", label=name)
    ax1.set_xlabel("largest one-way delay [s]")
    ax1.set_ylabel("passivity margin [J]")
    ax2.set_xlabel("largest one-way delay [s]")
    ax2.set_ylabel("master's swing, last 2 s [m]")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    return fig


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/study.png", help="the figure to write (PNG)")
    p.add_argument("--duration", type=float, default=15.0, help="simulated time of each run [s]")
    a = p.parse_args(argv)
    rows = study(a.duration)
    print("delay [s]       " + "  ".join(f"{d:>8g}" for d in DELAYS))
    for name, r in rows.items():
        print(f"{name:<4} margin [J] " + "  ".join(f"{v:8.3g}" for v in r["margin"]))
        print(f"{name:<4} swing [m]  " + "  ".join(f"{v:8.3g}" for v in r["swing"]))
    plot(rows).savefig(a.out, dpi=100)
    print(f"-> {a.out}")
    return rows


if __name__ == "__main__":
    main()
