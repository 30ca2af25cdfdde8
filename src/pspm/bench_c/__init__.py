"""A plain C loop of the ``contact`` model (``contact_loop.c``) for ``pspm bench`` to compare the
compiled core against: compiled with the machine's C compiler when there is one.

Nothing in pspm runs it but the benchmark; it is not a second implementation of the algorithm.
May import nothing of pspm.
"""
import os
import shutil
import subprocess
import tempfile
from importlib import resources


def c_loop(seconds, repeat=5):
    """{"core_seconds", "simulated_seconds", "compiler", "flags"}: the best of ``repeat`` runs of
    the C loop over ``seconds`` simulated [s]; or {"skipped": why} without a working compiler."""
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        return {"skipped": "no C compiler (cc, gcc or clang) on PATH"}
    flags = ["-O2"]
    src = resources.files("pspm.bench_c") / "contact_loop.c"
    with tempfile.TemporaryDirectory(prefix="pspm-cloop-") as tmp:
        exe = os.path.join(tmp, "contact_loop")
        with resources.as_file(src) as path:
            built = subprocess.run([cc, *flags, "-o", exe, str(path), "-lm"], capture_output=True, text=True)
        if built.returncode != 0:
            return {"skipped": f"{cc} failed: {built.stderr.strip().splitlines()[-1] if built.stderr else '?'}"}
        best = float("inf")
        for _ in range(max(1, repeat)):
            out = subprocess.run([exe, repr(float(seconds))], capture_output=True, text=True, check=True).stdout
            best = min(best, float(out.split()[1]))
    return {"core_seconds": best, "simulated_seconds": float(seconds), "compiler": cc, "flags": " ".join(flags)}
