"""Every shipped PSPM scenario, run through the CLI, passes the independent checker
shared/tools/verify_run.py (--expect-pspm; point-mass teleoperation with --strict-controller):
identity, dP, E-range, dEx-rule, chain, optimality (KKT), D_min <= dissipation, shuffling, servo
consistency, the exact port work, the energy in flight and passivity; at the scenario's seed
and two others, on its network and on a lossy, duplicating one."""
import pytest
from conftest import PSPM_SCENARIOS, run_scenario_cli

from pspm.scenarios import resolve, scenario_names

# shortened runs: each keeps the scenario's interesting part (contact: approach and hold;
# takeoff: the first shuffled energy at ~6 s; stabilize: the shaking and the settling)
DURATION = {"contact": 40.0, "contact-iir": 40.0, "takeoff": 20.0, "stabilize": 12.0, "stabilize-echo": 12.0,
            "contact-3dof": 20.0, "arm-2link": 20.0}
# Sec. IV: a device against a discrete virtual environment (the checker's haptic mode)
HAPTIC = {"haptic-contact": 20.0, "haptic-push": 15.0}
# every shipped scenario with PSPM on (new ones are picked up, capped at 20 s); the MuJoCo VE's scenes
# are checked in test_mujoco_ve.py by every check that applies to them (the checker's checks of (7)
# take the VE for the point proxy: README, "A MuJoCo scene as the virtual environment")
SHIPPED_ON = [n for n in scenario_names() if resolve(n)["pspm"]["enabled"] and resolve(n)["ve"]["engine"] == "proxy"]
MATRIX = {n: {**DURATION, **HAPTIC}.get(n, min(20.0, resolve(n)["duration"])) for n in SHIPPED_ON}
# net-lossy: independent loss whatever the scenario's loss model (teleop-wan's is Gilbert-Elliott)
NETWORKS = {"net-default": (), "net-lossy": ('network.loss_model="bernoulli"', "network.loss=0.2",
                                             "network.duplicate=0.3")}


def strict(name):
    """Point-mass teleoperation also passes the friction-blind controller checks."""
    cfg = resolve(name)
    return ("--strict-controller",) if cfg["mode"] == "teleop" and cfg["master"]["model"] == "point" else ()


def test_every_pspm_scenario_is_covered():
    assert set(PSPM_SCENARIOS) | set(HAPTIC) <= set(SHIPPED_ON)
    assert set(DURATION) == set(PSPM_SCENARIOS)
    assert all(resolve(n)["mode"] == "haptic" for n in HAPTIC)


@pytest.mark.parametrize("net", list(NETWORKS))
@pytest.mark.parametrize("seed", [None, 2, 3], ids=["seed-default", "seed-2", "seed-3"])
@pytest.mark.parametrize("name", list(MATRIX))
def test_verify_run_passes(name, seed, net, tmp_path, checker, capsys):
    """The checker in-process (its command line, exit code and all, in the full-duration test
    below): no check fails, and some pass."""
    out = tmp_path / "run"
    rc = run_scenario_cli(name, out, f"duration={MATRIX[name]}", *NETWORKS[net], seed=seed)
    capsys.readouterr()
    assert rc == 0
    res, _ = checker(out, "--expect-pspm", *strict(name))
    failed = [r for r in res if r["status"] == "FAIL"]
    assert not failed, f"verify_run.py rejected {name} seed={seed} {net}: {failed}"
    assert any(r["status"] == "pass" for r in res)


@pytest.mark.parametrize("name", SHIPPED_ON)
def test_verify_run_passes_full_duration(name, tmp_path, verify_run, capsys):
    """The whole scripted scenario (contact: approach, hold, return, release) at its own seed."""
    out = tmp_path / "run"
    assert run_scenario_cli(name, out) == 0
    capsys.readouterr()
    p = verify_run(out, "--expect-pspm", *strict(name))
    assert p.returncode == 0, f"verify_run.py rejected {name}:\n{p.stdout}\n{p.stderr}"
    header = (out / "servo.csv").read_text().split("\n", 1)[0].split(",")
    assert "W1" in header and (out / "packets.csv").is_file()       # the exact port work, packets


def test_verify_run_rejects_pspm_off_and_tampered_runs(tmp_path, verify_run, capsys):
    """The checker is not vacuous: PSPM off fails --expect-pspm; an edited reservoir fails."""
    off = tmp_path / "off"
    assert run_scenario_cli("stabilize-off", off, "duration=5.0") == 0
    p = verify_run(off, "--expect-pspm")
    assert p.returncode == 1 and "pspm-on" in p.stdout.splitlines()[-1]
    run = tmp_path / "run"
    assert run_scenario_cli("stabilize", run, "duration=5.0") == 0
    capsys.readouterr()
    assert verify_run(run, "--expect-pspm").returncode == 0
    lines = (run / "events.csv").read_text().splitlines()
    header = lines[0].split(",")
    row = lines[len(lines) // 2].split(",")
    j = header.index("E")
    row[j] = repr(float(row[j]) + 1e-3)                # 1 mJ out of nowhere
    lines[len(lines) // 2] = ",".join(row)
    (run / "events.csv").write_text("\n".join(lines) + "\n")
    p = verify_run(run, "--expect-pspm")
    assert p.returncode == 1 and "identity" in p.stdout.splitlines()[-1]


@pytest.mark.parametrize("name", ["contact", "contact-iir", "stabilize"])
def test_a_touch_encoder_passes_the_checker(name, tmp_path, verify_run, capsys):
    """Both devices read through a 55 um encoder (a 3D Systems Touch at the tip): the readings
    are logged as xr, vr beside the truth, and the run passes the shared checker (the control
    law on the readings, the energy on the truth), friction-blind controller checks included."""
    out = tmp_path / "run"
    sets = ("master.encoder=5.5e-5", "slave.encoder=5.5e-5", f"duration={min(MATRIX[name], 20.0)}")
    assert run_scenario_cli(name, out, *sets) == 0
    capsys.readouterr()
    header = (out / "servo.csv").read_text().split("\n", 1)[0].split(",")
    assert {"xr1", "vr1", "xr2", "vr2"} <= set(header)
    p = verify_run(out, "--expect-pspm", "--strict-controller")
    assert p.returncode == 0, f"verify_run.py rejected {name} with encoders:\n{p.stdout}\n{p.stderr}"


@pytest.mark.parametrize("ci,outcome", [("", "skipped"), ("true", "error")])
def test_a_missing_checker_skips_or_fails_in_ci(ci, outcome, tmp_path):
    """No silent skip in CI: without the shared checker a test that needs it is skipped (and
    listed) on a newcomer's clone, and fails with CI=true."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = dict(os.environ, CI=ci, PSPM_VERIFY_RUN=str(tmp_path / "nowhere" / "verify_run.py"))
    test = Path(__file__).with_name("test_verify.py")
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
                        f"{test}::test_verify_run_rejects_pspm_off_and_tampered_runs"], env=env,
                       capture_output=True, text=True, timeout=300, cwd=test.parent.parent)
    assert f"1 {outcome}" in p.stdout, p.stdout[-2000:]
    assert "verify_run.py not found" in p.stdout
