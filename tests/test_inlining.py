"""pspm's compiled functions called only from compiled code get lean code libraries
(``pspm.core.inlining``): optimised per function and linked into their callers, no machine code of
their own; the callers' results are unchanged (``test_pspm_identical``).  Guards the compile time
(issue 22) against a numba upgrade or a decorator that loses ``INTERNAL``."""
import numpy as np
from numba import njit, typeof

from pspm.core import inlining
from pspm.coupling import pspm as m_pspm
from pspm.scenarios import resolve
from pspm.sim.model import build


@njit
def _drive(md, P, S, s, r):
    m_pspm.init(md, P, S, s, r)
    return S.vec[s, 0, 0]


def test_the_patches_are_installed():
    assert inlining.INSTALLED and inlining.LEAN


def test_a_hook_is_lean_and_its_caller_runs_it():
    cfg = resolve("contact")
    md, _, _ = build(cfg)
    P = m_pspm.params(cfg, md)
    S = m_pspm.make_state(md, P, np.array([4, 4], np.int64), False)
    r = np.array([0.0123])
    _drive(md, P, S, 1, r)
    # the hook ran inside its caller's machine code: Algorithm 1, line 1, ybar(0) = x(0)
    assert np.any(S.vec[1] == 0.0123)
    # the hook's compiled version for these arguments (other tests compile others)
    sig = tuple(typeof(a) for a in (md, P, S, 1, r))
    cres = m_pspm.init.overloads[sig]
    lib = cres.library
    assert getattr(lib, "_pspm_lean", False)
    # no machine code of its own: its symbol is not in numba's execution engine
    assert lib.get_pointer_to_function(cres.fndesc.mangled_name) == 0
    # ... while the caller, which Python calls, has its own
    (cd,) = _drive.overloads.values()
    assert not getattr(cd.library, "_pspm_lean", False)
    assert cd.library.get_pointer_to_function(cd.fndesc.llvm_cpython_wrapper_name) != 0


def test_a_function_called_from_python_is_not_lean():
    from pspm.core import pspm as core

    out = np.zeros(1)
    core.project(np.array([1.0]), np.array([0.0]), np.array([1.0]), 0.5, out)
    assert core.project.overloads
    assert not any(getattr(c.library, "_pspm_lean", False) for c in core.project.overloads.values())
