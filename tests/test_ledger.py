"""The energy ledger between the receiver rule and the PSPM event, and the ring-buffer
statistics: properties over arbitrary packet streams (credited <= carried, the power and event
caps in every window), the fault after repeated violations, bounded memory.  Pure: the times
are given."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.runtime.ledger import EnergyLedger
from pspm.runtime.ring import Ring

events = st.lists(st.tuples(st.floats(0.0, 0.05), st.floats(0.0, 2.0)), min_size=1, max_size=200)


@settings(max_examples=200, deadline=None)
@given(events, st.floats(0.01, 10.0), st.floats(0.001, 1.0))
def test_credit_never_above_carried_nor_the_caps(evs, P, cap):
    """Events at increasing times t_k (gaps dt), each asking for what arrived since the last."""
    led = EnergyLedger(power_cap=P, event_cap=cap, violations_max=10 ** 6)
    t, ts, given_ = 0.0, [], []
    for dt, asked in evs:
        t += dt
        led.carry(asked)
        g = led.take(t, asked)
        assert 0.0 <= g <= min(asked, cap) + 1e-15
        ts.append(t)
        given_.append(g)
    assert led.credited <= led.carried + 1e-12
    assert led.credited == pytest.approx(sum(given_))
    # over any window [t_i, t_j]: at most P (t_j - t_i + 1) J
    c = np.concatenate([[0.0], np.cumsum(given_)])
    ts = np.asarray(ts)
    for i in range(len(ts)):
        for j in range(i, len(ts)):
            assert c[j + 1] - c[i] <= P * (ts[j] - ts[i] + 1.0) + 1e-9
    discarded = led.discarded_event + led.discarded_power
    assert led.credited + discarded == pytest.approx(led.carried, abs=1e-9)


def test_nothing_credited_that_was_not_carried():
    led = EnergyLedger(power_cap=100.0, event_cap=100.0, violations_max=5)
    assert led.take(0.0, 1.0) == 0.0          # asked without a packet: nothing
    led.carry(0.3)
    assert led.take(1.0, 0.5) == pytest.approx(0.3)


def test_event_cap_discards_and_logs():
    led = EnergyLedger(power_cap=100.0, event_cap=0.1, violations_max=5)
    led.carry(0.5)
    assert led.take(0.0, 0.5) == pytest.approx(0.1)
    assert led.discarded_event == pytest.approx(0.4) and led.violations == 1 and led.fault is None
    s = led.stats()
    assert s["log"][0]["kind"] == "event_cap" and s["log"][0]["asked_J"] == 0.5


def test_repeated_violations_within_a_second_are_a_fault():
    led = EnergyLedger(power_cap=1.0, event_cap=0.5, violations_max=5)
    for k in range(4):                        # one a second: never 5 within 1 s
        led.carry(0.6)
        led.take(2.0 * k, 0.6)
    assert led.violations == 4 and led.fault is None
    t = 10.0
    for k in range(10):
        led.carry(0.3)
        led.take(t + 0.01 * k, 0.3)           # 3 J in 0.1 s against a 1 J bucket
    assert led.fault is not None and "power cap 1 W" in led.fault and "5 times within 1 s" in led.fault
    assert "\n" not in led.fault


def test_power_cap_refills_at_its_rate():
    led = EnergyLedger(power_cap=2.0, event_cap=10.0, violations_max=100)
    led.carry(100.0)
    assert led.take(0.0, 5.0) == pytest.approx(2.0)          # the bucket: 2 W x 1 s
    assert led.take(0.5, 5.0) == pytest.approx(1.0)          # 0.5 s refill
    assert led.take(10.0, 5.0) == pytest.approx(2.0)         # never more than a full bucket


@pytest.mark.parametrize("kw, match", [
    ({"power_cap": 0.0}, "power_cap"), ({"power_cap": math.nan}, "power_cap"), ({"event_cap": -1.0}, "event_cap"),
    ({"event_cap": math.inf}, "event_cap"), ({"violations_max": 0}, "violations_max"),
    ({"violations_max": 1.5}, "violations_max"),
])
def test_bad_parameters(kw, match):
    args = {"power_cap": 1.0, "event_cap": 1.0, "violations_max": 3} | kw
    with pytest.raises(ValueError, match=match):
        EnergyLedger(**args)


@settings(deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=300), st.integers(1, 50))
def test_ring_is_bounded_and_exact_where_it_says(values, cap):
    r = Ring(cap)
    for v in values:
        r.add(v)
    assert len(r) == len(values) and len(r.kept()) == min(cap, len(values))
    assert sorted(r.kept()) == sorted(values[-cap:])
    assert r.max == max(values) and r.mean == pytest.approx(np.mean(values), rel=1e-9, abs=1e-6)
    assert r.percentile(50) == pytest.approx(np.percentile(values[-cap:], 50))
    assert Ring(4).percentile(99) is None and Ring(4).mean is None and Ring(4).max is None


# -- issue 23: the cap is on the net inflow (what this side did not send first) ----------------
@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.05), st.floats(0.0, 2.0), st.floats(0.0, 2.0)), min_size=1, max_size=150),
       st.floats(0.01, 10.0), st.floats(0.0, 3.0))
def test_credit_beyond_the_cap_only_what_was_sent_in_the_window(evs, P, W):
    """Over any window [t_i, t_j]: credited <= P (t_j - t_i + 1) + what was sent in
    [t_i - W, t_j]; credited <= carried; and the echo credited never exceeds what was sent."""
    led = EnergyLedger(power_cap=P, event_cap=1e9, violations_max=10 ** 6, echo_window=W)
    t, ts, given_, sent = 0.0, [], [], []
    for dt, asked, out in evs:
        t += dt
        led.sent(t, out)
        led.carry(asked)
        given_.append(led.take(t, asked))
        ts.append(t)
        sent.append(out)
    assert led.credited <= led.carried + 1e-12
    assert led.echo_credited <= led.sent_J + 1e-12
    c = np.concatenate([[0.0], np.cumsum(given_)])
    ts, sent = np.asarray(ts), np.asarray(sent)
    for i in range(len(ts)):
        for j in range(i, len(ts)):
            window = sent[(ts >= ts[i] - W) & (ts <= ts[j])].sum()
            assert c[j + 1] - c[i] <= P * (ts[j] - ts[i] + 1.0) + window + 1e-9


def test_two_full_reservoirs_bouncing_their_overflow_never_violate():
    """The genuine direct pair of issue 23: both reservoirs full, echo on, each side sends back
    what it receives (7 W circulating, over the 5 W cap), for 30 s
    (simulated), one event per 5 ms packet and a 10 ms one-way delay: 0 violations, no fault, all
    of it credited.  Before, the cap counted the bounced energy as inflow and faulted."""
    P, period, delay = 5.0, 0.005, 0.010
    a, b = (EnergyLedger(power_cap=P, event_cap=1.0, violations_max=20) for _ in range(2))
    circulating = 7.0 * period                     # [J] per packet
    in_flight = {id(a): [], id(b): []}             # (t_arrival, dE) on the way to each side
    for k in range(int(30.0 / period)):
        t = k * period
        for me, other in ((a, b), (b, a)):
            due = [e for ta, e in in_flight[id(me)] if ta <= t]
            in_flight[id(me)] = [(ta, e) for ta, e in in_flight[id(me)] if ta > t]
            got = 0.0
            for e in due:
                me.carry(e)
                got += e
            me.take(t, got)
            # full reservoir: the credit is overflow, sent straight back (with what it harvests,
            # also overflow: 7 W in all)
            me.sent(t, circulating)
            in_flight[id(other)].append((t + delay, circulating))
    for led in (a, b):
        assert led.violations == 0 and led.fault is None, led.stats()
        assert led.credited == pytest.approx(led.carried, rel=1e-9)
        assert led.credited / 30.0 > P                # more than the cap went round: as echo
    # a peer that sends the same without this side having sent anything is still capped
    c = EnergyLedger(power_cap=P, event_cap=1.0, violations_max=20)
    for k in range(int(5.0 / period)):
        c.carry(circulating)
        c.take(k * period, circulating)
    assert c.violations > 0 and c.fault is not None
