"""Sweep runs without per-tick logs: the compiled loop folds each servo row into the row
metrics' accumulators (``pspm.sim.online``), and every metric must equal what ``pspm.analysis``
computes from the logged run, for every method (to round-off: the loop sums in time order).
Also the exact settling query against brute force, the fallback to the logged path, and the
methods of ``pspm compare`` in a sweep with their own config tables."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pspm.scenarios import resolve
from pspm.sim import online
from pspm.sim.model import build
from pspm.sweep.methods import METHODS
from pspm.sweep.points import CRITERIA, ONLINE, ROW_METRICS, folds, run_point
from pspm.sweep.spec import parse_spec

ALL = ("pspm", "pd", "tdpa", "wave", "tank")


def _same(a, b):
    if isinstance(a, float) or isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        # energies ~0.1 J, positions ~0.1 m: round-off of a few thousand sums
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def _cfg(method, scenario="contact", overrides=(), seed=1):
    m = METHODS[method]
    return resolve(scenario, [*overrides, *m.overrides], seed=seed, method=m.resolve_as())


def _check(cfg, method, criteria=None):
    names = list(ONLINE)
    assert folds(cfg, names)
    a = run_point(cfg, method, names, criteria=criteria)
    b = run_point(cfg, method, names, criteria=criteria, folded=False)
    bad = {k: (a[k], b[k]) for k in names if not _same(a[k], b[k])}
    assert not bad, f"{method}: folded != logged: {bad}"
    return a


def test_online_covers_the_default_metrics():
    from pspm.sweep.points import DEFAULT_METRICS

    assert set(DEFAULT_METRICS) <= set(ONLINE)
    # the metrics that need the event log are not claimed
    assert "events1" not in ONLINE and "force_ratio_error" not in ONLINE and "modulated_fraction1" not in ONLINE


@pytest.mark.parametrize("method", ALL)
def test_folded_equals_logged_per_method_with_loss_and_duplicates(method):
    a = _check(_cfg(method, overrides=[("duration", 14.0), ("network.loss", 0.3), ("network.duplicate", 0.2)]),
               method)
    assert a["stable"] in (True, False) and a["tracking_rms"] > 0.0


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(method=st.sampled_from(ALL), scenario=st.sampled_from(["contact", "stabilize", "track", "release-free"]),
       loss=st.floats(0.0, 0.5), dup=st.floats(0.0, 0.3), dmax=st.floats(0.05, 1.0), seed=st.integers(0, 10_000),
       band=st.sampled_from([1e-4, 1e-3, 1e-2]), hold=st.sampled_from([0.0, 0.5, 2.0]))
def test_folded_equals_logged_property(method, scenario, loss, dup, dmax, seed, band, hold):
    cfg = _cfg(method, scenario, [("duration", 4.0), ("network.loss", loss), ("network.duplicate", dup),
                                  ("network.delay.min", 0.0), ("network.delay.max", dmax)], seed=seed)
    _check(cfg, method, criteria={"band": band, "hold": hold, "passive_tol": 1e-6})


def test_folded_equals_logged_with_encoders_iir_and_saturation():
    cfg = _cfg("pspm", "stabilize", [("duration", 6.0), ("master.encoder", 1e-5), ("slave.encoder", 2e-5),
                                     ("pspm.iir", True), ("master.force_limit", 2.0)])
    a = _check(cfg, "pspm")
    assert a["saturated_ticks1"] > 0            # the case saturates, so the counter is exercised


def test_folded_equals_logged_on_3_dof_and_the_arm():
    _check(_cfg("pspm", "contact-3dof", [("duration", 5.0)]), "pspm")
    _check(_cfg("pd", "arm-2link", [("duration", 5.0)]), "pd")


def test_an_unstable_pd_run_is_unstable_on_both_paths():
    cfg = _cfg("pd", "stabilize-off", [("duration", 12.0)])
    a = _check(cfg, "pd")
    assert a["stable"] is False and math.isnan(a["settling_time"])


@pytest.mark.parametrize("scenario", ["haptic-push", "haptic-contact", "haptic-push-off"])
def test_haptic_folded_equals_logged(scenario):
    """Haptic mode folds too: (8)'s storage of the proxy at its latest update within a quarter
    servo period of each row, its port work, the hybrid margin."""
    names = list(ONLINE)
    assert "hybrid_passivity_margin" in names
    cfg = _cfg("pspm", scenario, [("duration", 6.0), ("network.loss", 0.2)])
    assert folds(cfg, names)
    a = _check(cfg, "pspm")
    assert not math.isnan(a["hybrid_passivity_margin"])


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(T=st.sampled_from([(0.0004, 0.0007), (0.0009, 0.0011), (0.001, 0.001), (0.01, 0.05), (0.0125, 0.0125),
                          (0.001, 0.1)]), seed=st.integers(0, 10_000), loss=st.floats(0.0, 0.4),
       scenario=st.sampled_from(["haptic-push", "haptic-contact"]))
def test_haptic_folded_equals_logged_property(T, seed, loss, scenario):
    """Any VE update intervals, faster or slower than the servo, on or off its ticks (an update
    a fraction of a period after a row belongs to it, as the logged metric matches them)."""
    cfg = _cfg("pspm", scenario, [("duration", 3.0), ("ve.T_min", T[0]), ("ve.T_max", T[1]),
                                  ("network.loss", loss)], seed=seed)
    _check(cfg, "pspm")


def test_teleop_hybrid_margin_is_nan_on_both_paths():
    a = _check(_cfg("pspm", overrides=[("duration", 2.0)]), "pspm")
    assert math.isnan(a["hybrid_passivity_margin"])


def test_mujoco_and_log_only_metrics_take_the_logged_path():
    c = _cfg("pspm", overrides=[("duration", 2.0)])
    assert not folds(c, ["stable", "events1"])
    assert run_point(c, "pspm", ["events1"])["events1"] > 0
    pytest.importorskip("mujoco")
    m = _cfg("pspm", "mj-wall", [("duration", 0.5)])
    assert not folds(m, ["stable"])
    assert run_point(m, "pspm", ["stable", "passivity_margin"]) == run_point(m, "pspm", ["stable", "passivity_margin"],
                                                                             folded=False)


def test_measure_refuses_a_mujoco_ve_with_one_line():
    from pspm.scenarios import ConfigError
    from pspm.sim import measure

    pytest.importorskip("mujoco")
    with pytest.raises(ConfigError, match="ve.engine"):
        measure(_cfg("pspm", "mj-wall", [("duration", 0.5)]))


# -- the exact settling query: the stacks of records from the right against brute force

def _brute_last_outside(x, band):
    """x (2, N, n): the last row with |x - x[-1]| > band on some side and axis, or -1."""
    far = (np.abs(x - x[:, -1:, :]) > band).any(axis=(0, 2))
    idx = np.flatnonzero(far)
    return int(idx[-1]) if len(idx) else -1


def _fold_positions(x):
    """Push x (2, N, n) through ``online.push_row`` as the loop does, with a bare Model."""
    cfg = resolve("contact", [("duration", (x.shape[1] - 1) * 1e-3), ("dof", x.shape[2])])
    md, _, _ = build(cfg)
    assert md.n_ticks == x.shape[1]
    A = online.make_acc(md, np.zeros((2, 1), np.bool_), True, True, 0.25e-3)
    _push_all(A, x, md.Ts)
    return A


from numba import njit  # noqa: E402


@njit(cache=True)
def _push_all(A, x, Ts):
    N = x.shape[1]
    for it in range(N):
        for s in range(2):
            online.push_row(A, s, it, it * Ts, x[s, it], it == N - 1)


@settings(max_examples=60, deadline=None)
@given(data=st.data(), N=st.integers(2, 300), n=st.integers(1, 3),
       band=st.sampled_from([0.0, 1e-3, 0.05, 0.3]), kind=st.sampled_from(["random", "decay", "steps", "ties"]))
def test_last_outside_equals_brute_force(data, N, n, band, kind):
    seed = data.draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    t = np.arange(N)[None, :, None]
    if kind == "random":
        x = rng.normal(0, 0.2, (2, N, n))
    elif kind == "decay":           # monotone approach: the worst case for the stacks' size
        x = rng.choice([-1, 1], (2, 1, n)) * np.exp(-t / (N / 5.0)) + rng.normal(0, 1e-4, (2, 1, n))
    elif kind == "steps":
        x = np.round(rng.normal(0, 0.3, (2, N, n)), 1)
    else:                           # many exact ties with the final value
        x = rng.choice([0.0, 0.1, -0.1, 0.3], (2, N, n))
    x = np.ascontiguousarray(x * np.ones((2, N, n)))
    A = _fold_positions(x)
    assert online.last_outside(A, band) == _brute_last_outside(x, band)
    np.testing.assert_array_equal(A.xf, x[:, -1, :])
    tail = np.arange(N) * 1e-3 >= (N - 1) * 1e-3 - 2.0
    np.testing.assert_array_equal(A.tmax - A.tmin, x[:, tail].max(axis=1) - x[:, tail].min(axis=1))


# -- the methods of pspm compare in a sweep

def test_sweep_runs_every_compare_method_and_routes_their_tables():
    spec = parse_spec({"scenario": "contact", "methods": list(ALL), "seeds": 1, "set": {"duration": 1.0,
                       "tdpa.reserve": 0.05}, "axes": {"tank.share": [0.1, 0.2], "master.K": [80.0]}})
    base = spec.base_config()
    assert "tdpa" not in base and "tank" not in base
    runs = list(spec.runs(base))
    assert len(runs) == 2 * len(ALL)
    from pspm.sweep.spec import apply_diff

    for r in runs:
        cfg = apply_diff(base, r.diff)
        assert cfg["master"]["K"] == 80.0
        assert ("tdpa" in cfg) == (r.method == "tdpa") and ("tank" in cfg) == (r.method == "tank")
        if r.method == "tdpa":
            assert cfg["tdpa"]["reserve"] == 0.05
        if r.method == "tank":
            assert cfg["tank"]["share"] == r.values[0]
        row = run_point(cfg, r.method, spec.metrics)
        assert set(row) == set(spec.metrics)


def test_row_metrics_declare_their_folded_form_consistently():
    for name, m in ROW_METRICS.items():
        assert (name in ONLINE) == (m.folded is not None)
    assert set(CRITERIA) == {"band", "hold", "passive_tol", "wall_band"}
