"""pspm's compiled functions called only from compiled code get lean code libraries
(``pspm.core.inlining``): optimised per function and linked into their callers, no machine code of
their own; the callers' results are unchanged (``test_pspm_identical``).  Guards the compile time
(issue 22) against a numba upgrade or a decorator that loses ``INTERNAL``.

The probe functions are compiled here, uncached, in a module named ``pspm.*`` (the patch's scope),
so that a numba cache written by another version of pspm cannot stand in for them (numba's cache
key holds the function's source, not its decorator's options)."""
import sys
import types

import numpy as np
from numba import njit

from pspm.core import inlining
from pspm.coupling import pspm as m_pspm

_PROBE = '''
def leaf(x, out):
    for i in range(x.shape[0]):
        out[i] = 2.0 * x[i] + 1.0

def mid(x, out):
    leaf(x, out)
    return out[0]
'''


def _module(name, source, **names):
    """A module ``name`` of ``source`` (registered, so numba sees its name)."""
    mod = types.ModuleType(name)
    mod.__dict__.update(names)
    sys.modules[name] = mod
    exec(compile(source, f"<{name}>", "exec"), mod.__dict__)
    return mod


def _probe():
    g = _module("pspm._inlining_probe", _PROBE)
    g.leaf = njit(error_model="numpy", _nrt=False, **inlining.INTERNAL)(g.leaf)
    g.mid = njit(error_model="numpy", _nrt=False, **inlining.INTERNAL)(g.mid)
    t = _module("pspm._inlining_top", "def top(x, out):\n    return mid(x, out) + out[-1]\n", mid=g.mid)
    return g.leaf, g.mid, njit(error_model="numpy")(t.top)


def test_the_patches_are_installed():
    assert inlining.INSTALLED and inlining.LEAN
    # the coupling hooks are compiled for compiled callers only
    for k, v in inlining.INTERNAL.items():
        assert m_pspm.init.targetoptions[k] == v and m_pspm.on_tick.targetoptions[k] == v


def test_internal_functions_are_lean_and_their_caller_runs_them():
    leaf, mid, top = _probe()
    x, out = np.array([1.0, 2.0, 3.0]), np.zeros(3)
    assert top(x, out) == 3.0 + 7.0                   # leaf's code ran inside top's machine code
    np.testing.assert_array_equal(out, [3.0, 5.0, 7.0])
    for f in (leaf, mid):
        (cres,) = f.overloads.values()
        assert getattr(cres.library, "_pspm_lean", False), f
        # no machine code of its own: its symbol is not in numba's execution engine
        assert cres.library.get_pointer_to_function(cres.fndesc.mangled_name) == 0
        # cached as LLVM bitcode for linking, not as object code
        name, kind, data = cres.library.serialize_using_object_code()
        assert kind == "pspm-lean" and data[:2] == b"BC"
    (ct,) = top.overloads.values()
    assert not getattr(ct.library, "_pspm_lean", False)
    assert ct.library.get_pointer_to_function(ct.fndesc.llvm_cpython_wrapper_name) != 0


def test_a_lean_library_comes_back_from_its_bitcode_and_links():
    leaf, mid, top = _probe()
    top(np.ones(2), np.zeros(2))
    (cres,) = mid.overloads.values()
    state = cres.library.serialize_using_object_code()
    lib = cres.library.codegen.unserialize_library(state)
    assert getattr(lib, "_pspm_lean", False)
    assert any(fn.name == cres.fndesc.mangled_name for fn in lib._get_module_for_linking().functions)


def test_a_function_called_from_python_is_not_lean():
    from pspm.core import pspm as core

    out = np.zeros(1)
    core.project(np.array([1.0]), np.array([0.0]), np.array([1.0]), 0.5, out)
    assert core.project.overloads
    assert not any(getattr(c.library, "_pspm_lean", False) for c in core.project.overloads.values())


LOCK_CHILD = """
import sys
sys.path.insert(0, {dir!r})
import pspm.core.inlining  # (the cache lock)
pspm.core.inlining.LOCK_WAIT = {wait}
from tiny import f
print("start", flush=True)
print(f({arg}), flush=True)
"""


def test_a_cache_save_waits_for_the_lock_and_keeps_every_entry(tmp_path):
    """While another process holds ``<index>.lock`` a compile's save waits (a load does not); after
    it, the index holds both specialisations, each naming its own data file (numba alone would
    pick a data file number without looking)."""
    import fcntl
    import os
    import pickle
    import subprocess
    import sys
    import time

    assert inlining.CACHE_LOCK
    (tmp_path / "tiny.py").write_text("from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    run = lambda arg: subprocess.Popen([sys.executable, "-c", LOCK_CHILD.format(dir=str(tmp_path), arg=arg,
                                                                                wait=60.0)],
                                       env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    p = run("1.5")
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0 and out.split() == ["start", "2.5"], err
    (index,) = (tmp_path / "cache").rglob("*.nbi")
    fd = os.open(f"{index}.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        p = run("1")
        assert p.stdout.readline().strip() == "start"
        time.sleep(2.0)                      # the int compile is done long before; its save waits
        assert p.poll() is None
        q = run("1.5")                       # a load of the cached float specialisation: no wait
        out, err = q.communicate(timeout=300)
        assert q.returncode == 0 and out.split() == ["start", "2.5"], err
        assert p.poll() is None
    finally:
        os.close(fd)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0 and out.split() == ["2"], err
    with open(index, "rb") as fh:
        pickle.load(fh)
        _, overloads = pickle.loads(fh.read())
    assert len(overloads) == 2 and len(set(overloads.values())) == 2


def test_a_cache_save_behind_a_stopped_holder_gives_up_and_the_run_goes_on(tmp_path):
    """A holder of ``<index>.lock`` that never lets go (a SIGSTOPped Dask worker in the middle of
    its save): a compile's save waits ``LOCK_WAIT`` and then leaves its entry unsaved; the run
    returns its result, and the index keeps only what it had."""
    import fcntl
    import os
    import pickle
    import subprocess
    import sys

    (tmp_path / "tiny.py").write_text("from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    run = lambda arg, wait: subprocess.run([sys.executable, "-c", LOCK_CHILD.format(dir=str(tmp_path), arg=arg,
                                                                                     wait=wait)],
                                           env=env, capture_output=True, text=True, timeout=300)
    p = run("1.5", 60.0)
    assert p.returncode == 0 and p.stdout.split() == ["start", "2.5"], p.stderr
    (index,) = (tmp_path / "cache").rglob("*.nbi")
    fd = os.open(f"{index}.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)       # held for the whole of the next run
        p = run("1", 0.3)
        assert p.returncode == 0 and p.stdout.split() == ["start", "2"], p.stderr
    finally:
        os.close(fd)
    with open(index, "rb") as fh:
        pickle.load(fh)
        _, overloads = pickle.loads(fh.read())
    assert len(overloads) == 1                # the int specialisation was not saved
