"""The independent checker shared/tools/verify_run.py on random valid configs (``configs``):
every run passes its checks, point-mass teleoperation also the friction-blind controller checks
(--strict-controller), with the run contract's exact port work W1, W2 and packets.csv.

One exception, a limit of the checker: its passivity-w credits at t1 the trapezoid of B v^2 over
the servo samples as the dissipation pending since the side's last event (harvested at the next
event).  What a side may harvest of a tick is the held dissipation -tau.dx - d(1/2|x - ybar|_K^2)
less what a clipped actuator withheld (``energy_checks.creditable_per_tick``), which a coarse tick
can make exceed the trapezoid.  On such runs (and only for that check) this test asserts the same
windowed passivity with the exact credit (``energy_checks``, to round-off) in its place.  A
saturated run gets no exception (issue 21: a clip's withheld work is not credited).
"""
import numpy as np
from configs import EXAMPLES, random_config
from energy_checks import closed_loop_excess, controller_excess, creditable_per_tick, tolerance
from hypothesis import HealthCheck, given, settings

from pspm.runner import run_scenario

# The checker's portwork test compares the exact port work with the trapezoid of f.v sampled at
# the ticks, within 1 mJ + 20 %: a force step at a phase change (a grasp of a moving device, a
# push) puts half a tick of it into the tick before, 1.4 mJ for 0.7 W at 250 Hz.  Its sampled
# estimates need the finer servos and a hand without big force steps; 250 Hz runs and stiff,
# damped hands are in test_sim_properties (exact, without the checker).
CHECKER_RATES = (500.0, 1000.0, 2000.0)


def credit_short(res):
    """{check: whether the checker's windowed credit falls short of what a side may harvest on a
    tick}.  controller-w credits the held control's dissipation with the force clipped, at least
    what a side may harvest (``creditable_per_tick``: less what the clip withheld): never short.
    passivity-w credits the trapezoid of B v^2, which a coarse tick's held dissipation can exceed."""
    short_p = False
    for s in ((0,) if res.ve is not None else (0, 1)):
        B = np.broadcast_to(np.asarray(res.config[("master", "slave")[s]]["B"], float), (res.config["dof"],))
        v = res.servo["v"][s]
        trap = 0.5 * (B * (v[1:] ** 2 + v[:-1] ** 2)).sum(axis=1) * np.diff(res.t)
        h = creditable_per_tick(res, s, res.servo["x"][s])
        short_p |= bool(np.any(h > trap + 1e-15))
    return {"controller-w": False, "passivity-w": short_p}


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(random_config(duration=(0.5, 3.0), rates=CHECKER_RATES, smooth_hand=True))
def test_random_configs_pass_the_shared_checker(checker, tmp_path_factory, c):
    base, ov = c
    out = tmp_path_factory.mktemp("run")
    res, _ = run_scenario(base, out, overrides=ov, plot=False, quiet=True)
    cfg = res.config
    for f in ("servo.csv", "events.csv", "packets.csv", "summary.json"):
        assert (out / f).is_file(), f
    header = (out / "servo.csv").read_text().split("\n", 1)[0].split(",")
    assert "W1" in header and ("W2" in header) == (cfg["mode"] == "teleop")
    strict = cfg["mode"] == "teleop" and cfg["master"]["model"] == "point"
    results, stats = checker(out, *(["--strict-controller"] if strict else []))
    failed = {r["name"]: r for r in results if r["status"] == "FAIL"}
    short = credit_short(res)
    tol = tolerance(res)
    if short["passivity-w"] and failed.pop("passivity-w", None):
        assert closed_loop_excess(res) <= tol
    if short["controller-w"] and failed.pop("controller-w", None):
        for s in ((0,) if res.ve is not None else (0, 1)):
            assert controller_excess(res, s) <= tol
    assert not failed, {k: (v["worst"], v["tol"], v["where"]) for k, v in failed.items()}
    assert np.isfinite(stats["final_abs_x1_minus_x2"])
