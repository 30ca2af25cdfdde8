"""Edges of the receiver's replay window and of the energy ledger that mutants survived:

- the window against an exact set over streams that advance by small steps across the ring's
  wrap and by about one window, with replays of recent sequence numbers;
- a sequence number exactly one window behind the highest is never credited again;
- the receiver's counters, exactly, for a scripted stream;
- the ledger never credits beyond what was carried, even when asked again; its fault window is
  one second, inclusive, counted from the oldest of the last ``violations_max`` violations; its
  log is bounded; ``violations_max = 1`` is allowed.
"""
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.network import ACCEPT, DUPLICATE, STALE
from pspm.runtime.ledger import EnergyLedger
from pspm.runtime.receiver import WINDOW, Receiver
from pspm.runtime.wire import Packet


def pkt(seq, dE=1.0, session=7):
    return Packet(session, seq, 0.0, (0.0,), dE)


moves = st.lists(st.one_of(
    st.tuples(st.just("up"), st.integers(1, 4)),                        # small steps
    st.tuples(st.just("up"), st.integers(WINDOW - 3, WINDOW + 3)),       # about one window
    st.tuples(st.just("replay"), st.integers(0, 12)),                   # a recent one again
    st.tuples(st.just("replay"), st.integers(13, WINDOW - 3)),          # anywhere in the window
    st.tuples(st.just("replay"), st.integers(WINDOW - 2, WINDOW + 2)),  # one about a window back
), min_size=1, max_size=120)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 3 * WINDOW), moves)
def test_window_agrees_with_the_exact_set_across_the_wrap(start, stream):
    r = Receiver()
    seen, high, credited = set(), None, 0.0
    for kind, k in stream:
        if high is None:
            q = start
        elif kind == "up":
            q = high + k
        else:
            q = max(high - k, 0)
        code, credit = r.offer(pkt(q))
        fresh = q not in seen and (high is None or q > high - WINDOW)
        assert (credit == 1.0) == fresh, (q, high)
        assert code == (ACCEPT if high is None or q > high else (STALE if fresh else DUPLICATE))
        credited += credit
        seen.add(q)
        high = q if high is None else max(high, q)
    assert r.credited == pytest.approx(credited)
    assert len(r._seen.flags) == WINDOW                         # memory stays one window


def test_one_window_behind_the_highest_is_never_credited():
    r = Receiver()
    assert r.offer(pkt(0)) == (ACCEPT, 1.0)                      # a first packet with seq 0
    assert r.offer(pkt(WINDOW + 5)) == (ACCEPT, 1.0)
    assert r.offer(pkt(5)) == (DUPLICATE, 0.0)                   # exactly WINDOW behind: below it
    assert r.offer(pkt(6)) == (STALE, 1.0)                       # just inside: first seen, credited
    assert r.offer(pkt(6)) == (DUPLICATE, 0.0)


def test_counters_of_a_scripted_stream():
    r = Receiver()
    for q, dE in [(0, 0.1), (2, 0.2), (1, 0.3), (2, 0.2), (3, 0.4), (1, 0.3), (5, 0.5)]:
        r.offer(pkt(q, dE))
    r.offer(pkt(0, 0.7, session=8))                              # the peer restarted: one restart
    r.offer(pkt(4, 0.6))                                         # a late one of its earlier life
    s = r.stats()
    assert s == {"accepted": 5, "stale": 2, "duplicates": 2, "sessions_followed": 2, "restarts": 1,
                 "retired_packets": 1, "credited_J": pytest.approx(0.1 + 0.2 + 0.3 + 0.4 + 0.5 + 0.7 + 0.6)}


def test_ledger_never_credits_beyond_what_was_carried_when_asked_again():
    led = EnergyLedger(power_cap=100.0, event_cap=100.0, violations_max=5)
    led.carry(1.0)
    assert led.take(0.0, 1.0) == pytest.approx(1.0)
    assert led.take(0.1, 0.5) == 0.0                             # nothing new was carried
    led.carry(0.2)
    assert led.take(0.2, 0.5) == pytest.approx(0.2)
    assert led.credited == pytest.approx(1.2) and led.carried == pytest.approx(1.2)


def _violate(led, times):
    for t in times:
        led.carry(1.0)
        led.take(t, 1.0)                                         # each over the 0.1 J event cap


@pytest.mark.parametrize("times, fault", [
    ((0.0, 0.6, 1.2), False),             # 3 within 1.2 s, no 3 within 1 s (the oldest counts)
    ((0.0, 0.5, 1.0), True),              # exactly 1 s: inclusive
    ((0.0, 0.9, 1.5, 1.8), True),         # the last three within 0.9 s
    ((0.0, 1.5, 3.0, 4.5, 6.0), False),
])
def test_ledger_fault_window_is_one_second_from_the_oldest_of_the_last(times, fault):
    led = EnergyLedger(power_cap=100.0, event_cap=0.1, violations_max=3)
    _violate(led, times)
    assert led.violations == len(times)
    assert (led.fault is not None) == fault
    if fault:
        assert "event cap 0.1 J" in led.fault and "3 times within 1 s" in led.fault


def test_ledger_log_is_bounded_and_one_violation_may_be_the_limit():
    led = EnergyLedger(power_cap=1e6, event_cap=0.1, violations_max=10 ** 6)
    _violate(led, [2.0 * k for k in range(100)])
    log = led.stats()["log"]
    assert len(log) == 32 and log[-1]["t"] == 198.0 and log[0]["t"] == 2.0 * 68
    one = EnergyLedger(power_cap=1.0, event_cap=0.1, violations_max=1)
    _violate(one, [0.0])
    assert one.fault is not None and "1 times within 1 s" in one.fault
    assert one.stats()["log"][0]["credited_J"] == pytest.approx(0.1)
