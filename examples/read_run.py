"""Reading a run directory back: a run written by `pspm run` (here by `Result.save`), its
summary's metrics, its tables as columns, and as pandas DataFrames where pandas is installed.

    python examples/read_run.py --out runs/read [--duration 5]
"""
import argparse

import numpy as np

import pspm


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/read", help="the run directory to write, then read")
    p.add_argument("--duration", type=float, default=5.0, help="simulated time [s]")
    a = p.parse_args(argv)
    # the same files as `pspm run contact --out DIR --set duration=...`
    pspm.simulate(pspm.load_config("contact", overrides={"duration": a.duration})).save(a.out, plot=False)

    run = pspm.read_run(a.out)
    print(f"{run.summary['scenario']}: tables {', '.join(run.tables())}")
    print(f"  passivity margin   {run.metrics['passivity_margin']:.3g} J")
    servo = run.table("servo")                                  # {column: (N,) array}, SI units
    gap = np.abs(servo["x1"] - servo["x2"])
    print(f"  |x1 - x2|          max {1e3 * gap.max():.2f} mm over {len(servo['t'])} servo ticks")
    ev = run.table("events")
    for s in (1, 2):
        e = ev["side"] == s
        print(f"  side {s}             {int(e.sum())} events, lowest reservoir E {1e3 * ev['E'][e].min():.2f} mJ")
    try:
        df = run.to_dataframe("packets")
    except ImportError as exc:                                  # pspm.MissingExtra: names the extra
        print(f"  ({exc})")
    else:
        lost = (df["arrivals"] == 0).groupby(df["side"]).mean()
        print("  packets lost       " + ", ".join(f"side {int(s)}: {100 * v:.1f} %" for s, v in lost.items()))
    return run


if __name__ == "__main__":
    main()
