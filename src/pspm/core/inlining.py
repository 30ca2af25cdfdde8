"""pspm's compiled functions are inlined by LLVM into their compiled callers, and compiled once.

The simulator's tick loop calls the coupling methods' hooks, the plant's and the hand's steps as
plain compiled calls (numba inlining them into the loop's IR cost minutes of compile: the loop's
type inference grows faster than its size).  A call passes every array of every record it is
given as separate arguments, hundreds for ``(md, P, S)``, and LLVM's own inliner leaves the large
callees (a hook with the side controller inside) as calls: the warm loop ran 1.5-3 times slower.
So each pspm function linked into a caller is marked ``alwaysinline``: LLVM inlines it there, and
the machine code is the loop with everything inlined, as before, for a fraction of the compile.

**Lean libraries.**  numba gives every compiled function its own code library, optimises it as a
whole module (with the callees linked into it) and emits its machine code, then links it into
its caller, whose module is optimised and emitted again: on the tick loop's call chain (loop ->
hook -> side controller -> PSPM projection) the same code went through LLVM three or four
times, two thirds of LLVM's share of a cold compile.  A pspm function that is only ever called
from compiled code (``INTERNAL``: compiled without a Python wrapper, ``no_cpython_wrapper``) gets
a *lean* library: its functions are optimised one by one (numba's function passes, as always),
its callees linked in, and nothing more -- no module passes, no machine code.  It is cached as
LLVM bitcode for linking (``pspm-lean``), not as object code.  Only the functions called from
Python (the loop ``engine._ticks``, the side's ``device_ticks``, the core functions the tests and
the runtime call) are optimised as modules and emitted, with everything they call inlined.  A
lean function called from Python would have no code: none is (their decorators say so).

numba's cache key holds a function's source, not its decorator's options: after a function gains
or loses ``INTERNAL`` with its own file unchanged, clear the caches (``find src -name '*.nbi' -o
-name '*.nbc' | xargs rm -f``), as after any change to a callee in another file.  A stale entry of
the non-lean kind is harmless (the same code, emitted); a stale lean one under a function called
from Python would have no code.

**The cache under parallel compiles.**  numba's cache file of a function is not safe for two
processes saving two of its specialisations at once (``_install_cache_lock``): each save holds
a file lock beside the function's index (waiting ``LOCK_WAIT`` at most, then leaving the entry unsaved) and
writes its data before the index names it.

Applied once, at import, to numba's CPU code library (its ``_get_module_for_linking``, numba's
hook for linking a compiled function into another; ``finalize``; its cache serialisation) and
to numba's lowering pass (which creates the library); only functions of pspm's own modules (numba's
mangled names ``_ZN4pspm...``, module names ``pspm.``) are concerned, not their Python wrappers
nor numba's runtime.  Without those numba internals nothing is patched: the code stays correct,
only slower to compile or to run.
"""

import os
import time

_PREFIX = "_ZN4pspm"
_LEAN = "pspm-lean"

#: a cache save waits this long at most for another process's save [s]; then it leaves its
#: compile uncached (a SIGSTOPped or stuck holder must never hold up a run: a frozen Dask
#: worker's save held every other worker's for good)
LOCK_WAIT = 10.0

#: the decorator options of a pspm function only ever called from compiled code
INTERNAL = dict(no_cpython_wrapper=True, no_cfunc_wrapper=True)


def _install_alwaysinline(codegen):
    lib = getattr(codegen, "CPUCodeLibrary", None)
    orig = getattr(lib, "_get_module_for_linking", None)
    if orig is None or getattr(orig, "_pspm_inlines", False):
        return orig is not None

    def _get_module_for_linking(self):
        mod = orig(self)
        for fn in mod.functions:
            if not fn.is_declaration and fn.name.startswith(_PREFIX) and "alwaysinline" not in str(fn.attributes):
                try:
                    if "noinline" not in str(fn.attributes):
                        fn.add_function_attribute("alwaysinline")
                except Exception:          # pragma: no cover  (an llvmlite without it: plain calls)
                    return mod
        return mod

    _get_module_for_linking._pspm_inlines = True
    lib._get_module_for_linking = _get_module_for_linking
    return True


def _install_lean(codegen, typed_passes):
    lib = getattr(codegen, "CPUCodeLibrary", None)
    low = getattr(typed_passes, "BaseNativeLowering", None)
    needed = ("finalize", "serialize_using_object_code", "_unserialize", "_linking_libraries")
    if lib is None or low is None or not all(hasattr(lib, a) or a == "_linking_libraries" for a in needed):
        return False                        # pragma: no cover
    if getattr(lib.finalize, "_pspm_lean", False):
        return True
    orig_finalize, orig_serialize, orig_unserialize = lib.finalize, lib.serialize_using_object_code, lib._unserialize
    orig_run = low.run_pass

    def finalize(self):
        if not getattr(self, "_pspm_lean", False):
            return orig_finalize(self)
        self._raise_if_finalized()
        seen = set()
        for library in self._linking_libraries:
            if library not in seen:
                self._reload_init.update(library._reload_init)
                seen.add(library)
                self._final_module.link_in(library._get_module_for_linking(), preserve=True)
        self._finalize_dynamic_globals()
        self._finalized = True

    def serialize_using_object_code(self):
        if not getattr(self, "_pspm_lean", False):
            return orig_serialize(self)
        self._ensure_finalized()
        return (self.name, _LEAN, self._final_module.as_bitcode())

    def _unserialize(cls, cg, state):
        name, kind, data = state
        if kind != _LEAN:
            return orig_unserialize.__func__(cls, cg, state)
        from llvmlite import binding as ll
        self = cg.create_library(name)
        self._pspm_lean = True
        self._final_module = ll.parse_bitcode(data)
        self._finalize_dynamic_globals()
        self._finalized = True
        return self

    def run_pass(self, state):
        if state.library is None and state.flags.no_cpython_wrapper and \
                str(getattr(state.func_id, "modname", "")).startswith("pspm."):
            library = state.targetctx.codegen().create_library(state.func_id.func_qualname)
            library.enable_object_caching()
            library._pspm_lean = True
            state.library = library
        return orig_run(self, state)

    jit = getattr(codegen, "JITCPUCodegen", None)
    orig_set_env = getattr(jit, "set_env", None)

    def set_env(self, env_name, env):
        # a lean library is not in the execution engine: its environment's global has no address
        # (as for a callee's copy inside a caller loaded from the cache, numba's own case)
        if self._engine.get_global_value_address(env_name) == 0:
            return
        orig_set_env(self, env_name, env)

    orig_optimize = lib._optimize_final_module

    def _optimize_final_module(self):
        # numba runs a cheap module pipeline before the full one so that reference-counting
        # operations meet in one function for its pruning pass; pspm's compiled code counts no
        # references (``_nrt=False``, or nothing allocated): one pipeline, the full one
        mod = self._final_module
        names = [fn.name for fn in mod.functions]
        if not any(n.startswith(_PREFIX) for n in names) or any(n.startswith("NRT_") for n in names):
            return orig_optimize(self)
        mpm, mpb = self._codegen._module_pass_manager()
        with self._recorded_timings.record("Module passes (full optimization)", mpb):
            mpm.run(mod, mpb)

    if orig_set_env is None:
        return False                        # pragma: no cover
    lib._optimize_final_module = _optimize_final_module
    finalize._pspm_lean = True
    jit.set_env = set_env
    lib.finalize = finalize
    lib.serialize_using_object_code = serialize_using_object_code
    lib._unserialize = classmethod(_unserialize)
    low.run_pass = run_pass
    return True


def _install_cache_lock(caching):
    """numba's cache file of a function (``IndexDataCacheFile``) saves an entry as: read the
    index, take the first free data file number, write the index, write the data.  Two processes
    saving two specialisations of one function at once (``pspm compare``'s and ``pspm
    reproduce``'s compiles in parallel, a sweep's workers) can take the same number: one index
    entry is lost, or an entry is left naming the other specialisation's data.  Here a save holds
    an exclusive ``flock`` on ``<index>.lock`` beside the index, and writes the data before the
    index names it: a load (numba's own, no lock: a stopped process never holds up a reader) finds
    only whole entries.  A save waits ``LOCK_WAIT`` seconds at most: past that it saves nothing
    (the compile is kept in the process, and compiled again by the next one), never waiting on a
    holder that was stopped with the lock.  Without ``fcntl`` or these numba internals nothing is patched."""
    try:
        import fcntl
    except ImportError:                   # pragma: no cover
        return False
    cls = getattr(caching, "IndexDataCacheFile", None)
    need = ("save", "_load_index", "_save_index", "_save_data", "_data_name")
    if cls is None or not all(hasattr(cls, a) for a in need):
        return False                      # pragma: no cover
    if getattr(cls.save, "_pspm_locked", False):
        return True
    orig_save = cls.save

    def save(self, key, data):
        path = getattr(self, "_index_path", None)
        try:
            fd = os.open(f"{path}.lock", os.O_RDWR | os.O_CREAT, 0o666) if path else -1
        except OSError:                   # an unwritable cache directory: numba's own behaviour
            fd = -1
        if fd < 0:
            return orig_save(self, key, data)
        try:
            deadline = time.monotonic() + LOCK_WAIT
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() >= deadline:
                        return None       # the holder is stopped or stuck: this compile stays uncached
                    time.sleep(0.005)
            overloads = self._load_index()
            name = overloads.get(key)
            if name is not None:          # the same specialisation again: its file rewritten whole
                self._save_data(name, data)
                return None
            used, i = set(overloads.values()), 1
            while self._data_name(i) in used:
                i += 1
            name = self._data_name(i)
            self._save_data(name, data)   # the data first, then the index that names it
            overloads[key] = name
            self._save_index(overloads)
            return None
        finally:
            os.close(fd)                  # closing releases the lock

    save._pspm_locked = True
    cls.save = save
    return True


def _install():
    try:
        from numba.core import caching, codegen, typed_passes
    except ImportError:                   # pragma: no cover
        return False, False, False
    return (_install_alwaysinline(codegen), _install_lean(codegen, typed_passes),
            _install_cache_lock(caching))


INSTALLED, LEAN, CACHE_LOCK = _install()
