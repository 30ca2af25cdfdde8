"""The sweep SPEC (validation: one line naming the key, exit 2, nothing written), its points and
seeds, the config diffs shipped to the workers, the row metrics against analytic trajectories,
and the maps as data.  No Dask cluster here (see test_sweep_cluster.py)."""
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from pspm.scenarios import ConfigError, resolve
from pspm.sim import Result
from pspm.sweep import load_spec
from pspm.sweep.points import CRITERIA, ROW_METRICS, run_point
from pspm.sweep.spec import _flatten, apply_diff, config_diff, parse_spec, spec_names

GOOD = """
scenario = "contact"
methods = ["pspm", "pd"]
seeds = 2
[set]
duration = 1.0
[axes]
"network.delay.max" = [0.3, 1.0]
"master.K" = { lo = 50.0, hi = 300.0, n = 3, scale = "log" }
"""

# (TOML text, text the one-line message must contain)
BAD = [
    ("scenario = 'contact'\nfoo = 1\n[axes]\n'master.K' = [1.0]", "foo"),
    ("[axes]\n'master.K' = [1.0]", "scenario"),
    ("scenario = 'nosuch'\n[axes]\n'master.K' = [1.0]", "nosuch"),
    ("scenario = 'contact'\n[axes]\n'master.Q' = [1.0]", "master.Q"),
    ("scenario = 'contact'\n[axes]\nmaster.Q = [1.0]", "master.Q"),                 # nested table form
    ("scenario = 'contact'\n[axes]\n'master.K' = { lo = 1.0, hi = 2.0, n = 0 }", "axes.master.K.n"),
    ("scenario = 'contact'\n[axes]\n'master.K' = { lo = 0.0, hi = 2.0, n = 3, scale = 'log' }", "axes.master.K.lo"),
    ("scenario = 'contact'\n[axes]\n'master.K' = { lo = 3.0, hi = 2.0, n = 3 }", "axes.master.K.hi"),
    ("scenario = 'contact'\n[axes]\n'master.K' = { lo = 1.0, hi = 2.0, n = 3, scale = 'exp' }", "axes.master.K.scale"),
    ("scenario = 'contact'\n[axes]\n'master.K' = { lo = 1.0, hi = 2.0, n = 3, step = 1 }", "step"),
    ("scenario = 'contact'\n[axes]\n'master.K' = { lo = 1.0, hi = 2.0 }", "axes.master.K"),
    ("scenario = 'contact'\nsamples = 4\n[axes]\n'master.K' = { lo = 1.0, hi = 2.0, dist = 'gauss' }",
     "axes.master.K.dist"),
    ("scenario = 'contact'\n[axes]\n'master.K' = { lo = 1.0, hi = 2.0, dist = 'uniform' }", "samples"),
    ("scenario = 'contact'\nsamples = 3\n[axes]\n'master.K' = [1.0, 2.0]", "samples"),
    ("scenario = 'contact'\nsamples = 3\n[axes]\n'master.K' = { lo = 0.0, hi = 2.0, dist = 'loguniform' }",
     "axes.master.K.lo"),
    ("scenario = 'contact'\nmethods = ['pspm', 'magic']\n[axes]\n'master.K' = [1.0]", "magic"),
    ("scenario = 'contact'\nmetrics = ['stable', 'joy']\n[axes]\n'master.K' = [1.0]", "joy"),
    ("scenario = 'contact'\nseeds = 0\n[axes]\n'master.K' = [1.0]", "seeds"),
    ("scenario = 'contact'\nseeds = 1.5\n[axes]\n'master.K' = [1.0]", "seeds"),
    ("scenario = 'contact'\n[axes]\n'pspm.enabled' = [true, false]", "pspm.enabled"),   # the methods' key
    ("scenario = 'contact'\n[set]\n'pspm.enabled' = false\n[axes]\n'master.K' = [1.0]", "pspm.enabled"),
    ("scenario = 'contact'\n[axes]\nseed = [1, 2]", "seed"),
    ("scenario = 'contact'\n[set]\n'master.K' = 5.0\n[axes]\n'master.K' = [1.0]", "master.K"),
    ("scenario = 'contact'\n[set]\n'master.nope' = 5.0\n[axes]\n'master.K' = [1.0]", "master.nope"),
    ("scenario = 'contact'\n[axes]\n'master.K' = []", "axes.master.K"),
    ("scenario = 'contact'\n[axes]\n'master.K' = [1.0, 'a']", "axes.master.K"),
    ("scenario = 'contact'\n[axes]\nd = { keys = ['network.delay.min', 'bogus.key'], values = [0.1] }", "bogus.key"),
    ("scenario = 'contact'\n[criteria]\nband = -1.0\n[axes]\n'master.K' = [1.0]", "criteria.band"),
    ("scenario = 'contact'\n[plot]\nx = 'master.B'\n[axes]\n'master.K' = [1.0]", "plot.x"),
    ("scenario = 'contact'\n[axes]\n'master.K' = [1.0", "invalid TOML"),
    # a key of a method's own table, the method not run
    ("scenario = 'contact'\n[set]\n'tdpa.reserve' = 0.1\n[axes]\n'master.K' = [1.0]", "set.tdpa.reserve"),
    ("scenario = 'contact'\nmethods = ['pspm', 'tank']\n[axes]\n'wave.b' = [1.0, 2.0]", "axes.wave.b"),
    # values valid as TOML but not as configs: named with the point by the per-run validation
    ("scenario = 'contact'\n[axes]\n'master.K' = [50.0, -1.0]", "master.K: must be > 0"),
    ("scenario = 'contact'\n[axes]\n'network.delay.max' = { lo = 0.0, hi = 1.0, n = 3 }", "network.delay.max"),
    ("scenario = 'contact'\n[axes]\n'physics_substeps' = [2, 2.5]", "physics_substeps"),
]


def _ids(b):
    return b[1].replace(" ", "_")


@pytest.mark.parametrize("bad", BAD, ids=_ids)
def test_cli_bad_spec_is_one_line_exit_2_nothing_written(bad, tmp_path, capsys):
    text, key = bad
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    out = tmp_path / "out"
    rc = run_cli("sweep", spec, "--out", out, "--workers", 1)
    cap = capsys.readouterr()
    assert rc == 2, cap.err
    lines = cap.err.splitlines()
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("pspm: error: ") and key in lines[0]
    assert not out.exists()


def test_cli_bad_options(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(GOOD)
    for extra, key in ((["--workers", 0], "--workers"), (["--workers", 1, "--scheduler", "tcp://127.0.0.1:1"],
                                                          "--workers")):
        rc = run_cli("sweep", spec, "--out", tmp_path / "o", *extra)
        err = capsys.readouterr().err
        assert rc == 2 and key in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()
    rc = run_cli("sweep", tmp_path / "missing.toml", "--out", tmp_path / "o")
    assert rc == 2 and "missing.toml" in capsys.readouterr().err


def test_resume_without_a_sweep_and_out_holding_one(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    spec.write_text(GOOD)
    out = tmp_path / "out"
    assert run_cli("sweep", spec, "--out", out, "--resume") == 2
    assert "--resume" in capsys.readouterr().err and not out.exists()
    out.mkdir()
    (out / "spec.json").write_text('{"spec": {}, "base_config": {}}')
    assert run_cli("sweep", spec, "--out", out) == 2
    assert "--resume" in capsys.readouterr().err
    assert run_cli("sweep", spec, "--out", out, "--resume") == 2          # holds another sweep
    assert "another sweep" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["spec.json"]


def _spec(text, tmp_path=None):
    import tomllib

    return parse_spec(tomllib.loads(textwrap.dedent(text)), base_dir=tmp_path or ".")


def test_points_grid_row_major_with_log_values():
    s = _spec(GOOD)
    assert s.n_points == 6 and s.n_runs == 6 * 2 * 2
    K = [50.0, 50.0 * 6 ** 0.5, 300.0]
    want = [(d, k) for d in (0.3, 1.0) for k in K]
    got = [s.point_values(p) for p in range(s.n_points)]
    assert np.allclose(got, want, rtol=1e-12)


def test_draws_in_range_independent_per_point_and_reproducible():
    s = _spec("""
        scenario = "contact"
        samples = 50
        seeds = 3
        [axes]
        "network.delay.max" = [0.5, 1.0]
        "network.loss" = { lo = 0.05, hi = 0.2, dist = "uniform" }
        "master.K" = { lo = 10.0, hi = 1000.0, dist = "loguniform" }
        """)
    assert s.n_points == 100
    vals = np.array([s.point_values(p) for p in range(s.n_points)])
    assert set(vals[:50, 0]) == {0.5} and set(vals[50:, 0]) == {1.0}
    assert (vals[:, 1] >= 0.05).all() and (vals[:, 1] <= 0.2).all()
    assert (vals[:, 2] >= 10).all() and (vals[:, 2] <= 1000).all()
    # log-uniform: about half the draws below the geometric midpoint 100 (not the linear 505)
    assert 20 <= (vals[:, 2] < 100).sum() <= 80
    assert len(set(vals[:, 1])) == 100                      # every point its own draw
    # point p's values and seeds depend on p only: the same from a fresh spec, in any order
    s2 = _spec("""
        scenario = "contact"
        samples = 50
        seeds = 3
        [axes]
        "network.delay.max" = [0.5, 1.0]
        "network.loss" = { lo = 0.05, hi = 0.2, dist = "uniform" }
        "master.K" = { lo = 10.0, hi = 1000.0, dist = "loguniform" }
        """)
    for p in (99, 3, 42):
        assert s2.point_values(p) == tuple(vals[p]) and s2.run_seeds(p) == s.run_seeds(p)
    seeds = [x for p in range(s.n_points) for x in s.run_seeds(p)]
    assert len(set(seeds)) == len(seeds) and all(x >= 0 for x in seeds)
    changed = parse_spec({"scenario": "contact", "samples": 50, "seeds": 3, "seed": 1,
                          "axes": {"network.loss": {"lo": 0.05, "hi": 0.2, "dist": "uniform"}}})
    assert changed.run_seeds(0) != s.run_seeds(0)


def test_runs_share_seeds_across_methods_and_diffs_rebuild_the_resolved_config():
    s = _spec("""
        scenario = "contact"
        methods = ["pspm", "pd"]
        seeds = 2
        [set]
        duration = 2.0
        "network.delay" = { kind = "uniform", min = 0.001 }
        [axes]
        "delay" = { keys = ["network.delay.max", "network.period"], values = [0.005, 0.01] }
        "pspm.iir" = [true, false]
        """)
    base = s.base_config()
    runs = list(s.runs(base))
    assert len(runs) == s.n_runs == 4 * 2 * 2
    by_key = {}
    for r in runs:
        by_key.setdefault((r.point, r.seed_index), set()).add(r.seed)
        cfg = apply_diff(base, r.diff)
        d, iir = r.values
        want = resolve("contact", [("duration", 2.0), ("network.delay.kind", "uniform"), ("network.delay.min", 0.001),
                                   ("network.delay.max", d), ("network.period", d), ("pspm.iir", iir),
                                   ("pspm.enabled", r.method == "pspm")], seed=r.seed)
        assert cfg == want
    assert all(len(v) == 1 for v in by_key.values())        # pspm and pd at the same seed


def test_config_diff_handles_removed_and_added_keys():
    a = resolve("contact")
    b = resolve("arm-2link")
    d = config_diff(_flatten(a), b)
    assert "master.mass" in d[1] and apply_diff(a, d) == b
    assert apply_diff(b, config_diff(_flatten(b), a)) == a


def test_shipped_specs_validate_and_examples_are_them():
    root = Path(__file__).resolve().parents[1]
    assert {"delay-gain", "ve-wall"} <= set(spec_names())
    for name in ("delay-gain", "ve-wall"):
        shipped = load_spec(name)
        example = load_spec(root / "examples" / "sweeps" / f"{name}.toml")
        assert shipped.to_dict() | {"source": None} == example.to_dict() | {"source": None}
        runs = list(shipped.runs())
        assert len(runs) == shipped.n_runs > 100
    z = load_spec("ve-wall")
    assert z.plot["largest"] == "slave.wall.stiffness" and set(z.methods) == {"pspm", "pd"}


# --- row metrics against analytic trajectories ---------------------------------------------------

def _result(t, x1, x2, *, phases=None, margin=0.0):
    n = len(t)
    cfg = {"duration": float(t[-1]), "operator": {"phases": phases or [{"until": 1e9, "kind": "release"}]}}
    x = np.stack([x1, x2])[:, :, None]
    v = np.gradient(x, t, axis=1)
    servo = {k: np.zeros((2, n, 1)) for k in ("f", "tau", "y", "ybar")}
    servo.update(x=x, v=v, E=np.zeros((2, n)), ke=np.zeros((2, n)))
    return Result(config=cfg, t=t, servo=servo, events=[], network={}, saturated_ticks=[0, 0],
                  sent_dE=np.zeros((2, 0))), {"passivity_margin": margin, "passivity_margin_windowed": margin}


CRIT = {k: v for k, (v, _) in CRITERIA.items()}


def _metric(name, res, m, **crit):
    return ROW_METRICS[name].fn(res, m, CRIT | crit)


def test_settling_time_of_an_exponential_decay():
    """x = A exp(-(t - t0)/tau) after a release at t0 = 2 s: it enters the band b for good at
    t0 + tau ln(A/b) (to one servo period)."""
    dt, t0, A, tau, b = 1e-3, 2.0, 0.04, 0.3, 1e-3
    t = np.arange(0, 8.0 + dt / 2, dt)
    x1 = np.where(t < t0, A * np.sin(10 * t), A * np.exp(-(t - t0) / tau))
    res, m = _result(t, x1, np.zeros_like(t), phases=[{"until": t0, "kind": "shake"},
                                                       {"until": 1e9, "kind": "release"}])
    want = tau * math.log(A / b)
    assert _metric("settling_time", res, m, band=b) == pytest.approx(want, abs=2 * dt)
    assert _metric("stable", res, m, band=b) is True
    # a band the decay has not reached hold seconds before the end: not stable, no settling time
    tight = A * math.exp(-(8.0 - t0 - 0.5) / tau)
    assert _metric("stable", res, m, band=tight, hold=1.0) is False
    assert math.isnan(_metric("settling_time", res, m, band=tight, hold=1.0))


def test_sustained_oscillation_and_divergence_are_unstable():
    t = np.arange(0, 5.0, 1e-3)
    osc, _ = _result(t, 0.002 * np.sin(2 * np.pi * 3 * t), np.zeros_like(t))
    assert _metric("stable", osc, {}) is False
    small, _ = _result(t, 0.0004 * np.sin(2 * np.pi * 3 * t), np.zeros_like(t))   # within the 1 mm band
    assert _metric("stable", small, {}) is True
    x = np.exp(t)
    x[-10:] = np.nan
    div, _ = _result(t, x, np.zeros_like(t))
    assert _metric("stable", div, {}) is False


def test_tracking_rms_and_passive():
    t = np.arange(0, 4.0, 1e-3)
    a = 0.01
    res, m = _result(t, a * np.sin(2 * np.pi * t), np.zeros_like(t), margin=-1e-3)
    assert _metric("tracking_rms", res, m) == pytest.approx(a / math.sqrt(2), rel=1e-3)
    assert _metric("passive", res, m) is False
    assert _metric("passive", res, {"passivity_margin_windowed": -1e-9}) is True
    assert _metric("passive", res, {"passivity_margin_windowed": -1e-3}, passive_tol=1e-2) is True
    # passive is over every window: a run passive from t = 0 that made energy later is not
    assert _metric("passive", res, {"passivity_margin": 0.0, "passivity_margin_windowed": -1e-3}) is False


def test_run_point_pspm_passive_where_pd_is_not():
    """Fig. 5's claim: the shaking of `stabilize`, plain delayed PD coupling is not passive and
    does not settle; PSPM is passive."""
    cfg_on = resolve("stabilize", [("duration", 15.0)])
    cfg_off = resolve("stabilize-off", [("duration", 15.0)])
    names = ["stable", "passive", "passivity_margin", "tracking_rms", "settling_time", "events1",
             "hybrid_passivity_margin"]
    on, off = run_point(cfg_on, "pspm", names), run_point(cfg_off, "pd", names)
    assert on["passive"] and on["passivity_margin"] >= -CRITERIA["passive_tol"][0]
    assert not off["passive"] and not off["stable"] and math.isnan(off["settling_time"])
    assert isinstance(on["events1"], int) and on["events1"] > 0
    assert math.isnan(on["hybrid_passivity_margin"])          # teleop mode: no (8)
    assert on["tracking_rms"] > 0


def test_spec_errors_raise_config_error_one_line():
    with pytest.raises(ConfigError) as e:
        _spec(GOOD.replace("seeds = 2", "seeds = -1"))
    assert "seeds" in str(e.value) and "\n" not in str(e.value)


def test_spec_names_resolve_to_the_shipped_specs_even_beside_a_directory_of_that_name(tmp_path, monkeypatch):
    from pspm.sweep.spec import spec_path

    monkeypatch.chdir(tmp_path)
    (tmp_path / "ve-wall").mkdir()                         # e.g. `pspm sweep ve-wall --out ve-wall`
    assert spec_path("ve-wall").name == "ve-wall.toml" and spec_path("ve-wall").is_file()
    for bad in ("nosuch", "nosuch.toml"):
        with pytest.raises(ConfigError, match="nosuch"):
            spec_path(bad)


def _table(rows):
    import pyarrow as pa

    return pa.Table.from_pylist(rows)


MAP_SPEC = {"metrics": ["stable", "passive", "settling_time"], "axes": {
    "x": {"keys": ["a"], "kind": "list", "values": [1.0, 2.0]},
    "y": {"keys": ["b"], "kind": "grid", "values": [10.0, 100.0], "lo": 10.0, "hi": 100.0, "scale": "log"},
    "k": {"keys": ["c"], "kind": "list", "values": [3.0, 1.0, 2.0]},
    "r": {"keys": ["d"], "kind": "draw", "lo": 0.0, "hi": 1.2, "dist": "uniform"}}}


def test_cell_means_fraction_of_bools_and_mean_of_finite_floats():
    from pspm.sweep.maps import BINS, cell_means

    rows = []
    for m in ("pspm", "pd"):
        for x in (1.0, 2.0):
            for y in (10.0, 100.0):
                for k in (1.0, 2.0, 3.0):
                    st = not (m == "pd" and k == 3.0)
                    rows.append({"method": m, "x": x, "y": y, "k": k, "r": 0.05 * k, "stable": st, "passive": True,
                                 "settling_time": (x * y + k) if st else math.nan})
    t = _table(rows)
    pd_map, = cell_means(t, MAP_SPEC, "x", "y", "stable", methods=["pd"])
    assert pd_map.method == "pd" and np.allclose(pd_map.z, 2 / 3) and pd_map.y_log and not pd_map.x_log
    ps, pd = cell_means(t, MAP_SPEC, "x", "y", "settling_time", methods=["pspm", "pd"])
    want_ps = np.array([[x * y + 2.0 for x in (1.0, 2.0)] for y in (10.0, 100.0)])      # mean of k = 1, 2, 3
    assert np.allclose(ps.z, want_ps) and np.allclose(pd.z, want_ps - 0.5)              # NaN (k = 3) left out
    # a draw axis is binned: r = 0.05, 0.10, 0.15 fall in the first two of BINS bins over [0, 1.2]
    rx, = cell_means(t, MAP_SPEC, "r", "y", "stable", methods=["pd"])
    assert len(rx.x) == BINS and np.allclose(rx.z[:, 0], 1.0) and np.allclose(rx.z[:, 1], 0.5)
    assert np.isnan(rx.z[:, 2:]).all()


def test_largest_ok_is_the_top_of_the_passing_values_from_below():
    from pspm.sweep.maps import largest_ok

    # cell (x, y) -> the first failing k (None: none fails)
    first_bad = {(1.0, 10.0): None, (2.0, 10.0): 3.0, (1.0, 100.0): 2.0, (2.0, 100.0): 1.0}
    rows = []
    for (x, y), bad in first_bad.items():
        for k in (3.0, 1.0, 2.0):
            for seed in range(2):
                fail = bad is not None and k >= bad and (seed == 1 or k > bad)
                rows.append({"method": "pspm", "x": x, "y": y, "k": k, "stable": True, "passive": not fail,
                             "settling_time": 0.0})
    # a failure above a passing gap does not extend the range: k = 3 passes where k = 2 fails
    rows.append({"method": "pd", "x": 1.0, "y": 10.0, "k": 1.0, "stable": True, "passive": True, "settling_time": 0.0})
    rows.append({"method": "pd", "x": 1.0, "y": 10.0, "k": 2.0, "stable": False, "passive": True, "settling_time": 0.0})
    rows.append({"method": "pd", "x": 1.0, "y": 10.0, "k": 3.0, "stable": True, "passive": True, "settling_time": 0.0})
    ps, pd = largest_ok(_table(rows), MAP_SPEC, "x", "y", "k", methods=["pspm", "pd"])
    assert np.array_equal(ps.z, np.array([[3.0, 2.0], [1.0, np.nan]]), equal_nan=True)
    assert pd.z[0, 0] == 1.0 and np.isnan(pd.z[1, 1])
    with pytest.raises(ConfigError, match="--largest"):
        largest_ok(_table(rows), MAP_SPEC, "x", "y", "r")
    with pytest.raises(ConfigError, match="not an axis"):
        largest_ok(_table(rows), MAP_SPEC, "x", "nope", "k")
