"""The human-like operator: minimum-jerk reaches (Flash & Hogan) and a physiological tremor, against
their analytic properties; the tremor's frequencies drawn from the seed by the config; the shipped
contact scenarios' hand speeds."""
import numpy as np
import pytest
from conftest import simulate_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.dynamics import PHASE_KINDS, hand_reference
from pspm.scenarios import resolve

MINJERK, HOLD = PHASE_KINDS["minjerk"], PHASE_KINDS["hold"]


def reference(kind, t0, t1, start, target, amp, freq, ts):
    """x_h, v_h at the times ts, shapes (len(ts), n)."""
    start, target, amp = (np.atleast_1d(np.asarray(a, float)) for a in (start, target, amp))
    n = len(start)
    X, V = np.zeros((len(ts), n)), np.zeros((len(ts), n))
    x, v = np.zeros(n), np.zeros(n)
    for k, t in enumerate(ts):
        hand_reference(kind, t0, t1, start, target, amp, freq, t, x, v)
        X[k], V[k] = x, v
    return X, V


@settings(max_examples=40, deadline=None)
@given(t0=st.floats(0.0, 50.0), T=st.floats(0.05, 5.0), start=st.floats(-0.1, 0.1), dist=st.floats(1e-4, 0.1),
       sign=st.sampled_from([-1.0, 1.0]))
def test_minjerk_boundary_conditions_and_peak_speed(t0, T, start, dist, sign):
    """Rest to rest: x(t0) = start, x(t1) = target, v = a = 0 at both ends (and held outside the
    phase); the peak speed 1.875 |d| / T at the midpoint, the profile symmetric about it."""
    t1 = t0 + T
    target = start + sign * dist
    d = target - start
    X, V = reference(MINJERK, t0, t1, start, target, 0.0, 0.0, [t0 - 1.0, t0, t1, t1 + 1.0])
    assert X[0, 0] == start and X[1, 0] == start and V[0, 0] == 0.0 and V[1, 0] == 0.0
    np.testing.assert_allclose(X[2:, 0], target, rtol=0, atol=1e-15)
    assert V[2, 0] == 0.0 and V[3, 0] == 0.0
    # the acceleration from the velocity a step h inside either end: a(h) = 60 d h / T^3 + O(h^2)
    # for the quintic, so its difference quotient vanishes with h
    for h in (1e-4 * T, 1e-5 * T):
        _, Vh = reference(MINJERK, t0, t1, start, target, 0.0, 0.0, [t0 + h, t1 - h])
        assert abs(Vh[0, 0] / h) <= 61.0 * abs(d) * h / T ** 3 + 1e-9
        assert abs(Vh[1, 0] / h) <= 61.0 * abs(d) * h / T ** 3 + 1e-9
    ts = t0 + T * np.linspace(0.0, 1.0, 2001)
    X, V = reference(MINJERK, t0, t1, start, target, 0.0, 0.0, ts)
    vmax = np.abs(V[:, 0]).max()
    np.testing.assert_allclose(vmax, 1.875 * abs(d) / T, rtol=1e-12, atol=1e-15)
    assert np.argmax(np.abs(V[:, 0])) == 1000                          # at the midpoint
    np.testing.assert_allclose(V[:, 0], V[::-1, 0], rtol=0, atol=1e-12 * (1 + abs(d) / T))
    np.testing.assert_allclose(X[:, 0] - start, (target - X[::-1, 0]), rtol=0, atol=1e-12)


def test_minjerk_is_the_quintic_and_its_velocity_the_derivative():
    """The minimum-jerk path between rests is the unique quintic with zero velocity and
    acceleration at both ends (its sixth derivative vanishes: the Euler-Lagrange equation of
    int jerk^2): a degree-5 fit is exact, a degree-4 one is not; v is dx/dt."""
    t0, T, start, target = 1.0, 0.7, [-0.05, 0.02], [-0.005, -0.01]
    ts = t0 + T * np.linspace(0.0, 1.0, 701)
    X, V = reference(MINJERK, t0, t0 + T, start, target, [0.0, 0.0], 0.0, ts)
    s = (ts - t0) / T
    for i in range(2):
        r5 = np.polynomial.polynomial.Polynomial.fit(s, X[:, i], 5)
        r4 = np.polynomial.polynomial.Polynomial.fit(s, X[:, i], 4)
        assert np.abs(r5(s) - X[:, i]).max() < 1e-14
        assert np.abs(r4(s) - X[:, i]).max() > 1e-5
        # the quintic's coefficients follow from the six boundary conditions alone
        A = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                      [1, 1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 5], [0, 0, 2, 6, 12, 20]], float)
        c = np.linalg.solve(A, [start[i], 0, 0, target[i], 0, 0])
        np.testing.assert_allclose(X[:, i], np.polynomial.polynomial.polyval(s, c), rtol=0, atol=1e-15)
        # central differences err by h^2 x''' / 6 (h^2 / 3 at the ends), |x'''| <= 60 |d| / T^3
        h = ts[1] - ts[0]
        dxdt = np.gradient(X[:, i], ts, edge_order=2)
        np.testing.assert_allclose(V[:, i], dxdt, rtol=0, atol=h ** 2 / 3 * 60 * abs(target[i] - start[i]) / T ** 3)


@pytest.mark.parametrize("kind", [HOLD, MINJERK])
@pytest.mark.parametrize("freq", [8.0, 9.7, 12.0])
def test_tremor_amplitude_band_and_envelope(kind, freq):
    """The tremor: at most amp, nearly amp in the steady part of a phase, its power in the 8-12 Hz
    band, and the phase still starts and ends at rest (x, v = the tremor-free reference)."""
    t0, T, n = 2.0, 10.0, 2
    amp = np.array([2e-4, -1e-4])
    start, target = np.array([-0.05, 0.0]), np.array([-0.05, 0.0]) + (0.03 if kind == MINJERK else 0.0)
    ts = t0 + np.arange(0.0, T, 1e-3)
    X, V = reference(kind, t0, t0 + T, start, target, amp, freq, ts)
    X0, V0 = reference(kind, t0, t0 + T, start, target, np.zeros(n), freq, ts)
    tr, vtr = X - X0, V - V0
    for i in range(n):
        assert np.abs(tr[:, i]).max() <= abs(amp[i]) * (1 + 1e-12)
        steady = (ts > t0 + 1.0) & (ts < t0 + T - 1.0)
        assert np.abs(tr[steady, i]).max() >= 0.999 * abs(amp[i])
        P = np.abs(np.fft.rfft(tr[:, i])) ** 2
        f = np.fft.rfftfreq(len(ts), 1e-3)
        assert P[(f >= 8.0 - 0.5) & (f <= 12.0 + 0.5)].sum() >= 0.99 * P.sum()
        assert abs(f[np.argmax(P)] - freq) <= 0.1 + 1e-9                  # resolution 1 / T
        # the velocity is the derivative of the displacement
        np.testing.assert_allclose(vtr[1:-1, i], np.gradient(tr[:, i], ts)[1:-1], rtol=0,
                                   atol=5e-3 * abs(amp[i]) * 2 * np.pi * freq)
    Xe, Ve = reference(kind, t0, t0 + T, start, target, amp, freq, [t0, t0 + T])
    np.testing.assert_allclose(Xe, [start, target], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Ve, 0.0, rtol=0, atol=1e-15)


def test_tremor_envelope_short_phase_is_smooth():
    """A phase shorter than two ramps: the envelope rises and falls over half of it each, and the
    displacement and velocity stay continuous (no step at the joint of the two ramps)."""
    t0, T, freq = 0.0, 0.3, 10.0
    ts = np.linspace(t0, t0 + T, 30001)
    X, V = reference(HOLD, t0, t0 + T, 0.0, 0.0, 1e-4, freq, ts)
    assert np.abs(np.diff(X[:, 0])).max() < 2 * 1e-4 * 2 * np.pi * freq * (ts[1] - ts[0]) * 2
    assert np.abs(np.diff(V[:, 0])).max() < 1e-4


def _tremor_phases(cfg):
    return [q for q in cfg["operator"]["phases"] if q["kind"] in ("hold", "minjerk")]


def test_config_draws_tremor_frequencies_from_the_seed():
    """operator.tremor.amp gives the hold and minjerk phases without amp a tremor whose frequency
    is drawn per phase in [freq_min, freq_max] from the seed: the same seed the same, another
    seed others; a phase with amp = 0 has none; an explicit freq is kept."""
    a, b, c = resolve("contact"), resolve("contact"), resolve("contact", seed=2)
    fa = [q.get("freq") for q in _tremor_phases(a)]
    assert fa == [q.get("freq") for q in _tremor_phases(b)]
    drawn = [f for f in fa if f is not None]
    assert len(drawn) >= 5 and len(set(drawn)) == len(drawn)
    assert all(8.0 <= f <= 12.0 for f in drawn)
    assert drawn != [q["freq"] for q in _tremor_phases(c) if "freq" in q]
    steady = [q for q in _tremor_phases(a) if q.get("amp") == 0.0]
    assert steady and all("freq" not in q for q in steady)
    assert all(q["amp"] == a["operator"]["tremor"]["amp"] for q in _tremor_phases(a) if "freq" in q)
    narrow = resolve("contact", ["operator.tremor.freq_min=9.5", "operator.tremor.freq_max=9.6"])
    assert all(9.5 <= q["freq"] <= 9.6 for q in _tremor_phases(narrow) if "freq" in q)
    none = resolve("contact", ["operator.tremor.amp=0"])
    assert all("freq" not in q for q in _tremor_phases(none))
    mine = resolve("contact", [("operator.phases", [{"until": 1.0, "kind": "hold", "amp": 1e-4, "freq": 11.0},
                                                    {"until": 2.0, "kind": "release"}])])
    assert mine["operator"]["phases"][0]["freq"] == 11.0


def test_tremor_shows_in_the_run_and_is_reproducible():
    """The tremor reaches the operator's force in a run: f1 has content in the tremor band that the
    same run without a tremor lacks; the same seed gives the same bytes."""
    from pspm.analysis import highpass_rms

    sets = ("duration=12.0",)
    a = simulate_scenario("contact", *sets)
    b = simulate_scenario("contact", *sets)
    off = simulate_scenario("contact", *sets, "operator.tremor.amp=0")
    np.testing.assert_array_equal(a.servo["f"], b.servo["f"])
    hold = (a.t > 10.05) & (a.t < 10.45)                     # the grasp before the first reach
    dt = a.t[1] - a.t[0]
    band = lambda r: highpass_rms(r.servo["f"][0][:, 0], dt, 6.0, hold)
    assert band(a) > 10 * band(off) and band(a) > 1e-3       # [N]


@pytest.mark.parametrize("name", ["contact", "contact-iir"])
def test_shipped_reaches_at_hand_speeds(name):
    """The shipped contact scenarios reach at human hand speeds, 0.1-0.3 m/s peak."""
    from pspm.analysis import reach_speeds

    res = simulate_scenario(name)
    v = reach_speeds(res)
    assert len(v) >= 3
    assert all(0.1 <= s <= 0.3 for s in v), v
