"""The bench's plain C loop of ``contact``'s model: built and run where a compiler is, skipped
with a reason where none works (no timing asserted: speed is the bench's)."""
import shutil

import pytest

from pspm.bench import c_loop_ratio
from pspm.bench_c import c_loop


@pytest.mark.skipif(not (shutil.which("cc") or shutil.which("gcc")), reason="no C compiler on PATH")
def test_the_c_loop_builds_runs_and_is_compared():
    r = c_loop(2.0, repeat=1)
    assert r["simulated_seconds"] == 2.0 and r["core_seconds"] > 0.0 and r["flags"] == "-O2"
    out = c_loop_ratio({"simulated_seconds": 2.0, "core_seconds": 0.5}, repeat=1)
    assert out["ratio"] == pytest.approx(out["core_seconds"] / 0.5)


def test_a_broken_compiler_is_a_skip_with_its_reason(monkeypatch, tmp_path):
    bad = tmp_path / "cc"
    bad.write_text("#!/bin/sh\necho 'cc: no such luck' >&2\nexit 1\n")
    bad.chmod(0o755)
    monkeypatch.setenv("CC", str(bad))
    r = c_loop(1.0, repeat=1)
    assert r == {"skipped": f"{bad} failed: cc: no such luck"}
    assert "ratio" not in c_loop_ratio({"simulated_seconds": 1.0, "core_seconds": 0.5}, repeat=1)
