"""The side's servo loop in-process, on a fake clock and a fake network: scripted datagrams of
a genuine peer (a completed handshake, sealed packets) arrive at chosen times, and what the
side sends is opened by that peer.  No shared checker needed.

- every distinct packet's dE is credited exactly once (duplicates and reordering included), at
  the first event after it was taken, and the received energy starts again from 0 after each
  event;
- the overflow dE_x of an event leaves with exactly one packet;
- a packet stamped later than the current tick waits for the tick that reaches its send time;
- the samples bound of (5) uses each tick's real length: a stall is one long tick.
"""
import numpy as np
import pytest

from pspm.runtime import wire
from pspm.runtime.devices import SimDevice
from pspm.runtime.session import Transport
from pspm.runtime.side import Side
from pspm.scenarios import resolve

T0 = 1000.0                  # the fake clock's start [s]
KEY = bytes(range(32))


class FakeClock:
    """Advances 2 us per reading and by the requested amount per sleep; jumps ``stall`` [s] once
    when it first passes T0 + ``stall_at``."""

    def __init__(self, stall_at=None, stall=0.0):
        self.now, self.stall_at, self.stall = T0, stall_at, stall

    def clock(self):
        self.now += 2e-6
        if self.stall_at is not None and self.now > T0 + self.stall_at:
            self.now += self.stall
            self.stall_at = None
        return self.now

    def sleep(self, dt):
        self.now += max(dt, 0.0)


class FakeNet:
    """The side's socket: scripted datagrams arrive at their times; what the side sends goes to
    the peer's transport (its handshake answered at once, its data packets opened and kept)."""

    def __init__(self, fc, peer):
        self.fc, self.peer = fc, peer
        self.inbox = []              # (arrival time, datagram), kept sorted
        self.opened = []             # the side's data packets, as the peer opened them

    def deliver(self, t, data):
        self.inbox.append((t, bytes(data)))
        self.inbox.sort(key=lambda e: e[0])

    def send(self, data):
        reason, pkt, reply = self.peer.receive(bytes(data), self.fc.now)
        if reply is not None:
            self.deliver(self.fc.now, reply)
        if pkt is not None:
            self.opened.append(pkt)
        return len(data)

    def recv(self, n):
        if self.inbox and self.inbox[0][0] <= self.fc.now:
            return self.inbox.pop(0)[1]
        raise BlockingIOError

    def close(self):
        pass


def make_side(cfg, side, fc, device=None):
    """A Side on the fake clock with the fake network, its peer's transport handshaken with it
    (the side as slave: the peer's hello taken, its reply taken; the session goes live with the
    side's first data datagram)."""
    s = Side(cfg, side, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=KEY, clock=fc.clock, sleep=fc.sleep,
             device=device if device is not None else "sim")
    s.sock.close()
    peer = Transport(KEY, initiator=side == 2, prologue=wire.prologue(cfg), dof=cfg["dof"], dE_cap=1e9,
                     x_limit=1e9)
    net = FakeNet(fc, peer)
    s.sock = net
    if side == 2:
        (hello,) = peer.poll(T0)
        reason, _, reply = s.transport.receive(hello, T0)
        assert reason == "handshake" and reply is not None
        assert peer.receive(reply, T0)[0] == "handshake" and peer.session is not None
    return s, peer, net


def cfg_of(*sets):
    return resolve("teleop-demo", ["duration=1.0", "pspm.iir=false", "runtime.power_cap=1e6",
                                   "runtime.event_cap=1e6", *sets])


def events(s):
    e = s.events.data()
    return {c: e[:, s.events.cols.index(c)] for c in ("t", "dEy", "dEx", "E", "Dmin_samples", "Dmin_range")}


def test_each_distinct_packet_credited_once_and_reset_at_each_event():
    cfg = cfg_of("slave.Ebar=1.0", "slave.E0=0.0")
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    rng = np.random.default_rng(3)
    sent = []
    for q in range(60):
        t_send = T0 + 0.01 * q
        dE = 1e-5 * (q + 1)
        data = peer.seal(t_send, (-0.05 + 1e-4 * q,), dE)
        arrive = t_send + rng.uniform(0.003, 0.08)           # reordered by the delays
        net.deliver(arrive, data)
        if q % 3 == 0:
            net.deliver(arrive + 0.004, data)                 # and duplicated
        sent.append((t_send, arrive, dE))
    with s:
        s.run(duration=1.0)
    e = events(s)
    ticks = s.servo.data()[:, 0]
    # the tick at which each packet was taken: the first at or after its arrival and send time
    taken = [ticks[np.searchsorted(ticks, max(a, t), side="left")] for t, a, _ in sent]
    dE = np.array([d for *_, d in sent])
    taken = np.array(taken)
    # once each: all that was taken by the last event (what came later waits for the next one)
    assert e["dEy"].sum() == pytest.approx(dE[taken <= e["t"][-1]].sum(), rel=1e-12)
    assert (taken <= e["t"][-1]).sum() > 50
    prev, dues = -np.inf, []
    for te, dey in zip(e["t"], e["dEy"], strict=True):
        due = dE[(taken > prev) & (taken <= te)].sum()
        assert dey == pytest.approx(due, rel=1e-12, abs=1e-18)            # only what came since
        dues.append(due)
        prev = te
    # and the side asked its ledger for no more than that (the ledger would cap a side that
    # forgot to reset what it received: never more than the packets carried)
    assert s.ledger.max_event == pytest.approx(max(dues), rel=1e-12)
    assert s.receiver.stats()["credited_J"] == pytest.approx(dE.sum(), rel=1e-12)


def test_overflow_leaves_with_exactly_one_packet():
    """A full reservoir receiving energy (echo on) sends the overflow back: each event's dE_x is
    carried by the next packet the side sends, and by no other."""
    cfg = cfg_of("slave.Ebar=0.01", "slave.E0=0.01", "pspm.echo=true")
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    for q in range(40):
        t_send = T0 + 0.02 * q
        net.deliver(t_send + 0.01, peer.seal(t_send, (-0.05,), 2e-3))
    with s:
        s.run(duration=1.0)
    e = events(s)
    assert e["dEx"].sum() > 0.02
    got = [p.dE for p in net.opened]
    t_got = [p.t_send for p in net.opened]
    assert len(got) == s.sent and len(got) > 100
    # every event's overflow is in the first packet sent at or after it, and nowhere else
    want = np.zeros(len(got))
    for te, dex in zip(e["t"], e["dEx"], strict=True):
        want[np.searchsorted(t_got, te - 1e-9)] += dex
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-18)


def test_future_stamped_packet_waits_for_its_send_time():
    """A packet stamped 0.3 s ahead of the side's clock, arriving now, is credited (and its
    position taken) only at the first tick at or after its stamp."""
    cfg = cfg_of()
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    net.deliver(T0 + 0.05, peer.seal(T0 + 0.05, (-0.05,), 1e-4))     # an ordinary one first
    net.deliver(T0 + 0.1, peer.seal(T0 + 0.4, (-0.04,), 3e-4))      # stamped 0.3 s ahead
    with s:
        s.run(duration=1.0)
    e = events(s)
    credit = e["t"][e["dEy"] > 0]
    assert len(credit) == 2
    assert credit[0] < T0 + 0.06 and T0 + 0.4 <= credit[1] < T0 + 0.402
    assert e["dEy"][e["dEy"] > 0] == pytest.approx([1e-4, 3e-4])
    sv = s.servo.data()
    y = sv[:, s.servo.cols.index("y2")]
    t = sv[:, 0]
    assert np.all(y[(t > T0 + 0.1) & (t < T0 + 0.4)] == -0.05)       # not taken before its time
    assert y[-1] == -0.04


def test_samples_bound_uses_each_ticks_real_length():
    """A hardware-like device stalled 100 ms: the event after the stall harvests the samples
    bound sum B (|dx| - 2 eps)_+^2 / dt over the ticks' real lengths, the long tick included."""
    cfg = cfg_of('pspm.dmin="samples"', "master.friction=0.0",
                 'operator.phases=[{until=1.0, kind="move", target=0.0}, {until=2.0, kind="hold"}]')
    fc = FakeClock(stall_at=0.3, stall=0.1)
    dev = SimDevice(cfg, 1, clock=fc.clock)
    s, peer, net = make_side(cfg, 1, fc, device=dev)
    # the side (master) sends its hello at its first tick and the peer answers; once the peer's
    # session is live (the side's first data datagram), script its packets every 20 ms
    orig_send = net.send
    scripted = []

    def send(data):
        n = orig_send(data)
        if peer.session is not None and not scripted:
            scripted.append(True)
            for q in range(50):
                ts = fc.now + 0.02 * q
                net.deliver(ts + 0.005, peer.seal(ts, (-0.05,), 0.0))
        return n

    net.send = send
    with s:
        s.run(duration=1.0)
    sv = s.servo.data()
    t, x = sv[:, 0], sv[:, s.servo.cols.index("x1")]
    e = events(s)
    B, eps = 5.0, 0.0
    j = int(np.argmax(np.diff(t)))
    assert np.diff(t)[j] == pytest.approx(0.1, abs=2e-3)             # the long tick
    terms = B * np.maximum(np.abs(np.diff(x)) - 2 * eps, 0.0) ** 2 / np.diff(t)
    k = np.searchsorted(t, e["t"])
    assert np.all(t[k] == e["t"]) and np.any(k > j + 1)
    S = np.concatenate([[0.0], np.cumsum(terms)])
    want = S[k] - S[np.concatenate([[0], k[:-1]])]
    np.testing.assert_allclose(e["Dmin_samples"], want, rtol=1e-9, atol=1e-15)
    # the interval with the stall: its bound would be ~100x larger with the nominal Ts
    i = int(np.searchsorted(k, j + 1))
    assert want[i] > 0
