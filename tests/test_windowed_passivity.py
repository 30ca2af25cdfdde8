"""Passive over every window, or refused with the reason (issue 21).

- A saturated actuator's withheld work is not booked as held dissipation (``core.sampled.
  clip_absorbed``), so a side cannot net a later tick's energy against it: unit test on the side
  controller with analytic numbers, and the issue's saturated ``stabilize`` example passive over
  every window by pspm's own metric, by this suite's numpy check and by the shared checker.
- The windowed margin: the one-pass running minimum equals the brute-force maximum over all
  windows (hypothesis); the compiled loop's value is checked against it in test_sweep_online.
- Configs whose held control cannot be passive at the servo rate are refused with the key and the
  bound, which agree with the Jury stability of the free body's one-tick map (hypothesis) and, for
  the arm, with the inertia computed here from the links; ``--allow-active`` runs them and the
  summary says NOT PASSIVE with the reason.
"""
import json
import re

import numpy as np
import pytest
from configs import EXAMPLES, arm_min_inertia, random_config
from conftest import run_cli
from energy_checks import closed_loop_excess, reading_allowance, tolerance
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from pspm.analysis.metrics import compute_metrics, windowed_excess
from pspm.core import side
from pspm.core.sampled import SAMPLING_HELD
from pspm.scenarios import ConfigError, resolve
from pspm.scenarios.conditions import held_violations
from pspm.sim import simulate

#: the issue's saturated example (item 2): 20.8 N asked of an 8 N actuator
SATURATED = ["duration=10.392", "network.delay.min=0.545", "network.delay.max=1.2624", "network.loss=0.034",
             "pspm.echo=false", 'pspm.dmin="range"', "master.K=486.131", "master.B=1.168",
             "master.Ebar=0.000593125", "master.E0=5.27072e-05", "master.mass=0.8547", "master.force_limit=8.0",
             "master.friction=0.0", "slave.K=246.407", "slave.B=3.597", "slave.Ebar=0.0354575",
             "slave.E0=0.0143211", "slave.mass=0.108", "slave.force_limit=8.0", "slave.friction=0.5"]
#: the issue's arm example (item 1): B = 6.444 N m s/rad held over 1 ms on links of 0.4-0.5 kg
ARM = ["duration=6.643", "network.delay.min=0.0829", "network.delay.max=1.4102", "network.period=0.001",
       'pspm.dmin="range"', "master.K=157.292", "master.B=6.444", "master.Ebar=0.0311226",
       "master.E0=0.00424599", "slave.K=473.010", "slave.B=2.805", "slave.Ebar=0.000351387",
       "slave.E0=0.000155557"]


def _params(K=100.0, B=1.0):
    one = np.ones(1)
    return side.SideParams(K=K * one, B=B * one, enc=np.zeros(1), has_enc=False, E0=0.0, Ebar=1.0, enabled=True,
                           echo=True, iir=False, alpha=0.0, period_ticks=1, dmin_mode=0, sampling=SAMPLING_HELD,
                           every=False)


def test_a_clip_withheld_work_is_not_netted_against_a_later_tick():
    """ybar = 0, x = -0.1 m: (2) asks 10 N of a 2 N actuator.  Tick A moves 1 mm with the pull:
    the spring's energy falls by 9.95 mJ, the clipped force delivers 2 mJ; the 8 mJ the clip
    withheld are not dissipation.  Tick B moves back: the spring's energy rises by 9.95 mJ and the
    robot's work on the controller is 2 mJ, so the controller made 7.95 mJ.  Booked: A, the
    unsaturated formula (-0.05 mJ); B, the applied one (-7.95 mJ): a charge of 8 mJ is due."""
    p = _params()
    st_ = side.new_state(p, np.array([-0.1]), 4)
    side.begin(st_, np.array([-0.1]), 0.0)
    st_.vec[side.V_YBAR][:] = 0.0
    tau, tap = np.array([10.0]), np.array([2.0])
    x0, x1 = np.array([-0.1]), np.array([-0.099])
    P = lambda x: 0.5 * 100.0 * x[0] ** 2          # noqa: E731
    side.book_tick(p, st_, x0, x1, tap, tau, 1e-3)
    hA = -2.0 * 1e-3 - (P(x1) - P(x0))              # +7.95 mJ: the held (applied) formula
    assert st_.sc[side.S_HELD] == pytest.approx(hA - 8.0 * 1e-3, abs=1e-15)
    side.book_tick(p, st_, x1, x0, tap, tau, 1e-3)
    hB = -2.0 * -1e-3 - (P(x0) - P(x1))             # -7.95 mJ
    assert st_.sc[side.S_HELD] == pytest.approx(hA - 8.0e-3 + hB, abs=1e-15)
    assert st_.sc[side.S_HELD] == pytest.approx(-8.0e-3, abs=1e-15)
    assert side.event_due(p, st_, 2, False)          # the charge is due at once
    # unsaturated (tau = tau_applied): the held formula itself, no correction
    st2 = side.new_state(p, np.array([-0.1]), 4)
    side.begin(st2, np.array([-0.1]), 0.0)
    st2.vec[side.V_YBAR][:] = 0.0
    side.book_tick(p, st2, x0, x1, tau, tau, 1e-3)
    assert st2.sc[side.S_HELD] == pytest.approx(-10.0 * 1e-3 - (P(x1) - P(x0)), abs=1e-15)


def test_the_issue_saturated_example_is_passive_over_every_window(tmp_path, checker):
    cfg = resolve("stabilize", SATURATED, seed=653457405)
    res = simulate(cfg)
    assert sum(res.saturated_ticks) > 100                 # it does saturate
    m = compute_metrics(res)
    assert m["passive"], m["passivity_margin_windowed"]
    assert m["passivity_margin_windowed"] >= -m["passivity_tolerance"]
    assert closed_loop_excess(res) <= tolerance(res)      # this suite's own numpy check
    out = tmp_path / "run"
    assert run_cli("run", "stabilize", "--seed", 653457405, "--out", out, "--no-plot",
                   *[a for s in SATURATED for a in ("--set", s)]) == 0
    results, _ = checker(out, "--strict-controller")
    failed = {r["name"]: r["worst"] for r in results if r["status"] == "FAIL"}
    assert not failed, failed


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=40), st.data())
def test_windowed_excess_is_the_largest_over_all_windows(G, data):
    G = np.array(G)
    C = np.array(data.draw(st.lists(st.floats(0.0, 0.5), min_size=len(G), max_size=len(G))))
    ex, i1, i2 = windowed_excess(G, C)
    brute = max(G[j] - G[i] - C[i] for j in range(len(G)) for i in range(j + 1))
    assert ex == pytest.approx(brute, abs=1e-15)
    assert i1 <= i2 and G[i2] - G[i1] - C[i1] == pytest.approx(ex, abs=1e-15)


def _tick_map(K, B, M, T):
    """The free body's one-tick map of (x - ybar, v) under the held (2), exact sampled velocity."""
    a = np.array([[-K, -B]]) / M                      # acceleration per state, held over the tick
    return np.array([[1.0, T], [0.0, 1.0]]) + np.array([[T * T / 2], [T]]) @ a


@settings(max_examples=300, deadline=None)
@given(K=st.floats(1.0, 1e5), B=st.floats(0.0, 200.0), M=st.floats(0.01, 5.0),
       rate=st.sampled_from([250.0, 500.0, 1000.0, 2000.0]))
def test_the_refusal_is_the_free_body_stability_of_the_held_control(K, B, M, rate):
    T = 1.0 / rate
    rho = max(abs(np.linalg.eigvals(_tick_map(K, B, M, T))))
    bound = min(B - K * T / 2, 2 * M / T - B)          # > 0: inside both conditions
    if abs(bound) < 1e-6 * (B + K * T + M / T):
        return                                         # on the boundary: round-off decides
    cfg = {"pspm": {"enabled": True}, "dof": 1, "servo_rate": rate, "mode": "teleop",
           "master": {"model": "point", "mass": M, "K": K, "B": B},
           "slave": {"model": "point", "mass": 1.0, "K": 1.0, "B": 0.5}}
    bad = [v for v in held_violations(cfg) if v.key.startswith("master")]
    assert (len(bad) == 0) == (rho < 1.0), (rho, bad)


def test_the_arm_example_is_refused_with_the_key_and_the_bound():
    with pytest.raises(ConfigError) as e:
        resolve("arm-2link", ARM, seed=137367436)
    msg = str(e.value)
    assert msg.startswith("master.B:") and "overshoots" in msg and "6.444" in msg
    lam = arm_min_inertia([0.5, 0.4], [0.25, 0.2])      # computed here from the links
    bound = float(re.search(r"B < ([0-9.e+-]+)", msg).group(1))
    assert bound == pytest.approx(2 * lam / 1e-3, rel=2e-3)
    assert "allow_active" in msg and "\n" not in msg


def test_colgate_and_point_mass_overshoot_are_refused():
    with pytest.raises(ConfigError, match=r"^slave\.B: the held spring makes energy .* K T / 2 = 0\.25"):
        resolve("contact", ["slave.K=500.0", "slave.B=0.2"])     # 500 N/m at 1 kHz needs B >= 0.25
    with pytest.raises(ConfigError, match=r"^master\.B: the held damper overshoots .* B < 1200"):
        resolve("contact", ["master.B=1300.0", "master.K=1000.0"])   # 0.6 kg at 1 kHz: B < 1200
    resolve("contact", ["master.B=1100.0", "master.K=1000.0"])        # inside both: accepted
    resolve("stabilize-off", ["slave.K=500.0", "slave.B=0.2"])         # PSPM off claims nothing


def test_allow_active_runs_and_says_not_passive(tmp_path, capsys):
    out = tmp_path / "arm"
    assert run_cli("run", "arm-2link", "--seed", 137367436, "--out", out, "--no-plot", "--allow-active",
                   *[a for s in ARM for a in ("--set", s)]) == 0
    cap = capsys.readouterr()
    assert "warning: master.B: the held damper overshoots" in cap.err
    line = next(ln for ln in cap.out.splitlines() if "PASSIVE" in ln)
    assert "NOT PASSIVE" in line and "master.B" in line and "unpaid at the end" in line
    m = json.loads((out / "summary.json").read_text())["metrics"]
    assert m["passive"] is False and m["passivity_margin_windowed"] < -0.1
    assert any("overshoots" in r for r in m["not_passive_reasons"])
    assert json.loads((out / "summary.json").read_text())["config"]["pspm"]["allow_active"] is True


# -- the whole accepted config space ---------------------------------------------------------
#: the scenario families random_config's overrides fit (its base replaced by a sibling)
SIBLINGS = {"contact": ("contact", "contact-iir", "stabilize", "stabilize-echo", "takeoff", "track", "release-free",
                        "teleop-demo", "teleop-wan", "contact-3dof"),
            "arm-2link": ("arm-2link",), "haptic-push": ("haptic-push", "haptic-contact")}


def _inertia(cfg, s):
    """The side's smallest inertia [kg] ([kg m^2]), computed here (the point mass, or the arm)."""
    d = cfg[s]
    if d["model"] == "arm2":
        return arm_min_inertia(d["link_mass"], d["link_length"])
    return float(np.min(d["mass"]))


@st.composite
def any_config(draw):
    """(scenario, overrides, breach): a random config of any family with loss, duplication,
    saturation and encoders drawn; ``breach`` None, or (side, "overshoot" | "colgate") when one
    side's B was then pushed out of what a held control needs."""
    base, ov = draw(random_config(duration=(0.3, 1.2), encoder=draw(st.booleans())))
    dof = next(int(o.split("=")[1]) for o in ov if o.startswith("dof="))
    base = draw(st.sampled_from([b for b in SIBLINGS[base] if dof == 3 or b != "contact-3dof"]))
    if base == "teleop-wan":        # its own burst loss (Gilbert-Elliott) and recorded delays stay
        ov = [o for o in ov if not o.startswith(("network.loss=", "network.delay="))]
    kind = draw(st.sampled_from([None, None, None, None, "overshoot", "colgate"]))
    if kind is None:
        return base, ov, None
    cfg = resolve(base, ov)
    s = "master" if cfg["mode"] == "haptic" else draw(st.sampled_from(["master", "slave"]))
    T = 1.0 / cfg["servo_rate"]
    K = np.broadcast_to(np.asarray(cfg[s]["K"], float), (dof,))
    B = 2.5 * _inertia(cfg, s) / T if kind == "overshoot" else 0.3 * float(K.min()) * T / 2
    B = max(B, 0.5 * float(K.max()) * T * 1.01) if kind == "overshoot" else B
    return base, [*ov, f"{s}.B={B!r}"], (s, kind)


@settings(max_examples=max(300, EXAMPLES), deadline=None, suppress_health_check=list(HealthCheck))
@given(any_config())
def test_every_accepted_run_is_passive_over_every_window_and_every_refusal_has_its_reason(c):
    base, ov, breach = c
    event(f"family {base}")
    event("refused" if breach is not None else "accepted")
    if breach is not None:
        s, kind = breach
        with pytest.raises(ConfigError) as e:
            resolve(base, ov)
        msg = str(e.value)
        assert msg.startswith(f"{s}.B: ") and "\n" not in msg
        assert ("overshoots" if kind == "overshoot" else "(Colgate)") in msg
        assert "allow_active" in msg
        return
    cfg = resolve(base, ov)
    assert not held_violations(cfg)
    res = simulate(cfg)
    m = compute_metrics(res)
    event("saturated" if sum(res.saturated_ticks) else "unsaturated")
    event("encoder" if reading_allowance(res) > 0 else "exact readings")
    owed = float(res.accounting[:, 2].sum())          # the largest debts (outstanding for a while)
    slack = tolerance(res) + 2 * reading_allowance(res)
    if owed > m["passivity_tolerance"]:
        # a stiff contact moving the device within a tick (the free-body conditions do not see the
        # wall) can make the held control give energy faster than an empty reservoir pays it: what
        # pspm could not pay at once, it says, and the excess is at most what it owed
        event("a debt outstanding")
        assert m["passive"] or any("could not pay at once" in r for r in m["not_passive_reasons"])
        assert -m["passivity_margin_windowed"] <= owed + slack
        return
    assert m["passivity_margin_windowed"] >= -slack, (m["passivity_margin_windowed"], m["passivity_window"])
    assert closed_loop_excess(res) <= slack        # and by this suite's own numpy check


@pytest.mark.parametrize("scene", ["mj-wall", "mj-box", "mj-peg"])
def test_mujoco_scenes_are_passive_over_every_window_or_say_why(scene):
    """A MuJoCo world's contacts can make energy (its audit sees it): with ve.audit = 'charge' the
    VE pays it like a debt and the run is passive over every window, saturated device included;
    with 'report' (the default) a run that is not says the world made it."""
    for audit, limit in (("charge", 1.0), ("report", 7.9)):
        res = simulate(resolve(scene, [("duration", 3.0), ("ve.audit", audit), ("master.force_limit", limit)]))
        m = compute_metrics(res)
        if audit == "charge":
            assert m["passive"], (m["passivity_margin_windowed"], m["passivity_window"])
        elif not m["passive"]:
            assert m["ve_generated_energy"] > 0 and any("MuJoCo world made" in r for r in m["not_passive_reasons"])


#: found by the property test: a device at 250 Hz with B just above K T/2 (0.5 against 0.488 N s/m)
#: pressing a 100 N/m wall, an empty reservoir
OUTRUN = [
    "dof=1",
    "duration=1.0",
    "servo_rate=250.0",
    "physics_substeps=1",
    "seed=0",
    "network.period=0.004",
    "network.delay={kind = 'uniform', min = 0.25, max = 0.25}",
    "network.loss=0.0",
    "network.duplicate=0.0",
    "pspm.iir=false",
    "pspm.iir_cutoff=1.0",
    "pspm.dmin='range'",
    "pspm.echo=false",
    "master.mass=0.5",
    "master.x0=0.03125",
    "master.K=244.0",
    "master.B=0.5",
    "master.friction=0.0",
    "master.force_limit=1000.0",
    "master.Ebar=1.0",
    "master.E0=0.0",
    "master.wall={enabled = true, axis = 0, side = 1, position = 0.0, stiffness = 100.0, damping = 0.0}",
    "slave.mass=0.03125",
    "slave.x0=0.0",
    "slave.K=20.0",
    "slave.B=1.0",
    "slave.friction=0.0",
    "slave.force_limit=1000.0",
    "slave.Ebar=1.0",
    "slave.E0=0.0",
    "slave.wall={enabled = true, axis = 0, side = 1, position = 0.0, stiffness = 100.0, damping = 0.0}",
    "operator.K=[0.0]",
    "operator.B=[0.0]",
    "operator.phases=[{until = 0.5, kind = 'hold'}, {until = 10.5, kind = 'release'}]",
    "ve.T_min=0.03125",
    "ve.T_max=0.0625",
]


def test_a_debt_outstanding_is_said_and_bounds_the_excess():
    """A stiff contact moves the device within a tick: the held control gives a few uJ a tick, faster
    than the empty reservoir pays it.  pspm says NOT PASSIVE with the debt, and the largest excess
    over a window is at most what it owed."""
    res = simulate(resolve("haptic-push", OUTRUN))
    m = compute_metrics(res)
    assert m["debt_max1"] > 1e-7 and m["debt_final1"] == 0.0
    assert not m["passive"]
    assert any("could not pay at once" in r and "paid later" in r for r in m["not_passive_reasons"])
    assert 0.0 < -m["passivity_margin_windowed"] <= m["debt_max1"] * (1 + 1e-9) + m["passivity_tolerance"]
