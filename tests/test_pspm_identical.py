"""PSPM's run directories are byte-identical to those of the code before the simulator was
reshaped (``pspm_reference``: SHA-256 of every file ``pspm run`` wrote at main's commit ad04af2,
before the reshape, for cases covering teleoperation, the IIR, encoders, saturation, echo,
continuous sampling, a debt, n-DOF, the arm, plain PD and haptic mode), for the same seed and
config."""
import hashlib
import json

import matplotlib
import pytest
from pspm_reference import CASES, DATA, run_case

MANIFEST = json.loads((DATA / "manifest.json").read_text())


@pytest.mark.parametrize("name", sorted(CASES))
def test_pspm_run_directory_is_byte_identical(name, tmp_path):
    want = MANIFEST["cases"][name]
    files = run_case(name, tmp_path / name)
    assert files == sorted(want)
    same_mpl = matplotlib.__version__ == MANIFEST["matplotlib"]
    differ = []
    for f, digest in want.items():
        if f == "figure.png" and not same_mpl:
            continue               # PNG bytes depend on matplotlib, not on the simulation
        if hashlib.sha256((tmp_path / name / f).read_bytes()).hexdigest() != digest:
            differ.append(f)
    assert not differ, f"{name}: {differ} differ from the reference of commit {MANIFEST['commit']}"
