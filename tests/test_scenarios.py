"""The shipped scenarios show the paper's properties (Sec. III): stabilisation by PSPM (Fig. 5)
and instability without it, take-off by energy shuffling (Fig. 4), force reflection
f1 = -K1 K2^-1 f2 and coordination (Figs. 2-3); and runs are reproducible from their seed."""
import numpy as np
import pytest
from conftest import run_scenario_cli, simulate_scenario

from pspm.analysis import compute_metrics


@pytest.fixture(scope="module")
def stabilize():
    return simulate_scenario("stabilize")


@pytest.fixture(scope="module")
def contact():
    return simulate_scenario("contact")


def _release_time(cfg):
    """Start of the operator's final release phase [s]."""
    ph = cfg["operator"]["phases"]
    assert ph[-1]["kind"] == "release"
    return ph[-2]["until"] if len(ph) > 1 else 0.0


def test_stabilize_settles(stabilize):
    res = stabilize
    t, x, ke = res.t, res.servo["x"], res.servo["ke"]
    assert _release_time(res.config) == 3.5
    tail = t >= t[-1] - 2.0
    for s in range(2):
        assert np.ptp(x[s][tail, 0]) < 2e-3
        assert ke[s][tail].max() < 1e-6          # J; during the shaking it is ~0.1 J
    assert max(ke[0][t < 3.5].max(), ke[1][t < 3.5].max()) > 1e-2


def test_stabilize_off_does_not_settle(stabilize):
    res = simulate_scenario("stabilize-off")
    assert not res.config["pspm"]["enabled"]
    t, x = res.t, res.servo["x"]
    after = (t > 3.5) & (t < 5.5)
    late = t >= t[-1] - 2.0
    for s in range(2):
        grows = np.abs(x[s][late]).max() > 3 * np.abs(x[s][after]).max()
        assert grows or np.ptp(x[s][late]) > 0.05
    # the same shaking with PSPM on settles (see test_stabilize_settles)
    late_on = stabilize.t >= stabilize.t[-1] - 2.0
    assert np.ptp(x[0][late]) > 10 * np.ptp(stabilize.servo["x"][0][late_on])


def test_takeoff_slave_waits_for_energy():
    res = simulate_scenario("takeoff")
    assert res.config["slave"]["E0"] == 0.0
    e = res.events[1]
    got = np.flatnonzero(e["dEy"] > 0)
    assert len(got), "no energy ever shuffled to the slave"
    t1 = e["t"][got[0]]
    x2 = res.servo["x"][1][:, 0]
    before = res.t <= t1
    # the master moved meanwhile, so set-positions arrived and were all modulated to x2
    assert len(e["t"]) > 0 and e["t"][0] < t1
    assert np.ptp(res.servo["x"][0][before, 0]) > 0.01
    assert np.abs(x2[before] - x2[0]).max() < 1e-9
    assert np.all(res.servo["E"][1][res.t < t1] == 0.0)
    assert np.abs(x2[~before] - x2[0]).max() > 0.01


def test_contact_force_reflection(contact):
    res, cfg = contact, contact.config
    expected = -cfg["master"]["K"] / cfg["slave"]["K"]
    m = compute_metrics(res)
    assert m["force_ratio"] is not None
    # in steady contact the forces balance the springs: measured error ~1e-4 (the hand's tremor)
    assert abs(m["force_ratio"] / expected - 1.0) < 1e-3
    # by hand: the press [13.26, 33] s, after the transients, slave on the wall
    hold = (res.t >= 16.0) & (res.t <= 32.0)
    f1, f2 = res.servo["f"][0][hold, 0], res.servo["f"][1][hold, 0]
    x2 = res.servo["x"][1][hold, 0]
    assert np.all(x2 > cfg["slave"]["wall"]["position"])         # in contact throughout
    assert np.mean(f2) < -0.5                                       # the wall pushes back [N]
    assert abs(np.mean(f1) / np.mean(f2) / expected - 1.0) < 1e-3       # measured ~1e-4


def test_contact_coordination_after_release(contact):
    res = contact
    t0 = _release_time(res.config)
    assert t0 <= res.t[-1] - 10.0              # released 40-50 s (Fig. 2)
    end = res.t >= res.t[-1] - 2.0
    d = np.abs(res.servo["x"][0][:, 0] - res.servo["x"][1][:, 0])
    assert d[end].max() < 1e-6                 # [m]; measured ~3e-8: both sides settle on one point
    # the master was far from the slave at some time in contact, so this is not trivial
    assert d[(res.t > 16) & (res.t < 32)].max() > 0.01


def _read(d, name):
    return (d / name).read_bytes()


def test_same_seed_same_bytes_different_seed_different(tmp_path, capsys):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    sets = ("duration=8.0", "network.loss=0.1", "network.duplicate=0.2")
    assert run_scenario_cli("takeoff", a, *sets, seed=3) == 0
    assert run_scenario_cli("takeoff", b, *sets, seed=3) == 0
    assert run_scenario_cli("takeoff", c, *sets, seed=4) == 0
    for f in ("servo.csv", "events.csv"):
        assert _read(a, f) == _read(b, f)
    assert _read(a, "events.csv") != _read(c, "events.csv")
