"""The first compile announces itself, a warm run does not (``pspm.sim.jitcache``), and the shape
of ``pspm bench --cold`` (its options and JSON keys; no time is asserted: speed is the bench's).

Cheap by design: the cache detection is checked on a one-line function and, for the real loop,
without compiling it (a fresh process with an empty ``NUMBA_CACHE_DIR`` only looks the
specialisation up); the warm run reuses the cache the suite's other runs of ``contact`` fill.
"""
import json
import os
import subprocess
import sys
import textwrap

import pytest
from conftest import run_cli

from pspm.sim import jitcache

TINY = textwrap.dedent("""
    import sys
    sys.path.insert(0, {dir!r})
    from pspm.sim.jitcache import announce, must_compile
    from tiny import f
    due = must_compile(f, (1.5,))
    if due:
        announce(3)
    f(1.5)
    print(due, must_compile(f, (1.5,)))
""")


def _python(code, cache, **env):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, NUMBA_CACHE_DIR=str(cache), **env))


def test_an_empty_cache_announces_once_and_a_warm_one_never(tmp_path):
    (tmp_path / "tiny.py").write_text("from numba import njit\n\n\n@njit(cache=True)\ndef f(x):\n    return x + 1.0\n")
    cache = tmp_path / "cache"
    code = TINY.format(dir=str(tmp_path))
    cold = _python(code, cache)
    assert cold.returncode == 0, cold.stderr
    assert cold.stdout.split() == ["True", "False"]      # due before the call, compiled after it
    said = [ln for ln in cold.stderr.splitlines() if ln.startswith(jitcache.WORDS)]
    assert said == [f"{jitcache.WORDS}: ~3 s"]
    warm = _python(code, cache)                          # a new process: the cache on disk is found
    assert warm.returncode == 0, warm.stderr
    assert warm.stdout.split() == ["False", "False"]
    assert jitcache.WORDS not in warm.stderr


def test_the_loop_is_due_with_an_empty_cache_without_compiling_it(tmp_path):
    code = ("from pspm.scenarios import resolve\nfrom pspm.sim import engine, run\n"
            "(md, ch, P), _ = run.prepare(resolve('contact'))\n"
            "print(engine.must_compile(md, ch, P), engine.cache_misses())\n")
    p = _python(code, tmp_path / "empty")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["True", "0"]              # looked up, nothing compiled


def test_a_warm_run_prints_no_notice(tmp_path):
    from pspm.scenarios import resolve
    from pspm.sim import engine, run, simulate

    cfg = resolve("contact", [("duration", 0.5)])
    simulate(cfg)                          # compiles into (or loads from) the suite's cache
    (md, ch, P), _ = run.prepare(cfg)
    assert not engine.must_compile(md, ch, P)
    p = subprocess.run([sys.executable, "-m", "pspm", "run", "contact", "--no-plot", "--out", str(tmp_path / "r"),
                        "--set", "duration=0.5"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert jitcache.WORDS not in p.stderr


def test_the_notice_goes_to_a_progress_sink_each_time(capsys):
    got = []
    with jitcache.showing(got.append):
        jitcache.announce(40)
        jitcache.announce(30)
    assert got == [f"{jitcache.WORDS}: ~40 s", f"{jitcache.WORDS}: ~30 s"]
    assert capsys.readouterr().err == ""
    assert jitcache.estimate(0) == 0.0
    assert jitcache.estimate(3, first=True) == jitcache.SECONDS["loop"] + 2 * jitcache.SECONDS["method"]


def test_bench_cold_shape(capsys):
    assert run_cli("bench", "--cold", "--only", "startup", "--json") == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) == {"date", "cpus", "load_before", "load_after", "targets"}
    assert list(res["targets"]) == ["startup"]
    r = res["targets"]["startup"]
    assert set(r) == {"wall_seconds", "cpu_seconds", "notice", "command", "cache"}
    assert r["command"] == "pspm list" and r["cache"] == "empty" and r["notice"] is None
    assert r["wall_seconds"] >= 0 and r["cpu_seconds"] >= 0


def test_bench_cold_knows_its_targets(capsys):
    from pspm.bench import COLD_TARGETS

    assert {"contact", "compare-after", "haptic-push", "mj-wall"} <= set(COLD_TARGETS)
    assert {f"method-{m}" for m in ("pspm", "pd", "tdpa", "wave", "tank")} <= set(COLD_TARGETS)
    assert run_cli("bench", "--cold", "--only", "nope") == 2
    assert "--only: unknown target(s) nope" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["bench", "--cold", "--only", "startup"]])
def test_bench_cold_text(argv, capsys):
    assert run_cli(*argv) == 0
    out = capsys.readouterr().out
    assert "first runs, each in a fresh process and numba cache" in out and "startup" in out
