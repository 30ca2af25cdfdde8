"""The side's servo loop on a fake clock: a host stall of 100 ms.

A simulated device keeps its physics exact across the stall (the missed ticks are run back to
back in simulated time, so the log is the same as without the stall); a real device skips the
missed ticks.  Both count the deadline misses.  No wall-clock time is asserted: the clock is
injected.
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


class RealLike(SimDevice):
    """The sim plant flagged as real hardware: the loop must skip missed ticks (no advance)."""

    simulated = False


def run_side(device_cls, stall):
    # the operator moves the master during the whole run, so the state changes every tick
    phases = 'operator.phases=[{until=1.0, kind="move", target=0.0}, {until=2.0, kind="hold"}]'
    cfg = resolve("teleop-demo", ["duration=1.0", phases])
    fc = FakeClock(stall)
    dev = device_cls(cfg, 1)
    with Side(cfg, 1, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=wire.INSECURE_KEY, device=dev,
              clock=fc.clock, sleep=fc.sleep) as s:
        m = s.run()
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
