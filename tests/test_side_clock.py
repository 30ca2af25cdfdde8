"""The side's servo loop on a fake clock: a host stall of 100 ms.

A simulated device keeps its physics exact across the stall (the missed ticks are run back to
back in simulated time, so the log is the same as without the stall); a real device skips the
missed ticks, and its physics go on under the force held through the stall (``SimDevice`` with
a clock: hardware-like): the accounting books that long tick from the positions read, and the
run, frictionless, passes the shared checker.  Both count the deadline misses.  No wall-clock
time is asserted: the clock is injected.
"""
import numpy as np
import pytest

from pspm.runtime import wire
from pspm.runtime.devices import SimDevice
from pspm.runtime.side import Side
from pspm.scenarios import resolve

STALL_AT, STALL = 0.3, 0.100      # [s] on the fake clock


class FakeClock:
    """Advances 2 us per reading (so the spin loop ends), by the requested amount per sleep, and
    once by STALL when it first passes t0 + STALL_AT."""

    def __init__(self, stall=True):
        self.now, self.t0, self.stall = 1000.0, None, stall

    def clock(self):
        self.now += 2e-6
        if self.t0 is None:
            self.t0 = self.now
        if self.stall and self.now > self.t0 + STALL_AT:
            self.stall = False
            self.now += STALL
        return self.now

    def sleep(self, dt):
        self.now += max(dt, 0.0)


def RealLike(cfg, side, clock):
    """The sim plant as real hardware: its physics follow the clock under the held force, the
    loop skips missed ticks."""
    return SimDevice(cfg, side, clock=clock)


PHASES = 'operator.phases=[{until=1.0, kind="move", target=0.0}, {until=2.0, kind="hold"}]'
FRICTIONLESS = ("master.friction=0.0", "slave.friction=0.0")


def run_side(device_cls, stall, side=1, sets=(), out=None):
    # the operator moves the master during the whole run, so the state changes every tick
    cfg = resolve("teleop-demo", ["duration=1.0", PHASES, *sets])
    fc = FakeClock(stall)
    dev = device_cls(cfg, side) if device_cls is SimDevice else device_cls(cfg, side, fc.clock)
    with Side(cfg, side, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=wire.INSECURE_KEY, device=dev,
              clock=fc.clock, sleep=fc.sleep) as s:
        m = s.run()
        if out is not None:
            s.write(out, m)
        return s.servo.data().copy(), m


def test_simulated_device_keeps_exact_physics_across_a_stall():
    calm, m_calm = run_side(SimDevice, stall=False)
    stalled, m = run_side(SimDevice, stall=True)
    Ts = 1e-3
    assert len(stalled) == len(calm) == 1001                 # every tick is there
    t = stalled[:, 0]
    np.testing.assert_allclose(np.diff(t), Ts, rtol=0, atol=1e-9)   # on the nominal grid, no gap
    # the same trajectory, bit for bit, as without the stall (no packets arrive: no peer)
    assert np.ptp(calm[:, 1]) > 0.01
    np.testing.assert_array_equal(stalled[:, 1:], calm[:, 1:])
    assert m["deadline_misses"] >= int(0.9 * STALL / Ts) and m_calm["deadline_misses"] == 0
    assert m["ticks_skipped"] == 0
    assert m["servo_period_max"] >= STALL


def test_real_device_skips_the_missed_ticks():
    servo, m = run_side(RealLike, stall=True)
    t = servo[:, 0]
    gaps = np.diff(t)
    assert gaps.max() == pytest.approx(STALL, abs=2e-3)      # one jump over the stall
    assert m["ticks_skipped"] == pytest.approx(STALL / 1e-3, abs=2)
    assert len(servo) == 1001 - m["ticks_skipped"]
    assert m["deadline_misses"] >= 1


def test_a_stall_is_one_long_tick_booked_from_the_positions(tmp_path):
    """Frictionless devices, the master dragged by the operator and stalled 100 ms under its held
    force (no watchdog): the work that force did during the stall is booked from the positions read (the
    held dissipation of the long tick), and both sides' directories pass the shared checker,
    friction-blind controller checks included."""
    import subprocess
    import sys

    from conftest import VERIFY_RUN, need_checker, read_csv

    from pspm.core.sampled import held_dissipation

    # no watchdog: the stale force acts through the whole stall (test_watchdog: the cut force)
    held_on = (*FRICTIONLESS, "device.watchdog=0")
    servo, m = run_side(RealLike, stall=True, sets=held_on, out=tmp_path / "master")
    run_side(RealLike, stall=False, side=2, sets=held_on, out=tmp_path / "slave")
    t = servo[:, 0]
    j = int(np.argmax(np.diff(t)))                       # the stall: one long tick
    assert np.diff(t)[j] == pytest.approx(STALL, abs=2e-3)
    # columns t, x1, v1, f1, tau1, y1, ybar1, E1, ke1, W1 (1-DOF)
    x, tau, ybar, W = servo[:, 1], np.clip(servo[:, 4], -8.0, 8.0), servo[:, 6], servo[:, 9]
    K = np.array([100.0])
    h = np.array([held_dissipation(tau[i:i + 1], x[i:i + 1], x[i + 1:i + 2], ybar[i:i + 1], K)
                  for i in range(len(t) - 1)])
    # the held force did work over the whole stall: far more than over one nominal tick
    assert abs(tau[j] * (x[j + 1] - x[j])) > 20 * abs(tau[j - 1] * (x[j] - x[j - 1]))
    # each event booked exactly what the held force dissipated since the previous one, the
    # long tick included
    hdr, ev = read_csv(tmp_path / "master" / "events.csv")
    te, Dh = ev[:, hdr.index("t")], ev[:, hdr.index("Dmin_held")]
    k = np.searchsorted(t, te)
    assert np.array_equal(t[k], te) and len(k) > 0
    H = np.concatenate([[0.0], np.cumsum(h)])
    np.testing.assert_allclose(Dh, H[k] - H[np.concatenate([[0], k[:-1]])], rtol=1e-9, atol=1e-15)
    assert k[-1] > j or np.sum(h[k[-1]:]) >= 0          # after the last event nothing is owed
    assert m["debt_final"] == 0.0
    assert W[-1] != 0.0                                 # the exact port work is logged
    need_checker()
    p = subprocess.run([sys.executable, str(VERIFY_RUN), str(tmp_path), "--strict-controller"], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout
