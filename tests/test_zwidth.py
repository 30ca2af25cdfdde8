"""The Z-width (issue 24): the fit of the displayed impedance and the boundary extraction on
synthetic data with known answers, Colgate's line, the CLI's errors; and, on the compiled wall
mode, the boundary found by ``pspm zwidth`` against Colgate's analytic bound."""
import math

import numpy as np
import pytest

from pspm.analysis.zwidth import Boundary, bisect_next, colgate_bound, fit_displayed, passive_boundary


def _trajectory(T, *, p0=2e-3, amp=1e-3, freq=3.0, seconds=2.0):
    t = np.arange(0.0, seconds, T)
    w = 2 * np.pi * freq
    return t, p0 + amp * np.sin(w * t), amp * w * np.cos(w * t), w


# ---------------------------------------------------------------- the fit, on synthetic data

def test_fit_recovers_the_law_it_was_made_with():
    """A force made exactly in the fit's form (mid-tick penetration, mean velocity) is recovered to
    round-off, whatever the signs."""
    T = 1e-3
    t, p, _, _ = _trajectory(T)
    for K, B in ((2000.0, 3.0), (500.0, -1.5), (1e5, 0.0)):
        f = np.empty_like(p)
        f[:-1] = -K * 0.5 * (p[:-1] + p[1:]) - B * np.diff(p) / T
        f[-1] = 0.0
        d = fit_displayed(t, p, f)
        assert d.K == pytest.approx(K, rel=1e-9)
        assert d.B == pytest.approx(B, rel=1e-9, abs=1e-9 * K * T)
        assert d.r2 == pytest.approx(1.0, abs=1e-9)
        assert d.n == len(t) - 1


def test_a_held_wall_displays_the_half_sample_of_negative_damping():
    """Analytic: a wall tau_k = -K p(t_k) - B v(t_k) held over each tick displays K and a damping
    B - K T / 2, to O((w T)^2) (a zero-order hold is half a sample of delay)."""
    for T in (1e-3, 4e-3):
        t, p, v, w = _trajectory(T)
        K, B = 5000.0, 1.0
        f = -K * p - B * v
        d = fit_displayed(t, p, f)
        assert d.K == pytest.approx(K, rel=(w * T) ** 2)
        # the error of B_d is O(K T (w T)^2), far below the half sample K T / 2 it must show
        assert d.B == pytest.approx(B - K * T / 2, abs=K * T * (w * T) ** 2 + 1e-9)
        assert d.B < 0 < B                  # a sign error in either column shows here


def test_fit_uses_only_ticks_in_contact_and_reports_the_residual():
    T = 1e-3
    t, p, _, _ = _trajectory(T, p0=0.0, amp=2e-3)      # half the time out of the wall
    K, B = 3000.0, 2.0
    f = np.zeros_like(p)
    f[:-1] = np.where((p[:-1] > 0) & (p[1:] > 0), -K * 0.5 * (p[:-1] + p[1:]) - B * np.diff(p) / T, 0.0)
    rng = np.random.default_rng(0)
    noisy = f + np.where(f != 0, rng.normal(0.0, 0.01, len(f)), 0.0)
    d = fit_displayed(t, p, noisy)
    assert 0.4 * len(t) < d.n < 0.6 * len(t)
    assert d.K == pytest.approx(K, rel=0.02)
    assert d.rms == pytest.approx(0.01, rel=0.1)
    assert 0.9 < d.r2 < 1.0


def test_fit_without_contact_is_nan():
    t = np.arange(0.0, 1.0, 1e-3)
    d = fit_displayed(t, -np.ones_like(t), np.zeros_like(t))
    assert d.n == 0 and math.isnan(d.K) and math.isnan(d.B)


# ---------------------------------------------------------------- Colgate's line, the boundary

def test_colgate_bound():
    assert colgate_bound(2.0, 0.0, 1e-3) == pytest.approx(4000.0)
    assert colgate_bound(2.0, -0.5, 1e-3) == pytest.approx(3000.0)
    assert colgate_bound(2.0, 0.5, 1e-3) == pytest.approx(3000.0)          # |B|
    assert colgate_bound(2.0, 0.5, 4e-3) == pytest.approx(750.0)           # T
    assert colgate_bound(2.0, 0.5, 1e-3, "exact") == pytest.approx(5000.0)
    assert colgate_bound(1.0, 2.0, 1e-3) < 0


def test_passive_boundary_finds_the_first_failure_per_B():
    K = np.array([100.0, 200.0, 400.0, 800.0] * 3)
    B = np.repeat([-1.0, 0.0, 1.0], 4)
    ok = np.array([True, True, False, True,          # a pass above a failure does not count
                   True, True, True, True,           # every K passive: open above
                   False, True, True, False])        # not even the smallest
    got = passive_boundary(K[::-1], B[::-1], ok[::-1])            # order of the rows does not matter
    assert [g.B for g in got] == [-1.0, 0.0, 1.0]
    assert (got[0].K_passive, got[0].K_active) == (200.0, 400.0)
    assert got[1].K_passive == 800.0 and math.isnan(got[1].K_active)
    assert math.isnan(got[2].K_passive) and got[2].K_active == 100.0
    assert got[0].K == pytest.approx(math.sqrt(200.0 * 400.0))
    assert got[0].resolution == pytest.approx(1.0)


def test_bisection_halves_the_bracket_in_log_K():
    b = Boundary(0.0, 1000.0, 4000.0)
    assert bisect_next(b) == pytest.approx(2000.0)
    assert bisect_next(Boundary(0.0, math.nan, 100.0)) is None
    assert bisect_next(Boundary(0.0, 100.0, math.nan)) is None
    # a passive test with a known edge: the bracket closes on it
    edge, lo = 3141.0, Boundary(0.0, 100.0, 1e5)
    for _ in range(12):
        k = bisect_next(lo)
        lo = Boundary(0.0, k, lo.K_active) if k <= edge else Boundary(0.0, lo.K_passive, k)
    assert lo.K_passive <= edge < lo.K_active and lo.resolution < 0.01


# ---------------------------------------------------------------- the CLI's errors

@pytest.mark.parametrize("args, needle", [
    (["--methods", "pd,nope"], "--methods: unknown method 'nope'; known: pd, pspm, pspm-trusted, rkh"),
    (["--methods", "pd,pd"], "--methods: listed twice"),
    (["--K", "100:50:3"], "--K: expected finite lo < hi and n >= 1"),
    (["--K", "0:5000:3"], "--K: the stiffness is log-spaced: lo must be > 0"),
    (["--B=-1:1"], "--B: expected lo:hi:n"),
    (["--workers", "0"], "--workers: must be >= 1, got 0"),
    (["--refine", "-1"], "--refine: must be >= 0, got -1"),
    (["--set", "wall.K=-5"], "wall.K: must be > 0"),
])
def test_cli_errors_are_one_line_naming_the_option(args, needle, tmp_path, capsys):
    from pspm.cli import main

    out = tmp_path / "zw"
    assert main(["zwidth", "haptic-wall", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pspm: error: ") and needle in err and "\n" not in err
    assert not out.exists()


def test_cli_refuses_a_scenario_without_a_servo_loop_wall(tmp_path, capsys):
    from pspm.cli import main

    assert main(["zwidth", "contact", "--out", str(tmp_path / "zw")]) == 2
    assert "pspm zwidth needs a mode = 'wall' scenario" in capsys.readouterr().err


# ---------------------------------------------------------------- against the analytic bound

#: three devices (b [N s/m], servo period T [s])
DEVICES = [(2.0, 1e-3), (1.0, 5e-4), (4.0, 2.5e-3)]


def _boundary(b, T, velocity, B_values, *, methods=("pd",)):
    """The boundary ``pspm zwidth`` finds per B: a 2-point K grid around 2 b / T and 5 bisection
    steps (2^(1/32): a 2.2 % bracket, whose geometric mean is within 1.1 % of the edge)."""
    import pspm

    k0 = 2.0 * b / T
    B = (min(B_values), max(B_values), len(B_values)) if len(B_values) > 1 else (B_values[0], B_values[0], 1)
    zw = pspm.zwidth("haptic-wall", methods=methods, K=(0.35 * k0, 1.6 * k0, 2), B=B, refine=5,
                     overrides={"master.friction": b, "servo_rate": 1.0 / T, "master.velocity": velocity})
    assert zw.b == b and zw.T == pytest.approx(T)
    return {q["B"]: q for q in zw.summary[methods[0]]["boundary"]}, zw


@pytest.mark.parametrize("b, T", DEVICES)
def test_pd_backward_difference_boundary_is_colgates(b, T):
    """Colgate & Schenkel: b > K T / 2 + |B|.  A B <= 0 wall makes its energy at low frequency,
    which the standard excitation (a push and a 1-20 Hz chirp) exercises: the boundary found lies
    within 5 % of 2 (b - |B|) / T."""
    found, _ = _boundary(b, T, "backward", [-0.5 * b, 0.0])
    for B in (-0.5 * b, 0.0):
        q = found[B]
        assert q["resolution"] < 0.05
        assert q["K"] == pytest.approx(colgate_bound(b, B, T), rel=0.05), q
        # and the device displays what Colgate's derivation says: b + B_displayed = 0 at the edge
        assert q["B_displayed"] == pytest.approx(-b, abs=0.05 * b)


@pytest.mark.parametrize("b, T", DEVICES)
def test_pd_exact_velocity_boundary_is_2b_over_T(b, T):
    """With the exact sampled velocity: K = 2 b / T at B = 0, and to first order in T
    b + B = K T / 2 on either side (``colgate_bound(..., "exact")``)."""
    found, _ = _boundary(b, T, "exact", [-0.5 * b, 0.0, 0.5 * b])
    assert found[0.0]["K"] == pytest.approx(2.0 * b / T, rel=0.05)
    for B in (-0.5 * b, 0.5 * b):
        assert found[B]["K"] == pytest.approx(colgate_bound(b, B, T, "exact"), rel=0.05)


def test_a_positive_damping_wall_under_a_hand_passes_colgates_bound():
    """Measured, not Colgate's: with B > 0 the worst case of b > K T / 2 + |B| is a motion at the
    Nyquist rate (alternating samples, straight between them) that a hand on an inertial device
    does not make; under the standard excitation the boundary is the first-order b + B = K T / 2."""
    b, T = 2.0, 1e-3
    found, _ = _boundary(b, T, "backward", [0.5 * b])
    q = found[0.5 * b]
    assert q["K"] > 1.5 * colgate_bound(b, 0.5 * b, T)
    assert q["K"] == pytest.approx(2.0 * (b + 0.5 * b) / T, rel=0.05)


def test_zwidth_writes_its_files(tmp_path):
    import csv
    import json

    from pspm.cli import main

    out = tmp_path / "zw"
    assert main(["zwidth", "haptic-wall", "--out", str(out), "--methods", "pd,pspm", "--K", "2000:8000:2",
                 "--B", "0:0:1", "--refine", "2", "--no-progress"]) == 0
    rows = list(csv.DictReader(open(out / "zwidth.csv")))
    for c in ("method", "wall_K", "wall_B", "passive", "stable", "K_displayed", "B_displayed", "margin"):
        assert c in rows[0]
    assert {r["method"] for r in rows} == {"pd", "pspm"} and len(rows) == 2 * (2 + 2)
    doc = json.loads((out / "zwidth.json").read_text())
    assert doc["columns"]["wall_K"] == "N/m" and doc["T"] == pytest.approx(1e-3) and doc["b"] == 2.0
    assert doc["summary"]["pd"]["boundary"][0]["K_passive"] < 4000.0 * 1.2
    assert (out / "zwidth.png").stat().st_size > 10000


def test_reproduce_has_the_zwidth_section(tmp_path):
    from pspm import reproduce

    lines = reproduce.zwidth_section(tmp_path)
    text = "\n".join(lines)
    assert "## The Z-width of a servo-rate wall" in text and (tmp_path / "zwidth" / "zwidth.png").is_file()
    rows = [ln for ln in lines if ln.startswith("| +0.00 |")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert float(cells[1]) == pytest.approx(4000.0, rel=0.05) and cells[2] == "4000"


def test_zwidth_on_the_dask_engine_gives_the_serial_rows():
    """``workers`` > 1: the same points on the sweep's local Dask cluster, the same rows."""
    pytest.importorskip("dask.distributed")
    from pspm.api import zwidth

    kw = dict(methods=("pd",), K=(2000.0, 8000.0, 3), B=(0.0, 0.0, 1), refine=1)
    serial = zwidth("haptic-wall", workers=1, **kw)
    dask = zwidth("haptic-wall", workers=2, **kw)
    key = lambda r: (r["method"], r["wall_K"], r["wall_B"])
    a, b = sorted(serial.rows, key=key), sorted(dask.rows, key=key)
    assert len(a) == len(b) == 4                     # 3 grid points and one bisection step
    for ra, rb in zip(a, b, strict=True):
        assert key(ra) == key(rb) and ra["passive"] == rb["passive"]
        assert ra["margin"] == rb["margin"] and ra["K_displayed"] == rb["K_displayed"]
    assert serial.summary["pd"]["boundary"][0]["K"] == dask.summary["pd"]["boundary"][0]["K"]
