"""The frozen reference of PSPM's run directories (``tests/data/pspm-reference/``).

``CASES``: short runs that together cover what a PSPM (and a plain-PD) run can do: contact with
loss and duplication, the IIR with an encoder, wild shaking with saturation (echo on and off,
held and continuous sampling), take-off, 3-DOF with anisotropic K, the 2-link arm, a debt at
250 Hz, haptic mode (contact, push, push without PSPM), plus the whole 50 s ``contact`` run (the
human-like operator: minimum-jerk reaches and a tremor).

``manifest.json`` holds the SHA-256 of every file ``pspm run`` (``pspm.runner.run_scenario``)
wrote for each case at commit ad04af2 (main with issues 13-15: the dashboard, the human-like operator, the MuJoCo VE,
before the simulator was reshaped for ``pspm compare``: its code, not the code under test), by
``python tests/pspm_reference.py [KEEP_DIR]`` run with that checkout's ``src`` first on ``PYTHONPATH``
(KEEP_DIR: also keep the files, gzipped, to diff against; a few MB, so not in the repository).
The test (``test_pspm_identical.py``) runs the same cases with the code under test and compares
the digests of every file: any changed byte of any file fails it.  ``figure.png`` is compared
only under the matplotlib version that wrote it (PNG bytes depend on matplotlib and freetype, not on the simulation).

The numbers depend only on IEEE double arithmetic in numpy and numba's LLVM code and on libm's
sin/cos/exp; should another platform round one of them differently, regenerate the files there
from that commit: ``git worktree add --detach /tmp/base ad04af2`` and run this script with that
checkout's ``src`` first on ``PYTHONPATH``.
"""
import gzip
import hashlib
import json
import sys
from pathlib import Path

DATA = Path(__file__).resolve().parent / "data" / "pspm-reference"
BASE_COMMIT = "ad04af2"

_SCRIPT = ('operator.phases=[{until = 0.3, kind = "release"}, {until = 1.2, kind = "move", target = 0.03}, '
           '{until = 2.2, kind = "hold"}, {until = 2.8, kind = "move", target = -0.05}, '
           '{until = 9.0, kind = "release"}]')

#: name -> (scenario, overrides, write figure.png)
CASES = {
    "contact-full": ("contact", [], True),
    "contact-lossy": ("contact", ["duration=4.0", _SCRIPT, "network.loss=0.2", "network.duplicate=0.3", "seed=7"],
                      False),
    "contact-iir-encoder": ("contact-iir", ["duration=4.0", _SCRIPT, "master.encoder=5.5e-5",
                                            "slave.encoder=1e-5", 'pspm.dmin="samples"'], False),
    "stabilize": ("stabilize", ["duration=6.0"], True),
    "stabilize-echo-continuous": ("stabilize-echo", ["duration=5.0", 'pspm.sampling="continuous"'], False),
    "stabilize-off": ("stabilize-off", ["duration=5.0"], False),
    "takeoff": ("takeoff", ["duration=6.0"], False),
    "contact-3dof": ("contact-3dof", ["duration=3.0", 'operator.phases=[{until = 0.2, kind = "release"}, '
                                      '{until = 1.2, kind = "move", target = [0.03, 0.02, -0.01]}, '
                                      '{until = 2.2, kind = "hold"}, {until = 9.0, kind = "release"}]'], False),
    "arm-2link": ("arm-2link", ["duration=3.0", 'operator.phases=[{until = 0.2, kind = "release"}, '
                                '{until = 1.5, kind = "move", target = [0.75, 0.4]}, {until = 2.2, kind = "hold"}, '
                                '{until = 9.0, kind = "release"}]'], False),
    "debt-250hz": ("stabilize", ["servo_rate=250.0", "network.period=0.004", "master.K=500.0", "master.B=0.5",
                                 "slave.K=500.0", "slave.B=0.5", "master.friction=0.0", "slave.friction=0.0",
                                 "duration=3.0", "master.Ebar=1e-6", "master.E0=1e-6", "slave.Ebar=1e-6",
                                 "slave.E0=1e-6", "pspm.allow_active=true",
                                 'operator.phases=[{until = 0.5, kind = "shake", amp = 0.01, freq = 3.0}, '
                                 '{until = 9.0, kind = "release"}]'], False),
    "haptic-contact": ("haptic-contact", ["duration=4.0", 'operator.phases=[{until = 0.3, kind = "release"}, '
                                          '{until = 1.5, kind = "move", target = 0.012}, {until = 2.5, kind = "hold"}, '
                                          '{until = 3.3, kind = "move", target = -0.05}, '
                                          '{until = 9.0, kind = "release"}]'], False),
    "haptic-push": ("haptic-push", ["duration=5.0"], True),
    "haptic-push-off": ("haptic-push-off", ["duration=4.0"], False),
}


def run_case(name, out):
    """Run case ``name`` into ``out`` with the installed pspm (``pspm run``'s code path)."""
    from pspm.runner import run_scenario

    scenario, overrides, plot = CASES[name]
    run_scenario(scenario, out, overrides=overrides, plot=plot, quiet=True)
    return sorted(p.name for p in Path(out).iterdir())


def main(keep=None):
    """Write ``manifest.json`` (the SHA-256 of every file of every case); with ``keep`` a
    directory, also the files themselves there, gzipped (to diff against on a mismatch)."""
    import tempfile

    import matplotlib

    DATA.mkdir(parents=True, exist_ok=True)
    manifest = {"commit": BASE_COMMIT, "matplotlib": matplotlib.__version__, "cases": {}}
    with tempfile.TemporaryDirectory(prefix="pspm-reference-") as tmp:
        for name in CASES:
            out = Path(tmp) / name
            files = run_case(name, out)
            manifest["cases"][name] = {}
            for f in files:
                raw = (out / f).read_bytes()
                if keep is not None:
                    (Path(keep) / f"{name}.{f}.gz").write_bytes(gzip.compress(raw, mtime=0))
                manifest["cases"][name][f] = hashlib.sha256(raw).hexdigest()
            print(name, files, file=sys.stderr)
    (DATA / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)
