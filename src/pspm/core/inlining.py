"""pspm's compiled functions are inlined by LLVM into their compiled callers.

The simulator's tick loop calls the coupling methods' hooks, the plant's and the hand's steps as
plain compiled calls (numba inlining them into the loop's IR cost minutes of compile: the loop's
type inference grows faster than its size).  A call passes every array of every record it is
given as separate arguments, hundreds for ``(md, P, S)``, and LLVM's own inliner leaves the large
callees (a hook with the side controller inside) as calls: the warm loop ran 1.5-3 times slower.
So each pspm function linked into a caller is marked ``alwaysinline``: LLVM inlines it there, and
the machine code is the loop with everything inlined, as before, for a fraction of the compile.

Applied once, at import, to numba's CPU code library (its ``_get_module_for_linking``, numba's
hook for linking a compiled function into another); only functions of pspm's own modules (numba's
mangled names ``_ZN4pspm...``) are marked, not their Python wrappers nor numba's runtime.  Without
those numba internals, nothing is patched: the code stays correct, only slower.
"""

_PREFIX = "_ZN4pspm"


def _install():
    try:
        from numba.core import codegen
    except ImportError:                   # pragma: no cover
        return False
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


INSTALLED = _install()
