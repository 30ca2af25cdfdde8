"""``pspm sweep`` on Dask: the same rows on 1 worker, 2 workers and a cluster of separate
``dask scheduler`` / ``dask worker`` processes on loopback; a worker killed mid-sweep (its tasks
are rerun elsewhere, the rows are complete); resume after SIGKILL of the sweep (no run lost, none
recorded twice); ``pspm sweep plot``; ``pspm bench --sweep``.

A mid-sweep state is made deterministic, not timed: once the driver has warmed the workers up
(and submits), worker b is frozen (SIGSTOP) at a moment the scheduler shows it processing a task,
so the sweep cannot finish until b is killed.  Every wait
is bounded and only guards against a hang.
"""
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter

import pytest
from conftest import run_cli

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")
import cloudpickle  # noqa: E402  (a dependency of distributed)

from pspm.sweep import store  # noqa: E402

SPEC = """
scenario = "stabilize"      # the shaking phase: rows differ with the delay, loss and seed
methods = ["pspm", "pd"]
seeds = 2
samples = 4
batch = 1
metrics = ["stable", "passive", "passivity_margin", "tracking_rms", "settling_time", "events1"]
[set]
duration = 2.0
[axes]
"network.delay.max" = [0.3, 0.8, 1.5]
"network.loss" = { lo = 0.0, hi = 0.2, dist = "uniform" }
"""
N_RUNS = 3 * 4 * 2 * 2
HANG = 180          # seconds: only a guard against a hang


def _canon(table):
    """Rows as comparable tuples (NaN as None), without wall_s."""
    out = []
    for r in table.to_pylist():
        r.pop("wall_s")
        out.append(tuple(sorted((k, None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items())))
    return out


def _keys(table):
    return Counter(zip(*(table.column(c).to_pylist() for c in ("point", "seed_index", "method")), strict=True))


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("spec") / "sweep.toml"
    p.write_text(SPEC)
    return p


@pytest.fixture(scope="module")
def reference(spec_file, tmp_path_factory):
    """The rows of the sweep on a local cluster of one worker."""
    out = tmp_path_factory.mktemp("ref") / "sweep"
    assert run_cli("sweep", spec_file, "--out", out, "--workers", 1, "--no-progress") == 0
    t = store.read_rows(out)
    assert t.num_rows == N_RUNS and set(_keys(t).values()) == {1}
    return _canon(t)


class DaskProcesses:
    """A ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1 (ephemeral ports)."""

    def __init__(self, tmp):
        self.tmp = tmp
        self.file = tmp / "scheduler.json"
        self.procs = {}
        self.procs["scheduler"] = self._start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                              "--scheduler-file", self.file)
        deadline = time.monotonic() + HANG
        while not (self.file.is_file() and self.file.stat().st_size):
            assert self.procs["scheduler"].poll() is None, (tmp / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.05)
        time.sleep(0.05)
        self.address = json.loads(self.file.read_text())["address"]

    def _start(self, name, *args):
        """``dask scheduler|worker ARGS`` (as ``python -m dask``: the same CLI, this interpreter)."""
        kind = "scheduler" if name == "scheduler" else "worker"
        with open(self.tmp / f"{name}.log", "w") as log:
            return subprocess.Popen([sys.executable, "-m", "dask", kind, *map(str, args)], stdout=log, stderr=log)

    def worker(self, name):
        p = self._start(name, "--scheduler-file", self.file, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                        "--host", "127.0.0.1", "--name", name, "--death-timeout", "60")
        self.procs[name] = p
        return p

    def client(self):
        from distributed import Client

        return Client(self.address, timeout="60s")

    def worker_address(self, client, name):
        return client.run_on_scheduler(_names).get(name)

    def close(self):
        """Stop the workers, then the scheduler (a worker stopped after it may wait for it)."""
        order = [n for n in self.procs if n != "scheduler"] + ["scheduler"]
        for name in order:
            p = self.procs[name]
            if p.poll() is None:
                os.kill(p.pid, signal.SIGCONT)
                p.terminate()
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


@pytest.fixture
def dask_procs(tmp_path):
    d = DaskProcesses(tmp_path)
    try:
        yield d
    finally:
        d.close()


def _names(dask_scheduler):
    return {ws.name: addr for addr, ws in dask_scheduler.workers.items()}


def _processing(dask_scheduler):
    return {w: len(ws.processing) for w, ws in dask_scheduler.workers.items()}


# the scheduler runs _processing: pickle this module's functions by value (it cannot import it)
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _freeze_while_processing(procs, client, name, driver):
    """SIGSTOP worker ``name`` at a moment the scheduler shows it processing a task (retried
    until one holds); returns the number of tasks it holds frozen."""
    proc = procs.procs[name]
    deadline = time.monotonic() + HANG
    while True:
        assert time.monotonic() < deadline, "worker never got a task"
        assert driver.poll() is None, f"the sweep ended before worker {name} held a task: {driver.err()}"
        addr = procs.worker_address(client, name)
        if addr and client.run_on_scheduler(_processing).get(addr):
            os.kill(proc.pid, signal.SIGSTOP)
            time.sleep(0.1)                     # messages in flight land; the frozen worker answers none
            held = client.run_on_scheduler(_processing).get(addr, 0)
            if held:
                return held
            os.kill(proc.pid, signal.SIGCONT)
        time.sleep(0.005)


class Driver:
    """``pspm sweep SPEC --scheduler ADDRESS`` as a process of its own session (stdout, stderr
    to files)."""

    def __init__(self, spec_file, out, address, tmp):
        self.stdout, self.stderr = tmp / "driver.out", tmp / "driver.err"
        with open(self.stdout, "w") as o, open(self.stderr, "w") as e:
            self.proc = subprocess.Popen([sys.executable, "-m", "pspm", "sweep", str(spec_file), "--out", str(out),
                                          "--scheduler", address, "--no-progress"], stdout=o, stderr=e,
                                         start_new_session=True)
        self.pid = self.proc.pid

    def poll(self):
        return self.proc.poll()

    def wait(self, timeout):
        return self.proc.wait(timeout=timeout)

    def err(self):
        return self.stderr.read_text()

    def wait_for_line(self, start):
        """Wait until the driver printed a line starting with ``start`` (it then submits)."""
        deadline = time.monotonic() + HANG
        while not any(line.startswith(start) for line in self.stdout.read_text().splitlines()):
            assert self.proc.poll() is None, f"the sweep ended early: {self.err()}"
            assert time.monotonic() < deadline, f"no {start!r} line"
            time.sleep(0.002)


def _wait_workers(client, n):
    client.wait_for_workers(n, timeout=HANG)


def test_local_two_workers_give_the_same_rows(spec_file, reference, tmp_path):
    out = tmp_path / "two"
    assert run_cli("sweep", spec_file, "--out", out, "--workers", 2, "--no-progress") == 0
    assert _canon(store.read_rows(out)) == reference
    saved = json.loads((out / "spec.json").read_text())
    assert saved["spec"]["runs"] == N_RUNS and saved["base_config"]["duration"] == 2.0


def test_rows_are_the_run_of_each_resolved_config(reference):
    """A row equals run_point of the config resolved directly from the SPEC's keys (not the diff
    shipped to the worker)."""
    import tomllib

    from pspm.scenarios import resolve
    from pspm.sweep.points import run_point
    from pspm.sweep.spec import parse_spec

    spec = parse_spec(tomllib.loads(SPEC))
    for row in (reference[0], reference[17], reference[-1]):
        r = dict(row)
        cfg = resolve("stabilize", [("duration", 2.0), ("network.delay.max", r["network.delay.max"]),
                                    ("network.loss", r["network.loss"]),
                                    ("pspm.enabled", r["method"] == "pspm")], seed=r["seed"])
        want = run_point(cfg, r["method"], spec.metrics)
        assert {k: r[k] for k in want} == {k: (None if isinstance(v, float) and math.isnan(v) else v)
                                          for k, v in want.items()}


def test_scheduler_and_two_worker_processes_give_the_local_rows(dask_procs, spec_file, reference, tmp_path, capsys):
    dask_procs.worker("a")
    dask_procs.worker("b")
    with dask_procs.client() as c:
        _wait_workers(c, 2)
    out = tmp_path / "cluster"
    rc = run_cli("sweep", spec_file, "--out", out, "--scheduler", dask_procs.address, "--no-progress")
    assert rc == 0, capsys.readouterr().err
    assert "dashboard:" in capsys.readouterr().out
    assert _canon(store.read_rows(out)) == reference


def test_worker_killed_mid_sweep_its_tasks_rerun_and_rows_complete(dask_procs, spec_file, reference, tmp_path):
    dask_procs.worker("a")
    dask_procs.worker("b")
    out = tmp_path / "killed"
    with dask_procs.client() as c:
        _wait_workers(c, 2)
        drv = Driver(spec_file, out, dask_procs.address, tmp_path)
        drv.wait_for_line("warm-up:")
        held = _freeze_while_processing(dask_procs, c, "b", drv)
        assert held >= 1
        os.kill(dask_procs.procs["b"].pid, signal.SIGKILL)
        rc = drv.wait(timeout=HANG)
    assert rc == 0, drv.err()
    t = store.read_rows(out)
    assert set(_keys(t).values()) == {1}
    assert _canon(t) == reference


def test_resume_after_sigkill_runs_each_missing_run_once(dask_procs, spec_file, reference, tmp_path):
    dask_procs.worker("a")
    dask_procs.worker("b")
    out = tmp_path / "resumed"
    with dask_procs.client() as c:
        _wait_workers(c, 2)
        drv = Driver(spec_file, out, dask_procs.address, tmp_path)
        drv.wait_for_line("warm-up:")
        _freeze_while_processing(dask_procs, c, "b", drv)       # the sweep cannot finish now
        deadline = time.monotonic() + HANG
        while not store.chunk_paths(out):
            assert time.monotonic() < deadline and drv.poll() is None, \
                f"no chunk written: {drv.stdout.read_text()[-2000:]} {drv.err()[-3000:]}"
            time.sleep(0.01)
        os.killpg(drv.pid, signal.SIGKILL)
        drv.wait(timeout=HANG)
    os.kill(dask_procs.procs["b"].pid, signal.SIGKILL)
    before = store.done_keys(out)
    chunks_before = set(store.chunk_paths(out))
    assert 0 < len(before) < N_RUNS and set(before.values()) == {1}
    assert run_cli("sweep", spec_file, "--out", out, "--resume", "--workers", 1, "--no-progress") == 0
    t = store.read_rows(out)
    assert set(_keys(t).values()) == {1} and _canon(t) == reference
    import pyarrow as pa
    import pyarrow.parquet as pq

    new = pa.concat_tables([pq.read_table(p) for p in store.chunk_paths(out) if p not in chunks_before])
    assert new.num_rows == N_RUNS - len(before)
    assert not set(_keys(new)) & set(before)
    # resuming a complete sweep runs nothing
    assert run_cli("sweep", spec_file, "--out", out, "--resume", "--no-progress") == 0
    assert store.read_rows(out).num_rows == N_RUNS


def test_plot_writes_a_map_per_metric(reference, spec_file, tmp_path, capsys):
    out = tmp_path / "plotted"
    assert run_cli("sweep", spec_file, "--out", out, "--workers", 1, "--no-progress") == 0
    capsys.readouterr()
    assert run_cli("sweep", "plot", out) == 0
    paths = capsys.readouterr().out.split()
    names = sorted(os.path.basename(p) for p in paths)
    assert names == sorted(f"{m}.png" for m in ("stable", "passivity_margin", "tracking_rms", "settling_time"))
    for p in paths:
        assert open(p, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    assert run_cli("sweep", "plot", out, "--x", "network.loss", "--y", "network.delay.max", "--metric", "events1",
                   "--method", "pd", "--out", tmp_path / "figs") == 0
    assert (tmp_path / "figs" / "events1.png").is_file()
    for bad, key in ((["--x", "nope"], "nope"), (["--metric", "joy"], "joy"), (["--method", "xyz"], "xyz"),
                     (["--largest", "network.loss"], "--largest")):
        capsys.readouterr()
        assert run_cli("sweep", "plot", out, *bad) == 2
        err = capsys.readouterr().err
        assert key in err and len(err.splitlines()) == 1


def test_bench_sweep_json(capsys):
    assert run_cli("bench", "--sweep", "--runs", 6, "--duration", 0.5, "--workers", 1, "--json") == 0
    r = json.loads(capsys.readouterr().out)["sweep"]
    assert r["runs"] == 6 and r["simulated_seconds"] == pytest.approx(3.0) and r["workers"] == 1
    assert r["wall_seconds"] > 0 and 0 < r["parallel_efficiency"] and r["run_seconds_serial"] > 0


FOLDED_SPEC = """
scenario = "stabilize"
methods = ["pspm", "pd", "tdpa", "wave", "tank"]
seeds = 1
samples = 3
batch = 2
[set]
duration = 2.0
"tdpa.reflection" = true
[axes]
"network.delay.max" = [0.3, 1.2]
"network.loss" = { lo = 0.0, hi = 0.2, dist = "uniform" }
"""


def test_folded_rows_of_every_method_are_the_same_on_one_and_two_workers(tmp_path):
    """The default metrics (folded in the loop, no logs), the five methods of pspm compare: the
    same rows on 1 and 2 workers, and each equal to its logged run's metrics."""
    from pspm.sweep.points import folds, run_point
    from pspm.sweep.spec import apply_diff, load_spec

    p = tmp_path / "folded.toml"
    p.write_text(FOLDED_SPEC)
    spec = load_spec(p)
    base = spec.base_config()
    assert all(folds(apply_diff(base, r.diff), spec.metrics) for r in spec.runs(base))
    rows = []
    for w in (1, 2):
        out = tmp_path / f"w{w}"
        assert run_cli("sweep", p, "--out", out, "--workers", w, "--no-progress") == 0
        rows.append(_canon(store.read_rows(out)))
    assert rows[0] == rows[1] and len(rows[0]) == 2 * 3 * 5
    t = store.read_rows(tmp_path / "w1").to_pylist()
    runs = {(r.point, r.seed_index, r.method): r for r in spec.runs(base)}
    for row in t[::7]:
        r = runs[(row["point"], row["seed_index"], row["method"])]
        logged = run_point(apply_diff(base, r.diff), r.method, spec.metrics, criteria=spec.criteria, folded=False)
        for k, v in logged.items():
            assert row[k] == pytest.approx(v, rel=1e-9, abs=1e-12, nan_ok=True), (row["method"], k)


def test_a_bad_run_found_while_the_cluster_starts_writes_nothing(tmp_path, capsys, monkeypatch):
    """A large sweep is validated while its cluster starts: a bad run late in it is still one
    line, exit 2, nothing written (the cluster closed)."""
    from pspm.sweep import cluster

    monkeypatch.setattr(cluster, "OVERLAP_RUNS", 10)
    p = tmp_path / "bad.toml"
    p.write_text("scenario = 'contact'\nsamples = 20\n[set]\nduration = 0.5\n[axes]\n"
                 "'master.K' = [50.0, -1.0]\n'network.loss' = { lo = 0.0, hi = 0.2, dist = 'uniform' }\n")
    out = tmp_path / "out"
    rc = run_cli("sweep", p, "--out", out, "--workers", 1, "--no-progress")
    err = capsys.readouterr().err
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "point 20" in err and "master.K: must be > 0" in err
    assert not out.exists()
