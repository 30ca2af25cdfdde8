"""``pspm.sim.precompile``: the specialisations a batch must compile, compiled in worker processes
into numba's cache, which the runs then load (nothing compiled twice).

The end-to-end case compiles one specialisation (the servo-rate wall's driver, the cheapest) in
a worker (a fresh interpreter) with an empty cache of its own; the rest reads caches only.
"""
import os
import subprocess
import sys
import textwrap

import pytest

from pspm.scenarios import resolve
from pspm.sim import precompile

CHILD = textwrap.dedent("""
    from pspm.scenarios import resolve
    from pspm.sim import precompile, simulate, wall
    cfg = resolve("haptic-wall", [("duration", 0.2)])
    before = len(precompile.due([(cfg, "pd"), (cfg, "pspm")]))     # one specialisation for both
    n = precompile.compile_due([(cfg, "pd")], announce=False, least=1, here=False)
    after = len(precompile.due([(cfg, "pd")]))
    simulate(cfg, "pd")
    print(before, n, after, sum(wall.wall_ticks.stats.cache_misses.values()),
          sum(wall.wall_ticks.stats.cache_hits.values()))
""")


def _python(code, cache, **env):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900,
                          env=dict(os.environ, NUMBA_CACHE_DIR=str(cache), **env))


def test_compiled_in_a_worker_and_loaded_by_the_run(tmp_path):
    p = _python(CHILD, tmp_path / "empty", PSPM_COMPILE_PROCESSES="2")
    assert p.returncode == 0, p.stderr
    before, n, after, misses, hits = map(int, p.stdout.split())
    assert (before, n, after) == (1, 1, 0)
    assert misses == 0 and hits == 1          # the run compiled nothing: it loaded the worker's


def test_due_reads_the_cache_and_keeps_one_run_per_specialisation(tmp_path):
    code = textwrap.dedent("""
        from pspm.scenarios import resolve
        from pspm.sim import engine, precompile
        cfgs = {m: resolve("contact", [("duration", 0.2)], method=m) for m in ("pspm", "pd", "tdpa", "tdpa")}
        todo = precompile.due([(cfgs["pspm"], "pspm"), (cfgs["pd"], "pd"), (cfgs["tdpa"], "tdpa"),
                               (cfgs["tdpa"], "tdpa")])
        print(" ".join(m for _, m in todo), engine.cache_misses())
    """)
    p = _python(code, tmp_path / "empty")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["pspm", "tdpa", "0"]        # pd is pspm's specialisation; none compiled


def test_a_run_s_folded_rows_are_a_specialisation_of_their_own(tmp_path):
    """A run folding its rows (``run_metrics``, a sweep's) takes accumulators of another type
    (``Acc``, ``AccH`` in haptic mode) than a logged run's (``AccOff``, whose loop compiles no
    folding): two specialisations per mode."""
    code = textwrap.dedent("""
        from pspm.scenarios import resolve
        from pspm.sim import engine, precompile
        h, c = resolve("haptic-push", [("duration", 0.2)]), resolve("contact", [("duration", 0.2)])
        todo = precompile.due([(h, "pspm"), (h, "pspm", True), (c, "pspm"), (c, "pspm", True)])
        print(" ".join(f"{cfg['mode']}:{len(item)}" for cfg, *item in todo), engine.cache_misses())
    """)
    p = _python(code, tmp_path / "empty")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["haptic:1", "haptic:2", "teleop:1", "teleop:2", "0"]


def test_nothing_is_due_once_cached():
    from pspm.sim import simulate

    cfg = resolve("contact", [("duration", 0.2)])
    simulate(cfg)                                 # the suite's cache: compiled or loaded
    assert precompile.due([(cfg, "pspm"), (cfg, "pd")]) == []
    assert precompile.compile_due([(cfg, "pspm")], least=1) == 0


@pytest.mark.parametrize("value, want", [("", 2), ("1", 1), ("2", 2), ("8", 2)])
def test_processes_at_most_the_cpus_and_the_variable(monkeypatch, value, want):
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    monkeypatch.setenv(precompile.ENV, value)
    assert precompile.workers_for(5) == want
    assert precompile.workers_for(1) == 1


@pytest.mark.parametrize("value", ["0", "-1", "two"])
def test_a_bad_process_count_names_the_variable(monkeypatch, value):
    monkeypatch.setenv(precompile.ENV, value)
    with pytest.raises(ValueError, match=precompile.ENV):
        precompile.workers_for(3)


def test_the_record_types_select_what_the_loop_compiles():
    """Two 1-DOF point masses in teleoperation are ``ModelP`` (the pair path only), arms and
    several axes ``Model``, haptic mode ``ModelH``; a logged run's accumulators ``AccOff`` (no row
    folding), a folded run's ``Acc`` (``AccH`` in haptic mode)."""
    import numpy as np

    from pspm.sim import engine
    from pspm.sim.model import Model, ModelH, ModelP, build
    from pspm.sim.online import Acc, AccH, AccOff, accumulators

    kinds = {name: type(build(resolve(name, [("duration", 0.2)]))[0])
             for name in ("contact", "stabilize", "arm-2link", "contact-3dof", "haptic-push")}
    assert kinds == {"contact": ModelP, "stabilize": ModelP, "arm-2link": Model, "contact-3dof": Model,
                     "haptic-push": ModelH}
    for name, folded in (("contact", Acc), ("haptic-push", AccH)):
        md, ch, _ = build(resolve(name, [("duration", 0.2)]))
        assert type(engine.loop_args(md, ch, _params(name, md))[7]) is AccOff      # as run_loop's
        assert type(accumulators(md, np.zeros((2, 1), np.bool_), True, 2.5e-4)) is folded


def _params(name, md):
    from pspm.coupling import pspm as mod

    return mod.params(resolve(name, [("duration", 0.2)]), md)
