"""Compile the specialisations a batch of runs needs in parallel processes, before the batch runs.

numba compiles a specialisation of a compiled driver (the loop ``engine._ticks``, one per coupling
method and mode; the servo-rate wall's ``wall.wall_ticks``; a MuJoCo VE's device chunks) the first
time a run needs it on a machine, one after the other in the one process: ``pspm compare``'s
methods, ``pspm reproduce``'s steps.  ``compile_due(items)`` finds the specialisations the runs of
``items`` ((cfg, method) pairs) must compile (``sim.jitcache.must_compile``: numba's cache index,
nothing compiled), and compiles them in up to ``workers`` processes at once (this one and fresh
interpreters that import pspm alone; numba's
``Dispatcher.compile`` of the signature the run's arguments have, which saves it to numba's
cache; a MuJoCo VE: a 50 ms run of its scene); the runs then load them from the cache.  The same
code, compiled once each: only the wall time changes, divided by the CPUs (on this project's
2-core machine, ``pspm compare contact`` after ``pspm run contact``: the three other methods'
specialisations, tdpa, wave and tank, compiled in two processes).  One due, or one CPU: nothing is done here (the run compiles it,
as before).  ``PSPM_COMPILE_PROCESSES=1`` turns it off.  May import numpy, numba, pspm.coupling,
pspm.sim and the standard library.
"""
import copy
import os
import pickle
import subprocess
import sys

#: the environment variable that caps the processes (1: compile in the run's own process)
ENV = "PSPM_COMPILE_PROCESSES"


def _driver(cfg, method, folded=False):
    """(kind, dispatcher, args) of the compiled driver a run of ``cfg`` with ``method`` calls; args
    None for a MuJoCo VE (its device chunks need the scene: told from the cache's index alone).
    ``folded``: the run folds its rows (``engine.run_metrics``, a sweep's; a haptic run's
    accumulators are a type of their own)."""
    if cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":
        from pspm.sim import device

        return "device", device.device_ticks, None
    if cfg["mode"] == "wall":
        from pspm.sim import wall
        from pspm.sim.run import method_of

        P, D = wall.build(cfg, method_of(cfg, method))
        return "wall", wall.wall_ticks, (P, D, True)
    from pspm.sim import engine
    from pspm.sim.run import prepare

    (md, ch, P), _ = prepare(cfg, method)
    A = None
    if folded:
        import numpy as np

        from pspm.sim.online import accumulators

        A = accumulators(md, np.zeros((2, 1), np.bool_), False, 0.25 * float(md.Ts))
    return "loop", engine._ticks, engine.loop_args(md, ch, P, A)


def _empty_index(dispatcher):
    """True if numba's cache holds no specialisation of ``dispatcher`` (its index file absent)."""
    if dispatcher.overloads:
        return False
    index = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if index is None:
        return False
    try:
        return not index._load_index()
    except Exception:                      # a numba without these internals: compile in the run
        return False


def due(items):
    """The runs of ``items`` ((cfg, method) pairs, or (cfg, method, folded): ``_driver``) whose
    specialisation must compile, one per specialisation: a list of the same items."""
    from pspm.sim import jitcache

    seen, out = set(), []
    for item in items:
        kind, disp, args = _driver(*item)
        if args is None:
            key, need = (kind,), _empty_index(disp)
        else:
            key = (kind, *(disp.typeof_pyval(a) for a in args))
            need = jitcache.must_compile(disp, args)
        if key not in seen:
            seen.add(key)
            if need:
                out.append(item)
    return out


def workers_for(n):
    """Processes for ``n`` compiles: at most the CPUs and ``PSPM_COMPILE_PROCESSES``."""
    cap = os.environ.get(ENV, "").strip()
    try:
        cap = int(cap) if cap else None
    except ValueError:
        raise ValueError(f"{ENV}: must be a whole number >= 1, got {cap!r}") from None
    if cap is not None and cap < 1:
        raise ValueError(f"{ENV}: must be a whole number >= 1, got {cap}")
    w = min(n, os.cpu_count() or 1)
    return w if cap is None else min(w, cap)


def _compile_one(cfg, method, folded=False):
    """In a worker: compile (or load) the specialisation the run needs."""
    kind, disp, args = _driver(cfg, method, folded)
    if args is None:                       # the MuJoCo VE's device chunks: a short run of the scene
        from pspm.sim.mujoco_ve import simulate

        short = copy.deepcopy(cfg)
        short["duration"] = min(float(cfg["duration"]), 0.05)
        simulate(short)
    else:
        disp.compile(tuple(disp.typeof_pyval(a) for a in args))


def _worker():
    """A worker process's main: compile each pickled (cfg, method) of stdin in turn."""
    for item in pickle.load(sys.stdin.buffer):
        _compile_one(*item)


#: a worker's command: a fresh interpreter that imports pspm alone (never the caller's ``__main__``,
#: as multiprocessing's spawn would: a user's script without a main guard would run again)
WORKER = "from pspm.sim.precompile import _worker; _worker()"


def compile_due(items, announce=True, least=2, progress=None, here=True):
    """Compile the specialisations the runs of ``items`` must compile, in parallel processes when
    there are ``least`` or more (and as many CPUs); returns how many were compiled so (0: none, or
    left to the runs).  ``announce``: say so first (``sim.jitcache``), with the wall time
    estimated; ``progress(n, workers)``: called before the compiles start; ``here``: this process
    is one of the workers (False: fresh interpreters only).  A worker that fails
    is not an error here: the run then compiles its specialisation itself (and says why if it
    cannot)."""
    todo = due(items)
    w = workers_for(len(todo))
    if len(todo) < max(1, least) or w < min(2, least):
        return 0
    from pspm.sim import jitcache

    if progress is not None:
        progress(len(todo), w)
    if announce and not jitcache.told():    # each worker's first compile, then its others
        from pspm.sim import engine

        first = jitcache.SECONDS["loop"] if _empty_index(engine._ticks) else jitcache.SECONDS["method"]
        jitcache.announce(first + jitcache.SECONDS["method"] * (-(-len(todo) // w) - 1))
    procs = []
    for i in range(1 if here else 0, w):                # round robin: worker i compiles todo[i], todo[i + w], ...
        p = subprocess.Popen([sys.executable, "-c", WORKER], stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        procs.append(p)
        try:
            p.stdin.write(pickle.dumps(todo[i::w]))
            p.stdin.close()
        except OSError:                    # pragma: no cover  (the worker died at start: the runs compile)
            pass
    try:
        with jitcache.showing(lambda line: None):     # announced above: the drivers' notices unsaid
            for item in (todo[0::w] if here else ()):   # ... and this one todo[0], todo[w], ...
                _compile_one(*item)
        for p in procs:
            p.wait()
    finally:
        for p in procs:                    # interrupted: no worker outlives the caller
            if p.poll() is None:
                p.kill()
                p.wait()
    return len(todo)
