"""Small compiled helpers of the coupling methods.

The hooks take whole records (``Model``, ``State``).  A numba function holds a reference to
every array of every record it is given, an atomic increment and decrement each, per call or
per inlined use, which LLVM removes only in simple control flow: with a few hooks per tick and
records of tens of arrays, counting references took 70 % of the loop's time.  So the hooks
(``hook``), like the simulator's tick loop that calls them (``engine._ticks``: it only uses arrays
allocated before it starts), are compiled without the reference-counting runtime.  They are
plain calls, not inlined into the loop by numba (that cost minutes of compile), and LLVM inlines
them there (``pspm.core.inlining``).  A hook therefore never allocates nor returns an array,
copies with ``copy`` (a slice assignment allocates a temporary) and compiles with
``error_model="numpy"`` (``/`` cannot raise); its small parts (``part``) are inlined into it.
What runs rarely (an event) is a plain compiled function (``rare``); a method's ``make_state``
allocates in Python (numpy), which compiles nothing.
"""
import warnings

from numba import njit

from pspm.core.inlining import INTERNAL
from numba.core.errors import NumbaIRAssumptionWarning

# numba's pedantic SSA check flags a variable assigned in both branches of an inlined hook (e.g.
# ``e = 0.0; if ...: e = ...``): a note for numba's developers, not a problem of the code
warnings.filterwarnings("ignore", category=NumbaIRAssumptionWarning)

#: the decorator of the per-tick hooks of a coupling method (no allocation, no array returned; only
#: called from compiled code, whose machine code they are inlined into: ``core.inlining.INTERNAL``)
hook = njit(cache=True, error_model="numpy", _nrt=False, **INTERNAL)
#: a plain compiled function, for what allocates or runs rarely
rare = njit(cache=True, error_model="numpy")
#: a small part of the hooks, inlined into them (numba's inlining costs compile time in proportion
#: to what it inlines into); also what returns views of its arguments (a record of them), which
#: must be reference-counted where its caller counts
part = njit(cache=True, error_model="numpy", inline="always")


@njit(cache=True, error_model="numpy", _nrt=False)
def copy(dst, src):
    """dst[i] = src[i] for the n entries of two (n,) arrays."""
    for i in range(dst.shape[0]):
        dst[i] = src[i]
