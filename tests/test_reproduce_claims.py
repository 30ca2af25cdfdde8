"""The claims ``pspm reproduce`` adds for Section III's qualitative statements are measured: each
passes on the paper's runs and gives the opposite verdict on runs where the property does not
hold (the runs swapped, or PSPM off), and the measurements agree with independent estimates."""
import numpy as np
import pytest
from conftest import simulate_scenario

from pspm import reproduce
from pspm.analysis import compute_metrics, free_motion, modulated_fraction, reach_lows, reservoir_dip


def _run(name, *sets):
    res = simulate_scenario(name, *sets)
    return {"result": res, "metrics": compute_metrics(res)}


@pytest.fixture(scope="module")
def runs():
    return {n: _run(n) for n in ("contact", "contact-iir", "stabilize", "stabilize-off")}


def claim(fn, runs, name, baseline=None):
    """Verdict of claim ``fn`` on run ``name`` with ``baseline`` as the run without the IIR."""
    pool = dict(runs)
    if baseline is not None:
        pool["contact"] = runs[baseline]
    text, ok = fn(runs[name]["metrics"], runs[name]["result"], pool)
    assert isinstance(ok, bool) and text
    return text, ok


@pytest.mark.parametrize("fn", [reproduce._jitter, reproduce._heavier, reproduce._e2_drop])
def test_iir_claims_pass_and_fail_when_the_runs_are_swapped(runs, fn):
    """With the IIR run against the one without, each comparison holds; with the roles swapped (the
    run without the IIR presented as the one with it) it does not."""
    assert claim(fn, runs, "contact-iir")[1]
    assert not claim(fn, runs, "contact", baseline="contact-iir")[1]


def test_iir_claims_need_the_run_without_the_iir(runs):
    pool = {"contact-iir": runs["contact-iir"]}
    r = runs["contact-iir"]
    for fn in (reproduce._jitter, reproduce._heavier, reproduce._e2_drop):
        assert fn(r["metrics"], r["result"], pool) == ("needs the contact run", False)


def test_modulation_claim_fails_without_modulation(runs):
    """Fig. 5: both sides modulate in stabilize; stabilize-off (PSPM off: ybar = y) fails the claim."""
    text, ok = claim(reproduce._modulation, runs, "stabilize")
    assert ok and "during the shaking (0-3.5 s)" in text
    assert not claim(reproduce._modulation, runs, "stabilize-off")[1]


def test_modulation_fractions_by_hand(runs):
    """The fractions the claim reports, from the event log directly: the slave modulates during the
    shaking, both sides within the 5 s after the release."""
    res = runs["stabilize"]["result"]
    for s, window in ((1, (0.0, 3.5)), (0, (3.5, 8.5)), (1, (3.5, 8.5))):
        e = res.events[s]
        w = (e["t"] >= window[0]) & (e["t"] < window[1])
        # modulated: ybar off y by more than 1 pm (the projection's round-off; compute_metrics' rule)
        n_mod = int(np.sum(np.any(np.abs(e["ybar"][w] - e["y"][w]) > 1e-12, axis=1)))
        assert n_mod > 0
        frac, _ = modulated_fraction(res, s, *window)
        assert frac == pytest.approx(n_mod / w.sum(), abs=1e-12)
        assert f"{100 * frac:.1f} %" in claim(reproduce._modulation, runs, "stabilize")[0]


def test_jitter_by_an_independent_measure(runs):
    """Without the IIR the rendered force tau1 changes in steps (an accepted packet moves ybar1 by
    K1 dy at once): its largest change per servo tick in free motion is several times that with the
    IIR, as the claim's high-pass RMS says."""
    step = {}
    for n in ("contact", "contact-iir"):
        res = runs[n]["result"]
        m, windows = free_motion(res)
        assert m.sum() > 1000 and len(windows) >= 2
        x2 = res.servo["x"][1][m, 0]
        assert np.all(x2 <= res.config["slave"]["wall"]["position"])       # the slave off the wall
        dtau = np.abs(np.diff(res.servo["tau"][0][:, 0]))
        step[n] = np.quantile(dtau[m[1:] & m[:-1]], 0.999)
    assert step["contact"] > 3 * step["contact-iir"]


def test_reservoir_dip_by_hand(runs):
    """E2's lowest value and drop from the servo log, and the events' budget over the dip adds up
    to it: E(t_min) - E(t_from) = sum (dEy + Dmin_prev - dP - dEx - dEd) of the events between."""
    for n in ("contact", "contact-iir"):
        res = runs[n]["result"]
        d = reservoir_dip(res, 1)
        E2, t = res.servo["E"][1], res.t
        after = t >= d["t_from"]
        assert d["E_min"] == E2[after].min() and d["E_before"] == E2[np.flatnonzero(after)[0]]
        e = res.events[1]
        w = (e["t"] > d["t_from"]) & (e["t"] <= d["t_min"])
        budget = (e["dEy"] + e["Dmin_prev"] - e["dP"] - e["dEx"] - e["dEd"])[w].sum()
        np.testing.assert_allclose(-d["drop"], budget, rtol=0, atol=1e-9)
        assert d["dP"] - d["Dmin"] == pytest.approx(d["drop"], abs=1e-9)      # nothing else moved
        # the lowest E2 over each reach and the 1.5 s after it
        lows, t0 = [], 0.0
        for p in res.config["operator"]["phases"]:
            if p["kind"] == "minjerk":
                lows.append(E2[(t >= t0) & (t <= p["until"] + 1.5)].min())
            t0 = p["until"]
        assert reach_lows(res, 1) == lows and len(lows) == 3


def test_free_motion_is_grasped_off_the_wall_and_moving(runs):
    """Free motion: the operator holds the master, the slave is off its wall, inside a reach or
    within FREE_TAIL of its end; it covers the paper's stretches (Fig. 2: 10-15 s and 33-37 s)."""
    from pspm.analysis.motion import FREE_TAIL

    res = runs["contact"]["result"]
    m, windows = free_motion(res)
    t = res.t[m]
    assert np.all(res.servo["x"][1][m, 0] < 0.0)
    reaches, t0 = [], 0.0
    for p in res.config["operator"]["phases"]:
        if p["kind"] == "minjerk":
            reaches.append((t0, p["until"] + FREE_TAIL))
        t0 = p["until"]
    assert np.all(np.any([(t >= a) & (t <= b) for a, b in reaches], axis=0))
    assert 10.0 <= windows[0][0] and windows[-1][1] <= 37.0
    assert any(w[0] < 15.0 for w in windows) and any(w[0] > 33.0 for w in windows)


def test_claim_rows_carry_the_papers_words():
    """Every claim of the report has the paper's words (or '-') beside it."""
    for name, rows in reproduce.CLAIMS.items():
        for row in rows:
            assert len(row) == 4 and isinstance(row[3], str) and row[3], (name, row[1])


def test_report_shows_the_new_claims(tmp_path, capsys):
    """``reproduce`` over the runs the new claims need writes them into report.md, each with the
    paper's words and a verdict, and the human-like operator's section."""
    ok = reproduce.reproduce(tmp_path, names=("contact", "contact-iir", "stabilize", "stabilize-off"),
                             compare_names=())    # the comparison section: test_methods
    capsys.readouterr()
    text = (tmp_path / "report.md").read_text()
    assert "| scenario | paper | the paper's words | claim | measured | result |" in text
    for claim_text in ("the IIR smooths it", "heavier", "E2 drops without the IIR", "modulated when too aggressive"):
        rows = [line for line in text.splitlines() if claim_text in line and line.startswith("| `")]
        assert len(rows) == 1, claim_text
        assert rows[0].count(" | ") == 5 and rows[0].endswith("| pass |"), rows[0]     # six cells, no stray |
    assert "## The human-like operator" in text and "trembling to the release" in text
    assert ok == ("**FAIL**" not in text)
