"""The fan-out of a sweep on dask.distributed: ``run_sweep``.

Order of work: validate every run's config (nothing is written when one is bad, and no worker
started; a sweep of ``OVERLAP_RUNS`` runs or more is validated while the cluster starts, which a
bad run then closes); start a local cluster (``workers`` processes, one thread each) or connect
to an existing scheduler; warm the numba core in every worker (the ``WarmUp`` worker plugin, also run by workers
that join or restart later); submit the runs in batches (many runs per task); write each
finished batch as a Parquet chunk; report progress (tqdm: runs/s and ETA).

The numba cache: parallel cache writes can corrupt it, and a worker that imports a fresh copy
of the sources recompiles.  So each worker warms up under an exclusive file lock (one per copy
of the compiled engine's source, in the temporary directory): on a host, the first worker to
find the cache stale compiles and writes it alone, the others then load it.  Every worker must
run the same pspm sources as the driver (checked by a fingerprint of them), so that rows do not
depend on where they ran.

A run's row depends only on its spec and (point, seed index, method): never on the worker, the
batch or the order, so 1 worker, 2 workers and a cluster give the same rows (but ``wall_s``).
Dask reruns the tasks of a worker that dies; a chunk is written once per finished task by this
driver, so no run is recorded twice.
"""
import contextlib
import hashlib
import json
import logging
import math
import os
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from pspm.scenarios import ConfigError
from pspm.sweep import store
from pspm.sweep.points import run_point
from pspm.sweep.spec import apply_diff

try:
    from distributed import WorkerPlugin
except ImportError:           # the sweep extra is missing: run_sweep raises DependencyNotInstalled
    WorkerPlugin = object

try:
    import fcntl
except ImportError:           # not POSIX: no cross-process lock (warm-ups may then overlap)
    fcntl = None

#: simulated time of a warm-up run [s]
WARM_DURATION = 0.05
#: runs per task at most, when the SPEC's ``batch`` is 0; and tasks per worker at least
MAX_BATCH = 64
TASKS_PER_WORKER = 8
#: seconds to wait for a first worker of an existing scheduler
WORKER_TIMEOUT = 60
#: sweeps of at least this many runs are validated while the cluster starts
OVERLAP_RUNS = 2000


def sources_fingerprint():
    """(pspm version, digest of every pspm source file) of this process."""
    from pspm._version import __version__

    h = hashlib.sha256()
    root = Path(__file__).resolve().parent.parent
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return __version__, h.hexdigest()[:16]


def _lock_path():
    from pspm.sim import engine

    key = hashlib.sha256(str(Path(engine.__file__).resolve()).encode()).hexdigest()[:16]
    return Path(tempfile.gettempdir()) / f"pspm-numba-{key}.lock"


@contextlib.contextmanager
def _exclusive():
    if fcntl is None:
        yield
        return
    with open(_lock_path(), "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def warm(cfgs, metrics=("stable",)):
    """Run each ``(cfg, method)`` of ``cfgs`` once (short configs) under the warm-up lock, so this
    process loads, or compiles and caches alone, the numba core the sweep's runs use (the folded
    loop or the logged one: ``run_point`` with the sweep's ``metrics``).

    Returns
    -------
    dict
        ``seconds`` (the warm-up), ``compiled`` (True if numba compiled instead of loading its
        cache), ``pid``, ``fingerprint`` (``sources_fingerprint()``).
    """
    t0 = time.perf_counter()
    with _exclusive():
        for cfg, method in cfgs:
            run_point(cfg, method, metrics)
    from pspm.sim import engine

    misses = engine.cache_misses()
    return {"seconds": time.perf_counter() - t0, "compiled": bool(misses),
            "pid": os.getpid(), "fingerprint": sources_fingerprint()}


class WarmUp(WorkerPlugin):
    """Worker plugin: ``warm`` at the worker's start (also when it joins or restarts later)."""

    name = "pspm-sweep-warm-up"

    def __init__(self, cfgs, metrics=("stable",)):
        self.cfgs = cfgs
        self.metrics = tuple(metrics)

    def setup(self, worker):
        worker.pspm_warm_up = warm(self.cfgs, self.metrics)


def _worker_info(dask_worker):
    return getattr(dask_worker, "pspm_warm_up", None)


def run_batch(base, runs, metrics, criteria, axis_names):
    """The rows of a batch of runs (the task each worker runs).

    Parameters
    ----------
    base : dict
        The SPEC's base config (resolved); each run is ``apply_diff(base, run.diff)``.
    runs : sequence of pspm.sweep.spec.Run
    metrics : sequence of str
        Row metrics to keep.
    criteria : dict
        Criteria of the row metrics.
    axis_names : sequence of str
        The axes' column names, in the order of ``Run.values``.

    Returns
    -------
    list of dict
        One row per run: point, seed_index, seed, method, the axes, the metrics, ``wall_s`` [s]
        (the wall time of ``run_point``).
    """
    rows = []
    for r in runs:
        cfg = apply_diff(base, r.diff)
        t0 = time.perf_counter()
        m = run_point(cfg, r.method, metrics, criteria=criteria)
        wall = time.perf_counter() - t0
        rows.append({"point": r.point, "seed_index": r.seed_index, "seed": r.seed, "method": r.method,
                     **dict(zip(axis_names, r.values, strict=True)), **m, "wall_s": wall})
    return rows


@contextlib.contextmanager
def connect(*, workers=None, scheduler=None):
    """A ``distributed.Client``: of an existing scheduler, or of a local cluster of ``workers``
    single-threaded processes on loopback (default: the cores)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        with client:
            try:
                client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
            except TimeoutError:
                raise ConfigError(f"--scheduler {scheduler}: no worker joined within {WORKER_TIMEOUT} s") from None
            yield client
        return
    n = workers or os.cpu_count() or 1
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR) as cluster, \
            Client(cluster) as client:
        yield client


def dashboard_address(client):
    """The Dask dashboard's URL, or None when the scheduler serves none (no bokeh)."""
    if "dashboard" not in client.scheduler_info().get("services", {}):
        return None
    return client.dashboard_link


def _comparable(d):
    return json.loads(json.dumps({k: v for k, v in d.items() if k not in ("source", "description", "plot", "batch")}))


def check_resume(out, spec, base):
    """The runs already recorded in ``out`` (a Counter of keys) if it holds this sweep; else
    ``ConfigError``."""
    have = store.read_spec(out)
    if have is None:
        raise ConfigError(f"--resume: no sweep in {out} (no {store.SPEC_FILE})")
    new = {"spec": spec.to_dict(), "base_config": base}
    for k in ("spec", "base_config"):
        a, b = _comparable(have.get(k, {})), _comparable(new[k])
        if a != b:
            diff = sorted(q for q in set(a) | set(b) if a.get(q) != b.get(q))
            raise ConfigError(f"--resume: {out} holds another sweep ({k} differs in {', '.join(diff)})")
    return store.done_keys(out)


def batch_size(spec, n_runs, n_workers):
    """Runs per task: the SPEC's ``batch``, or enough tasks for ``TASKS_PER_WORKER`` per worker."""
    if spec.batch:
        return spec.batch
    return max(1, min(MAX_BATCH, math.ceil(n_runs / (TASKS_PER_WORKER * max(1, n_workers)))))


def run_sweep(spec, out, *, workers=None, scheduler=None, resume=False, progress=True, echo=print):
    """Run (or resume) a sweep into ``out``; returns a summary dict.

    Parameters
    ----------
    spec : pspm.sweep.spec.SweepSpec
    out : str or Path
        The sweep directory (see ``pspm.sweep.store``).
    workers : int, optional
        Processes of the local cluster (default: the cores); ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://HOST:PORT``).
    resume : bool
        Run only the runs ``out`` does not hold yet (``out`` must hold the same sweep).
    progress : bool
        Show a progress bar (stderr).
    echo : callable
        Prints the status lines.

    Returns
    -------
    dict
        ``runs`` (of the sweep), ``done_before``, ``ran``, ``wall_seconds`` (the fan-out: from the
        first submit to the last chunk), ``setup_seconds`` (validation, cluster, warm-up),
        ``workers``, ``batch``, ``dashboard``, ``warm_up`` (per worker).
    """
    store.require("distributed", "pyarrow", "tqdm")
    from distributed import as_completed
    from tqdm import tqdm

    t_start = time.perf_counter()
    out = Path(out)
    base = spec.base_config()
    if not resume and (store.read_spec(out) is not None or store.chunk_paths(out)):
        raise ConfigError(f"--out {out}: holds a sweep already (add --resume, or choose another directory)")
    done = check_resume(out, spec, base) if resume else Counter()
    summary = {"runs": spec.n_runs, "done_before": 0, "ran": 0, "wall_seconds": 0.0, "setup_seconds": 0.0,
               "workers": 0, "batch": 0, "dashboard": None, "warm_up": {}}

    def validated():
        """Every run's config resolved and validated (``ConfigError`` names the point)."""
        runs = list(spec.runs(base))
        pending = [r for r in runs if (r.point, r.seed_index, r.method) not in done]
        summary["done_before"] = len(runs) - len(pending)
        echo(f"sweep {Path(spec.source).name}: {spec.n_points} points x {spec.seeds} seeds x {len(spec.methods)} "
             f"methods = {len(runs)} runs ({summary['done_before']} done, {len(pending)} to run) -> {out}")
        return pending

    # A large sweep is validated while the cluster starts (a thread: starting it is mostly waiting
    # for its processes); a bad run then closes the cluster before anything is written.  A small
    # one, or a resume, is validated before any worker starts.
    overlap = spec.n_runs >= OVERLAP_RUNS and not resume
    pending = None if overlap else validated()
    if pending is not None and not pending:
        return summary
    with contextlib.ExitStack() as stack:
        if overlap:
            from concurrent.futures import ThreadPoolExecutor

            validating = stack.enter_context(ThreadPoolExecutor(1)).submit(validated)
        client = stack.enter_context(connect(workers=workers, scheduler=scheduler))
        if overlap:
            pending = validating.result()
            if not pending:
                return summary
        (out / store.ROWS).mkdir(parents=True, exist_ok=True)
        store.remove_partial(out)
        store.write_spec(out, spec, base)
        summary["dashboard"] = dashboard_address(client)
        echo(f"dashboard: {summary['dashboard'] or 'not served (install bokeh for the Dask dashboard)'}")
        warm_cfgs = {}
        for r in pending:                     # a short run of each method, its own config
            if r.method not in warm_cfgs:
                warm_cfgs[r.method] = apply_diff(base, r.diff)
                warm_cfgs[r.method]["duration"] = WARM_DURATION
        client.register_plugin(WarmUp([(c, m) for m, c in warm_cfgs.items()], spec.metrics))
        info = {w: i for w, i in client.run(_worker_info).items()}
        mine = sources_fingerprint()
        for w, i in info.items():
            if i is None:
                raise RuntimeError(f"worker {w} did not warm up")
            if tuple(i["fingerprint"]) != mine:
                raise ConfigError(f"worker {w} runs other pspm sources ({i['fingerprint']}) than this one ({mine})")
        summary["warm_up"] = {w: {"seconds": i["seconds"], "compiled": i["compiled"]} for w, i in info.items()}
        summary["workers"] = len(info)
        compiled = sum(i["compiled"] for i in info.values())
        echo(f"warm-up: {len(info)} workers; the numba core compiled (and cached) by {compiled}, loaded from the "
             f"cache by {len(info) - compiled}; {max(i['seconds'] for i in info.values()):.1f} s at most")
        size = summary["batch"] = batch_size(spec, len(pending), len(info))
        names = [a.name for a in spec.axes]
        index = store.next_chunk_index(out)
        t0 = time.perf_counter()
        summary["setup_seconds"] = t0 - t_start
        futures = [client.submit(run_batch, base, pending[i:i + size], spec.metrics, spec.criteria, names,
                                 pure=False, retries=2) for i in range(0, len(pending), size)]
        with tqdm(total=summary["runs"], initial=summary["done_before"], unit="run", file=sys.stderr,
                  disable=not progress, mininterval=0.5, smoothing=0.1, dynamic_ncols=True) as bar:
            for fut in as_completed(futures):
                rows = fut.result()
                store.write_chunk(out, rows, spec, index)
                index += 1
                summary["ran"] += len(rows)
                bar.update(len(rows))
                fut.release()
        summary["wall_seconds"] = time.perf_counter() - t0
    rate = summary["ran"] / max(summary["wall_seconds"], 1e-9)
    echo(f"{summary['ran']} runs in {summary['wall_seconds']:.1f} s ({rate:.1f} runs/s) on {summary['workers']} "
         f"workers, {size} runs per task -> {out / store.ROWS}")
    return summary
