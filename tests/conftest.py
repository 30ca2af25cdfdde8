"""Shared helpers of the pspm test suite.

- ``VERIFY_RUN``: the independent checker ``shared/tools/verify_run.py`` (in CI the repository is
  cloned with ``shared/`` beside it, i.e. ``../shared`` from the repository root); the
  ``verify_run`` (subprocess) and ``checker`` (in-process) fixtures skip when it is absent, and
  fail instead with ``CI=true``.
- ``run_cli``: ``pspm.cli.main`` in-process (the CLI's own code path, no subprocess start-up).
- ``simulate_scenario``: resolve a shipped scenario with overrides and simulate it.
- ``read_csv``: a run-directory CSV as (header, float array).
- ``pytest_xdist_auto_num_workers``: the suite runs in two processes (``-n auto --dist loadfile``
  in pyproject.toml), at most one per CPU: the real-time tests of a file run one after the
  other, beside one other file's tests (this project's 2-core machine is what it was tested on).
- ``_alone_if_exclusive``: the tests of ``EXCLUSIVE`` files (their helper processes keep time: a
  user-space NFQUEUE delayer, Dask workers frozen and killed on cue) run with the other worker
  idle between two of its tests; the others share the machine.
"""
import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path

try:
    import fcntl
except ImportError:                   # not POSIX: the exclusive files share the machine too
    fcntl = None

import numpy as np
import pytest

from pspm.cli import main as cli_main
from pspm.scenarios import resolve
from pspm.sim import simulate

VERIFY_RUN = Path(os.environ.get("PSPM_VERIFY_RUN", "") or
                  Path(__file__).resolve().parents[2] / "shared" / "tools" / "verify_run.py")

#: test files whose tests run with no other test running (``_alone_if_exclusive``): beside another
#: worker's compiles their helpers missed their marks (a cold CI run, 2026-12-20: the NFQUEUE
#: delayer passed no datagram before the sides gave up; a Dask sweep wrote no chunk in 180 s)
EXCLUSIVE = frozenset({"test_netns.py", "test_sweep_cluster.py"})
_LOCKS = Path(tempfile.gettempdir()) / f"pspm-tests-{os.getuid()}"


@pytest.fixture(autouse=True)
def _alone_if_exclusive(request):
    """With several workers (pytest-xdist): an ``EXCLUSIVE`` file's test holds the suite's lock
    alone, any other test shares it.  A turnstile first: a worker waiting to run alone lets no
    new shared holder in, so it runs as soon as the other worker's current test ends."""
    if not os.environ.get("PYTEST_XDIST_WORKER") or fcntl is None:
        yield
        return
    alone = request.node.path.name in EXCLUSIVE
    with open(f"{_LOCKS}.turnstile", "a") as turn, open(f"{_LOCKS}.lock", "a") as lock:
        fcntl.flock(turn, fcntl.LOCK_EX)
        if not alone:
            fcntl.flock(turn, fcntl.LOCK_UN)
        fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(turn, fcntl.LOCK_UN)


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: two worker processes, or one on a single CPU."""
    return min(2, os.cpu_count() or 1)


#: every scenario shipped with PSPM enabled (stabilize-off is the PSPM-off contrast)
PSPM_SCENARIOS = ("contact", "contact-iir", "takeoff", "stabilize", "stabilize-echo", "contact-3dof",
                  "arm-2link")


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
