"""Shared helpers of the pspm test suite.

- ``VERIFY_RUN``: the independent checker ``shared/tools/verify_run.py`` (in CI the repository is
  cloned with ``shared/`` beside it, i.e. ``../shared`` from the repository root); the
  ``verify_run`` (subprocess) and ``checker`` (in-process) fixtures skip when it is absent, and
  fail instead with ``CI=true``.
- ``run_cli``: ``pspm.cli.main`` in-process (the CLI's own code path, no subprocess start-up).
- ``simulate_scenario``: resolve a shipped scenario with overrides and simulate it.
- ``read_csv``: a run-directory CSV as (header, float array).
- Before the first test of a run of the whole suite (``PRECOMPILE_AT`` tests or more collected)
  the compiled drivers' specialisations the suite takes (every coupling method on teleoperation,
  two 1-DOF masses and the general plant path, haptic, the servo-rate wall and a MuJoCo VE,
  logged and folded: ``sim.precompile``) that numba's cache lacks are compiled in two processes
  at once: on a cold cache (a fresh clone) that halves the wall time
  of their compiles, and no test runs meanwhile (timing tests see an idle machine).
  ``PSPM_COMPILE_PROCESSES=1`` leaves each to the first test that needs it.
"""
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pspm.cli import main as cli_main
from pspm.scenarios import resolve
from pspm.sim import simulate

VERIFY_RUN = Path(os.environ.get("PSPM_VERIFY_RUN", "") or
                  Path(__file__).resolve().parents[2] / "shared" / "tools" / "verify_run.py")

#: every scenario shipped with PSPM enabled (stabilize-off is the PSPM-off contrast)
PSPM_SCENARIOS = ("contact", "contact-iir", "takeoff", "stabilize", "stabilize-echo", "contact-3dof",
                  "arm-2link")


#: collected tests from which the session compiles the drivers first (``pytest_collection_finish``)
PRECOMPILE_AT = 200
#: the scenarios whose methods stand for the suite's specialisations (one per method and mode)
PRECOMPILE_SCENARIOS = ("contact", "arm-2link", "haptic-push", "haptic-wall", "mj-wall")


def pytest_collection_finish(session):
    import numba

    if len(session.items) < PRECOMPILE_AT or numba.config.DISABLE_JIT:    # (mutation runs: no compiler)
        return
    import time

    from pspm.comparison import default_methods, resolve_methods, scenario_mode
    from pspm.sim.precompile import compile_due

    items = []
    for name in PRECOMPILE_SCENARIOS:
        ms = default_methods(scenario_mode(name, {}, None))
        items += [(c, m) for m, c in resolve_methods(name, ms, {}, None).items()]
        if name == "contact":              # a sweep's folded rows (sim.online.Acc), every method
            items += [(c, m, True) for m, c in resolve_methods(name, ms, {}, None).items()]
    items.append((resolve("haptic-push"), "pspm", True))      # a haptic sweep's folded rows (AccH)
    items.append((resolve("arm-2link"), "pspm", True))        # ... and the general plant path's
    t0 = time.perf_counter()
    n = compile_due(items, announce=False)
    if n:
        tr = session.config.pluginmanager.get_plugin("terminalreporter")
        if tr is not None:
            tr.write_line(f"compiled {n} specialisations of the simulation core in "
                          f"{time.perf_counter() - t0:.0f} s before the tests (sim.precompile)")


def run_cli(*argv):
    """``pspm.cli.main(argv)`` with string arguments; returns the exit code."""
    return cli_main([str(a) for a in argv])


def run_scenario_cli(name, out, *sets, seed=None):
    """``pspm run NAME --out OUT --no-plot [--seed N] [--set K=V ...]``; returns the exit code."""
    argv = ["run", name, "--out", out, "--no-plot"]
    if seed is not None:
        argv += ["--seed", seed]
    for s in sets:
        argv += ["--set", s]
    return run_cli(*argv)


def simulate_scenario(name, *overrides, seed=None):
    """Resolve a scenario (overrides: 'key=TOML' strings or (key, value) pairs) and simulate it."""
    return simulate(resolve(name, overrides, seed=seed))


def read_csv(path):
    """(header list, (rows, cols) float array) of a run-directory CSV."""
    path = Path(path)
    header = path.read_text().splitlines()[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return header, data


IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


def need_checker():
    """Skip (or, with CI=true, fail) when the shared checker is absent."""
    if VERIFY_RUN.is_file():
        return
    why = (f"independent checker {VERIFY_RUN} not found (it lives in shared/, cloned beside the "
           "repository as ../shared)")
    if IN_CI:
        pytest.fail(f"CI=true and {why}")
    pytest.skip(why)


@pytest.fixture(scope="session")
def checker():
    """The independent checker imported in-process: ``checker(rundir, *flags)`` -> (results,
    stats) as ``verify_run.verify`` returns them (skips, or fails in CI, if absent)."""
    need_checker()
    spec = importlib.util.spec_from_file_location("verify_run", VERIFY_RUN)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def run(rundir, *flags):
        args = mod.parser().parse_args([str(rundir), *map(str, flags)])
        return mod.verify(str(rundir), args)

    return run


@pytest.fixture(scope="session")
def verify_run():
    """Run the independent checker on a run directory -> CompletedProcess (skips if absent)."""
    need_checker()

    def run(rundir, *args):
        return subprocess.run([sys.executable, str(VERIFY_RUN), str(rundir), *map(str, args)],
                              capture_output=True, text=True, timeout=300, check=False)

    return run
