"""A scenario of your own, written from Python: a 2-DOF teleoperator pressing on a wall behind
a lossy network, validated, simulated, its passivity margin printed and its figure saved.

    python examples/custom_scenario.py --out runs/custom [--duration 8]
"""
import argparse
import tempfile
from pathlib import Path

import pspm

SCENARIO = """
name = "my-contact-2dof"
description = "2-DOF: a reach into a wall on axis 0 behind 20 % loss"
dof = 2
duration = 8.0

[master]
mass = 0.6
friction = 0.5
K = [100.0, 100.0]                   # [N/m]
B = [5.0, 5.0]                       # [N s/m]
x0 = [-0.05, 0.0]                    # [m]

[slave]
mass = 0.6
friction = 0.5
K = [50.0, 50.0]
B = [5.0, 5.0]
x0 = [-0.05, 0.0]
wall = { enabled = true, axis = 0, position = 0.0 }

[operator]
phases = [
  { until = 1.0, kind = "release" },
  { until = 4.0, kind = "minjerk", target = [0.02, 0.01] },   # 20 mm into the wall
  { until = 6.0, kind = "hold", target = [0.02, 0.01] },
  { until = 1e9, kind = "release" },
]

[network]
loss = 0.2
delay = { kind = "uniform", min = 0.05, max = 0.3 }           # one-way [s]
"""


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/custom", help="the run directory to write")
    p.add_argument("--duration", type=float, default=8.0, help="simulated time [s]")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "my-contact-2dof.toml"
        path.write_text(SCENARIO)
        # validated like any shipped scenario: a bad key or value is one line naming it
        cfg = pspm.load_config(path, seed=7, overrides={"duration": a.duration})
    result = pspm.simulate(cfg)
    m = result.metrics
    print(f"{cfg['name']}: {cfg['duration']:g} s, {cfg['dof']} DOF")
    print(f"  passivity margin   {m['passivity_margin']:.3g} J (>= 0: passive)")
    print(f"  events             {m['events1']} (master), {m['events2']} (slave)")
    print(f"  packets accepted   {100 * m['network']['1->2']['accepted_fraction']:.1f} % (1->2)")
    x = result.servo["x"]                                   # (2, N, n) [m]
    print(f"  slave's deepest    {1e3 * x[1, :, 0].max():.2f} mm on axis 0 (the wall at 0 mm)")
    out = result.save(a.out)                                # summary.json, servo.csv, ..., figure.png
    print(f"-> {out}")
    return result


if __name__ == "__main__":
    main()
