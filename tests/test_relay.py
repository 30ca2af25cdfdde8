"""The UDP relay and the channel model it shares with the simulator.

Pure part: ``draw_copies`` statistics and invariants, ``make_schedule`` unchanged by the refactor
(same signature, same draws for a seed).  Socket part, on loopback with ephemeral ports: loss,
duplication, delay lower bound and reordering in binomial/analytic bands; partitions, delays and
trace rows exactly, under a fake clock; both directions; datagrams of any content and size;
busy ports; the ``pspm relay`` command line, including SIGTERM/SIGINT.  No test asserts an upper
bound on wall-clock time (the host stalls up to ~100 ms at random): waits only guard hangs.
"""
import inspect
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pspm.cli import main as cli_main
from pspm.network.channel import draw_copies, load_delay_spec, make_schedule
from pspm.runtime.relay import Relay, parse_addr
from pspm.scenarios import resolve

HOST = "127.0.0.1"
HANG = 30.0           # [s] guard against a hung test only; never a timing assertion


def relay_main(argv):
    """``pspm relay ARGV`` through the one parser tree; returns the exit code."""
    return cli_main(["relay", *argv])


def five_sigma(n, p):
    """Band [lo, hi] holding a Binomial(n, p) count with probability > 1 - 6e-7."""
    s = 5.0 * math.sqrt(n * p * (1.0 - p))
    return n * p - s, n * p + s


def net_cfg(loss=0.0, duplicate=0.0, kind="uniform", dmin=0.0, dmax=0.0, file=None, seed=3):
    sets = [f"network.loss={loss}", f"network.duplicate={duplicate}", f'network.delay.kind="{kind}"',
            f"network.delay.min={dmin}", f"network.delay.max={dmax}"]
    if file is not None:
        sets.append(f'network.delay.file="{file}"')
    return resolve("contact", sets, seed=seed)


def wait_for(cond, what):
    t_end = time.monotonic() + HANG
    while not cond():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


class Endpoint:
    """A UDP socket standing for one side: sends to the relay, records what it receives."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind((HOST, 0))
        self.sock.settimeout(0.02)
        self.addr = self.sock.getsockname()
        self.got = []                   # (datagram, receive time [s], source address)
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._collect, daemon=True)
        self._thread.start()

    def _collect(self):
        while not self._halt.is_set():
            try:
                data, src = self.sock.recvfrom(70000)
            except OSError:              # TimeoutError included
                continue
            self.got.append((data, time.monotonic(), src))

    def send(self, data, to):
        self.sock.sendto(data, to)

    def close(self):
        self._halt.set()
        self._thread.join()
        self.sock.close()


class FakeClock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


@contextmanager
def running_relay(cfg, **kw):
    """(relay, master endpoint, slave endpoint) with the relay running in a thread."""
    master, slave = Endpoint(), Endpoint()
    try:
        with Relay(cfg=cfg, listen_master=(HOST, 0), listen_slave=(HOST, 0), master_addr=master.addr,
                   slave_addr=slave.addr, **kw) as relay:
            errors = []

            def run():
                try:
                    relay.run()
                except BaseException as exc:  # noqa: BLE001 - surfaced by the test, not lost in a thread
                    errors.append(exc)

            th = threading.Thread(target=run, daemon=True)
            th.start()
            wait_for(lambda: relay.t0 is not None, "the relay to start")
            try:
                yield relay, master, slave
            finally:
                relay.stop()
                th.join(HANG)
            assert not th.is_alive()
            assert not errors, errors
    finally:
        master.close()
        slave.close()


def stamped(i):
    return f"{i} {time.monotonic()!r}".encode()


def send_paced(ep, to, n, gap=0.0005):
    """n datagrams 'index send_time', one every ``gap`` s (bursts must not fill kernel queues)."""
    for i in range(n):
        ep.send(stamped(i), to)
        time.sleep(gap)


def settle(relay, direction, n_sent, ep):
    """Wait until the relay has read n_sent datagrams of a direction and sent all their copies
    (its counts are then final), and ``ep`` has received every forwarded copy."""
    wait_for(lambda: relay.stats()[direction]["received"] >= n_sent and relay.pending == 0,
             f"the relay to handle {n_sent} datagrams")
    fwd = relay.stats()[direction]["forwarded"]
    wait_for(lambda: len(ep.got) >= fwd, f"{fwd} forwarded copies")
    return relay.stats()[direction]


def drain(relay, ep, direction, n_sent):
    """``settle``, then ``ep``'s (index, send time, receive time, source) rows."""
    settle(relay, direction, n_sent, ep)
    rows = []
    for data, t_rx, src in ep.got:
        i, t_tx = data.split()
        rows.append((int(i), float(t_tx), t_rx, src))
    return rows


def check_counts(s, partitioned=0):
    """Each received datagram is partitioned or becomes 1 or 2 copies, each lost or forwarded."""
    assert s["partitioned"] == partitioned
    assert s["errors"] == 0
    assert s["forwarded"] + s["lost"] + s["overflow"] == s["received"] - s["partitioned"] + s["duplicated"]


# -- the channel model, pure ----------------------------------------------------------------
def test_draw_copies_statistics():
    n, loss, dup = 20000, 0.3, 0.5
    seqs = np.arange(1000, 1000 + n)
    spec = {"kind": "uniform", "min": 0.02, "max": 0.04}
    copy_seqs, delays, lost = draw_copies(np.random.default_rng(0), seqs, delay_spec=spec, loss=loss,
                                          duplicate=dup)
    m = len(copy_seqs)
    assert copy_seqs.dtype == np.int64 and delays.shape == lost.shape == (m,)
    assert np.array_equal(copy_seqs[:n], seqs)                 # originals first, then duplicates
    lo, hi = five_sigma(n, dup)
    assert lo <= m - n <= hi
    assert np.all(np.diff(copy_seqs[n:]) > 0) and np.isin(copy_seqs[n:], seqs).all()
    lo, hi = five_sigma(m, loss)
    assert lo <= lost.sum() <= hi
    assert np.all((delays >= 0.02) & (delays <= 0.04))
    # uniform: mean (a + b) / 2, standard deviation (b - a) / sqrt(12)
    assert abs(delays.mean() - 0.03) <= 5 * 0.02 / math.sqrt(12) / math.sqrt(m)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 50), loss=st.sampled_from([0.0, 0.25, 1.0]), dup=st.sampled_from([0.0, 0.5, 1.0]),
       kind=st.sampled_from(["uniform", "constant", "trace1", "trace2"]), direction=st.integers(0, 1),
       seed=st.integers(0, 2 ** 32 - 1), offset=st.integers(0, 10 ** 6))
def test_draw_copies_invariants(n, loss, dup, kind, direction, seed, offset):
    trace = (np.arange(1.0, 15.0).reshape(7, 2) / 100 if kind == "trace2"
             else np.array([[0.01], [0.02], [0.05]]))
    spec = {"kind": "trace" if kind.startswith("trace") else kind, "min": 0.01, "max": 0.05, "_trace": trace}
    seqs = offset + np.arange(n)
    copy_seqs, delays, lost = draw_copies(np.random.default_rng(seed), seqs, delay_spec=spec, loss=loss,
                                          duplicate=dup, direction=direction)
    counts = np.bincount(copy_seqs - offset, minlength=n) if n else np.zeros(0, int)
    assert np.all((counts == 1) | (counts == 2))
    assert len(copy_seqs) == {0.0: n, 1.0: 2 * n}.get(dup, len(copy_seqs))
    assert lost.sum() == {0.0: 0, 1.0: len(copy_seqs)}.get(loss, lost.sum())
    assert np.all((delays >= 0.01) & (delays <= 0.05 if kind != "trace2" else delays <= 0.14))
    if kind == "constant":
        assert np.all(delays == 0.01)
    if kind.startswith("trace"):
        col = trace[:, min(direction, trace.shape[1] - 1)]
        assert np.array_equal(delays, col[copy_seqs % len(col)])          # trace[seq % len]
    again = draw_copies(np.random.default_rng(seed), seqs, delay_spec=spec, loss=loss, duplicate=dup,
                        direction=direction)
    for a, b in zip((copy_seqs, delays, lost), again, strict=True):
        assert np.array_equal(a, b)


def test_load_delay_spec_reads_trace(tmp_path):
    f = tmp_path / "d.csv"
    f.write_text("# m->s, s->m\n0.1, 0.2\n0.3, 0.4\n")
    cfg = net_cfg(kind="trace", file=f)
    spec = load_delay_spec(cfg["network"]["delay"])
    assert np.array_equal(spec["_trace"], [[0.1, 0.2], [0.3, 0.4]])
    assert "_trace" not in cfg["network"]["delay"]                      # the config is not touched
    _, d1, _ = draw_copies(np.random.default_rng(0), [0, 1, 2], delay_spec=spec, loss=0, duplicate=0,
                           direction=1)
    assert np.array_equal(d1, [0.2, 0.4, 0.2])
    assert "_trace" not in load_delay_spec(net_cfg(kind="uniform")["network"]["delay"])


def _make_schedule_draws_before_refactor(rng, n_sent, spec, loss, duplicate, direction):
    """The draw order of make_schedule as it was before draw_copies: dup, delays, loss."""
    seq = np.arange(n_sent)
    dup = rng.random(n_sent) < duplicate
    seqs = np.concatenate([seq, seq[dup]])
    if spec["kind"] == "trace":
        col = spec["_trace"][:, min(direction, spec["_trace"].shape[1] - 1)]
        delays = col[seqs % len(col)]
    elif spec["kind"] == "constant":
        delays = np.full(len(seqs), spec["min"])
    else:
        delays = rng.uniform(spec["min"], spec["max"], len(seqs))
    lost = rng.random(len(seqs)) < loss
    return seqs, delays, lost


@pytest.mark.parametrize("kind", ["uniform", "constant", "trace"])
@pytest.mark.parametrize("direction", [0, 1])
def test_make_schedule_same_draws_as_before(kind, direction):
    spec = {"kind": kind, "min": 0.1, "max": 0.7, "_trace": np.array([[0.1, 0.5], [0.3, 0.2], [0.7, 0.4]])}
    kw = {"n_sent": 400, "period": 0.005, "Ts": 0.001, "n_ticks": 10 ** 6, "delay_spec": spec, "loss": 0.2,
          "duplicate": 0.4, "direction": direction}
    s = make_schedule(np.random.default_rng(11), **kw)
    seqs, delays, lost = _make_schedule_draws_before_refactor(np.random.default_rng(11), 400, spec, 0.2, 0.4,
                                                              direction)
    assert s.n_lost == lost.sum()
    order = np.lexsort((np.arange(len(seqs))[~lost], (seqs * 0.005 + delays)[~lost]))
    kept_seq, kept_delay = seqs[~lost][order], delays[~lost][order]
    # same multiset of (seq, delay) arrivals; ticks are the first at or after arrival
    assert (sorted(zip(s.seq.tolist(), s.delay.tolist(), strict=True))
            == sorted(zip(kept_seq.tolist(), kept_delay.tolist(), strict=True)))


def test_make_schedule_signature_and_determinism():
    params = list(inspect.signature(make_schedule).parameters)
    assert params == ["rng", "n_sent", "period", "Ts", "n_ticks", "delay_spec", "loss", "duplicate",
                      "direction", "send_times", "loss_model"]
    spec = {"kind": "uniform", "min": 0.1, "max": 0.7}
    kw = {"n_sent": 300, "period": 0.005, "Ts": 0.001, "n_ticks": 10 ** 6, "delay_spec": spec, "loss": 0.3,
          "duplicate": 0.3}
    a, b = (make_schedule(np.random.default_rng(42), **kw) for _ in range(2))
    c = make_schedule(np.random.default_rng(43), **kw)
    for f in ("tick", "seq", "delay"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert a.n_lost == b.n_lost and a.n_sent == b.n_sent == 300
    assert not np.array_equal(a.seq, c.seq)
    t = np.cumsum(np.full(300, 0.02))
    v1, v2 = (make_schedule(np.random.default_rng(42), **kw, send_times=t) for _ in range(2))
    assert np.array_equal(v1.tick, v2.tick) and np.array_equal(v1.seq, v2.seq)


# -- the relay on loopback --------------------------------------------------------------------
def test_relay_loss_band():
    n, loss = 600, 0.3
    with running_relay(net_cfg(loss=loss)) as (relay, master, slave):
        send_paced(master, relay.listen_master_addr, n)
        rows = drain(relay, slave, "1->2", n)
        s = relay.stats()["1->2"]
    distinct = {r[0] for r in rows}
    lo, hi = five_sigma(n, 1 - loss)
    assert lo <= len(distinct) <= hi
    assert len(rows) == len(distinct) == s["forwarded"]          # no duplication asked
    assert s["received"] == n and s["duplicated"] == 0
    check_counts(s)


def test_relay_duplicate_band():
    n, dup = 600, 0.5
    with running_relay(net_cfg(duplicate=dup)) as (relay, master, slave):
        send_paced(master, relay.listen_master_addr, n)
        rows = drain(relay, slave, "1->2", n)
        s = relay.stats()["1->2"]
    counts = np.bincount([r[0] for r in rows], minlength=n)
    assert np.all((counts == 1) | (counts == 2))                  # nothing lost, at most 2 copies
    lo, hi = five_sigma(n, dup)
    assert lo <= (counts == 2).sum() <= hi
    assert (counts == 2).sum() == s["duplicated"] and s["lost"] == 0
    check_counts(s)


def test_relay_delay_lower_bound():
    n = 400
    with running_relay(net_cfg(dmin=0.020, dmax=0.040, loss=0.1, duplicate=0.3)) as (relay, master, slave):
        send_paced(master, relay.listen_master_addr, n)
        rows = drain(relay, slave, "1->2", n)
    assert rows
    # a copy leaves the relay no earlier than its arrival + delay >= send time + 20 ms
    early = [(i, t_rx - t_tx) for i, t_tx, t_rx, _ in rows if t_rx - t_tx < 0.020 - 0.001]
    assert not early, early[:5]


def test_relay_reorders_with_wide_delay_spread():
    n = 400
    with running_relay(net_cfg(dmin=0.0, dmax=0.100)) as (relay, master, slave):
        send_paced(master, relay.listen_master_addr, n, gap=0.001)
        rows = drain(relay, slave, "1->2", n)
    order = np.array([r[0] for r in rows])
    assert sorted(order) == list(range(n))
    assert np.sum(np.diff(order) < 0) > 0                         # some packet overtook another


def test_relay_both_directions_and_sources():
    n = 50
    with running_relay(net_cfg(dmin=0.001, dmax=0.005)) as (relay, master, slave):
        send_paced(master, relay.listen_master_addr, n)
        send_paced(slave, relay.listen_slave_addr, n)
        to_slave = drain(relay, slave, "1->2", n)
        to_master = drain(relay, master, "2->1", n)
        srcs = ({r[3] for r in to_slave}, {r[3] for r in to_master})
        expected = ({relay.listen_slave_addr}, {relay.listen_master_addr})
        st_ = relay.stats()
    assert sorted(r[0] for r in to_slave) == list(range(n))
    assert sorted(r[0] for r in to_master) == list(range(n))
    # each side sees the relay at the address it sends to
    assert srcs == expected
    for d in ("1->2", "2->1"):
        assert st_[d]["received"] == st_[d]["forwarded"] == n
        check_counts(st_[d])


def test_relay_forwards_any_datagram_unparsed():
    rng = np.random.default_rng(5)
    junk = [b"", b"\0", b"\xff" * 3, b"PSPM" + bytes(40), bytes(65000),
            bytes(rng.integers(0, 256, 65507, np.uint8))]             # the largest IPv4 UDP payload
    junk += [bytes(rng.integers(0, 256, int(k), np.uint8)) for k in rng.integers(0, 2000, 100)]
    with running_relay(net_cfg()) as (relay, master, slave):
        for j in junk:
            master.send(j, relay.listen_master_addr)
            slave.send(j, relay.listen_slave_addr)
            time.sleep(0.0005)
        for d, ep in (("1->2", slave), ("2->1", master)):
            settle(relay, d, len(junk), ep)
        # still relaying after all of it
        master.send(b"after", relay.listen_master_addr)
        settle(relay, "1->2", len(junk) + 1, slave)
        st_ = relay.stats()
        got = ([g[0] for g in slave.got if g[0] != b"after"], [g[0] for g in master.got])
    for d, received in zip(("1->2", "2->1"), got, strict=True):
        assert sorted(received) == sorted(junk)                   # forwarded byte for byte
        assert st_[d]["bytes"] == sum(map(len, junk)) + (5 if d == "1->2" else 0)
        check_counts(st_[d])


def test_partition_drops_what_arrives_inside_it():
    clock = FakeClock()
    cfg = net_cfg(kind="constant", dmin=0.0, dmax=0.0)
    with running_relay(cfg, clock=clock, partitions=[(1.0, 2.0), (5.0, 6.0)]) as (relay, master, slave):
        assert relay.t0 == 100.0
        sent = 0
        for phase, t in (("before", 100.5), ("during", 101.5), ("after", 102.5), ("during2", 105.0)):
            clock.t = t
            for i in range(20):
                master.send(f"{phase} {i}".encode(), relay.listen_master_addr)
            sent += 20
            wait_for(lambda n=sent: relay.stats()["1->2"]["received"] >= n, f"the {phase} datagrams")
        clock.t = 107.0
        master.send(b"end 0", relay.listen_master_addr)
        s = settle(relay, "1->2", sent + 1, slave)
        phases = [g[0].split()[0].decode() for g in slave.got]
    assert sorted(set(phases)) == ["after", "before", "end"]
    assert phases.count("before") == phases.count("after") == 20
    check_counts(s, partitioned=40)


def test_copies_leave_at_arrival_plus_delay_on_the_relay_clock():
    clock = FakeClock(t=0.0)
    with running_relay(net_cfg(kind="constant", dmin=5.0, dmax=5.0), clock=clock) as (relay, master, slave):
        clock.t = 1.0
        master.send(b"x", relay.listen_master_addr)
        wait_for(lambda: relay.pending == 1, "the datagram to be queued")
        clock.t = 5.9                            # 4.9 s after its arrival: still in flight
        time.sleep(0.2)
        assert slave.got == [] and relay.pending == 1
        clock.t = 6.0
        wait_for(lambda: len(slave.got) == 1, "the copy due at 6.0 s")
        assert slave.got[0][0] == b"x" and relay.pending == 0


def test_trace_row_is_the_datagram_index_per_direction(tmp_path):
    f = tmp_path / "trace.csv"
    f.write_text("1.0, 10.0\n3.0, 20.0\n")
    clock = FakeClock(t=0.0)
    with running_relay(net_cfg(kind="trace", file=f), clock=clock) as (relay, master, slave):
        for i in range(3):                       # delays 1, 3, 1 s (rows 0, 1, 0 of column 0)
            master.send(b"m%d" % i, relay.listen_master_addr)
        slave.send(b"s0", relay.listen_slave_addr)  # 10 s (row 0 of column 1)
        wait_for(lambda: relay.pending == 4, "four queued copies")
        clock.t = 1.5
        wait_for(lambda: len(slave.got) == 2, "the copies due at 1 s")
        assert sorted(g[0] for g in slave.got) == [b"m0", b"m2"]
        clock.t = 9.0
        wait_for(lambda: len(slave.got) == 3, "the copy due at 3 s")
        assert slave.got[2][0] == b"m1" and master.got == []
        clock.t = 10.0
        wait_for(lambda: len(master.got) == 1, "the slave's copy due at 10 s")


def test_relay_seed_fixes_each_directions_fate():
    clock = FakeClock(t=0.0)
    outcomes = []
    for _ in range(2):
        cfg = net_cfg(loss=0.5, duplicate=0.5, kind="constant", dmin=0.0, dmax=0.0)
        with running_relay(cfg, clock=clock, seed=123) as (relay, master, slave):
            for i in range(100):
                master.send(b"%d" % i, relay.listen_master_addr)
            settle(relay, "1->2", 100, slave)
            outcomes.append(sorted(int(g[0]) for g in slave.got))
    assert outcomes[0] == outcomes[1]


def test_relay_rejects_bad_partitions():
    with pytest.raises(ValueError, match=r"partitions\[0\]"):
        Relay(cfg=net_cfg(), listen_master=(HOST, 0), listen_slave=(HOST, 0), master_addr=(HOST, 9),
              slave_addr=(HOST, 9), partitions=[(2.0, 1.0)])


@pytest.mark.parametrize("busy", ["listen_master", "listen_slave"])
def test_binding_a_busy_port_names_the_address(busy):
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind((HOST, 0))
    port = holder.getsockname()[1]
    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind((HOST, 0))
    free_port = free.getsockname()[1]
    free.close()
    # listen_master is bound first: when listen_slave is the busy one, it must be closed again
    addrs = ({"listen_master": (HOST, port), "listen_slave": (HOST, 0)} if busy == "listen_master"
             else {"listen_master": (HOST, free_port), "listen_slave": (HOST, port)})
    try:
        with pytest.raises(OSError, match=re.escape(f"{HOST}:{port}")) as exc:
            Relay(cfg=net_cfg(), master_addr=(HOST, 9), slave_addr=(HOST, 9), **addrs)
        assert busy in str(exc.value)
        # the socket bound before the failure was closed: its port is free again
        again = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        again.bind((HOST, free_port))
        again.close()
    finally:
        holder.close()


def test_closed_relay_refuses_to_run():
    relay = Relay(cfg=net_cfg(), listen_master=(HOST, 0), listen_slave=(HOST, 0), master_addr=(HOST, 9),
                  slave_addr=(HOST, 9))
    relay.close()
    relay.close()                                # idempotent
    assert relay.closed
    with pytest.raises(ValueError, match="closed"):
        relay.run(duration=0.01)


def test_run_returns_after_duration_on_the_relay_clock():
    clock = FakeClock(t=0.0)
    with Relay(cfg=net_cfg(), listen_master=(HOST, 0), listen_slave=(HOST, 0), master_addr=(HOST, 9),
               slave_addr=(HOST, 9), clock=clock) as relay:
        th = threading.Thread(target=relay.run, kwargs={"duration": 2.0})
        th.start()
        wait_for(lambda: relay.t0 is not None, "the relay to start")
        clock.t = 2.0
        th.join(HANG)
        assert not th.is_alive()
        stop = threading.Event()
        stop.set()
        relay.run(stop_event=stop)              # returns at once
        assert relay.t0 == 0.0                  # partitions keep counting from the first run


# -- the command line ---------------------------------------------------------------------------
def test_parse_addr():
    assert parse_addr("127.0.0.1:9000") == ("127.0.0.1", 9000)
    assert parse_addr("[::1]:9000") == ("::1", 9000)
    assert parse_addr("localhost:0", allow_zero=True) == ("localhost", 0)
    for bad in ("9000", "127.0.0.1", ":9000", "h:x", "h:70000", "h:0", "::1:9000"):
        with pytest.raises(ValueError, match="HOST:PORT|port"):
            parse_addr(bad)


BASE = ["--config", "contact", "--listen-master", f"{HOST}:0", "--listen-slave", f"{HOST}:0",
        "--master", f"{HOST}:9", "--slave", f"{HOST}:9"]


def _with(argv, flag, value):
    out = list(argv)
    out[out.index(flag) + 1] = value
    return out


@pytest.mark.parametrize("argv, message", [
    (_with(BASE, "--listen-master", "localhost"), "HOST:PORT"),
    (_with(BASE, "--master", "127.0.0.1:99999"), "65535"),
    (_with(BASE, "--slave", "127.0.0.1:0"), "1..65535"),
    (BASE + ["--partition", "5:2"], "T0:T1"),
    (BASE + ["--duration", "-1"], "duration"),
    (_with(BASE, "--config", "no-such-scenario"), "unknown scenario"),
    (BASE + ["--set", "network.loss=2"], "network.loss"),
    (BASE + ["--set", "network.bogus=1"], "network.bogus"),
    (BASE + ["--stats", "/no/such/dir/s.json"], "--stats"),
])
def test_cli_bad_input_exits_2_with_one_error_line(argv, message, capsys):
    assert relay_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "error:" in err[-1] and message in err[-1]


def test_cli_busy_port_is_a_clear_error(capsys):
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind((HOST, 0))
    port = holder.getsockname()[1]
    try:
        assert relay_main(_with(BASE, "--listen-slave", f"{HOST}:{port}")) == 1
    finally:
        holder.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{HOST}:{port}" in err[0] and "listen_slave" in err[0]


def test_cli_duration_writes_stats(tmp_path, capsys):
    out = tmp_path / "stats.json"
    argv = BASE + ["--duration", "0.2", "--seed", "4", "--partition", "0:0.1", "--stats", str(out)]
    assert relay_main(argv) == 0
    doc = json.loads(out.read_text())
    assert doc["seed"] == 4 and doc["partitions"] == [[0.0, 0.1]]
    assert set(doc["stats"]) == {"1->2", "2->1"}
    assert doc["stats"]["1->2"]["received"] == 0
    assert "pspm relay:" in capsys.readouterr().err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_cli_signal_stops_cleanly(sig, tmp_path):
    master, slave = Endpoint(), Endpoint()
    stats = tmp_path / "stats.json"
    argv = [sys.executable, "-m", "pspm", "relay", "--config", "contact",
            "--set", "network.delay.min=0.001", "--set", "network.delay.max=0.002",
            "--listen-master", f"{HOST}:0", "--listen-slave", f"{HOST}:0",
            "--master", f"{HOST}:{master.addr[1]}", "--slave", f"{HOST}:{slave.addr[1]}",
            "--stats", str(stats)]
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stderr.readline()
        m = re.search(r"master -> 127\.0\.0\.1:(\d+) .*slave -> 127\.0\.0\.1:(\d+) ", line)
        assert m, line
        lm, ls = (HOST, int(m.group(1))), (HOST, int(m.group(2)))
        for i in range(10):
            master.send(b"m%d" % i, lm)
            slave.send(b"s%d" % i, ls)
        wait_for(lambda: len(slave.got) == 10 and len(master.got) == 10, "the relayed datagrams")
        proc.send_signal(sig)
        assert proc.wait(HANG) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
        master.close()
        slave.close()
    doc = json.loads(stats.read_text())
    for d in ("1->2", "2->1"):
        assert doc["stats"][d]["received"] == doc["stats"][d]["forwarded"] == 10
    # the sockets were closed: the listen ports can be bound again
    for addr in (lm, ls):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(addr)
        s.close()


def test_partition_counted_from_the_first_datagram():
    """partition_from="first": the window starts at the first datagram, not at the relay's start."""
    from pspm.runtime.relay import Relay
    from pspm.scenarios import resolve

    cfg = resolve("contact", ['network.delay={kind="constant", min=0.0, max=0.0}'])
    now = [100.0]
    clock = lambda: now[0]
    with Relay(cfg=cfg, listen_master=("127.0.0.1", 0), listen_slave=("127.0.0.1", 0),
               master_addr=("127.0.0.1", 9), slave_addr=("127.0.0.1", 9), partitions=[(1.0, 2.0)],
               clock=clock, partition_from="first") as r:
        r.run(duration=0.0)                    # the relay starts at t = 100 s
        for t in (105.0, 105.5, 106.2, 106.9, 107.5):   # first datagram at 105 s: window 106-107 s
            r._admit(0, b"x", t)
        st = r.stats()["1->2"]
    assert st["partitioned"] == 2
    with pytest.raises(ValueError, match="partition_from"):
        Relay(cfg=cfg, listen_master=("127.0.0.1", 0), listen_slave=("127.0.0.1", 0),
              master_addr=("127.0.0.1", 9), slave_addr=("127.0.0.1", 9), partition_from="later")


# -- floods -------------------------------------------------------------------------------------
def test_relay_forwards_only_between_its_two_peers():
    """A third socket floods both listening sockets: nothing of it is received, forwarded or
    queued (the sockets are connected to their peers), and the genuine traffic still flows."""
    with running_relay(net_cfg()) as (relay, master, slave):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
            for i in range(5000):
                stranger.sendto(b"flood %d" % i, relay.listen_master_addr)
                stranger.sendto(b"flood %d" % i, relay.listen_slave_addr)
        send_paced(master, relay.listen_master_addr, 20)
        send_paced(slave, relay.listen_slave_addr, 20)
        settle(relay, "1->2", 20, slave)
        settle(relay, "2->1", 20, master)
        st_ = relay.stats()
        got = [g[0] for g in slave.got + master.got]
    for d in ("1->2", "2->1"):
        assert st_[d]["received"] == st_[d]["forwarded"] == 20
    assert not any(g.startswith(b"flood") for g in got)


def test_relay_queue_is_bounded_under_a_flood():
    """A configured peer floods the relay while every copy waits 10 s (a fake clock): the queue
    holds at most ``queue_max`` copies, the rest are counted as overflow, and the counts add up."""
    clock = FakeClock()
    cfg = net_cfg(kind="constant", dmin=10.0, dmax=10.0, duplicate=0.5)
    with running_relay(cfg, clock=clock, queue_max=300, queue_bytes=1 << 20) as (relay, master, slave):
        n = 2000
        for i in range(n):
            master.send(b"%d" % i, relay.listen_master_addr)
            if i % 200 == 199:
                wait_for(lambda k=i + 1: relay.stats()["1->2"]["received"] >= k * 0.5, "the relay to read")
        wait_for(lambda: relay.stats()["1->2"]["received"] + 0 >= n * 0.5, "the flood to be read")
        time.sleep(0.2)
        s = relay.stats()["1->2"]
        assert relay.pending <= 300
        assert s["overflow"] >= s["received"] - 300
        assert s["lost"] + s["overflow"] + relay.pending == s["received"] + s["duplicated"]
        clock.t += 20.0
        s = settle(relay, "1->2", s["received"], slave)
    assert s["forwarded"] == len(slave.got) <= 300
    # bytes bound too: big datagrams fill it before the count does
    with running_relay(cfg, clock=FakeClock(), queue_max=10 ** 6, queue_bytes=100_000) as (relay, master, slave):
        for i in range(100):
            master.send(bytes(10_000), relay.listen_master_addr)
            time.sleep(0.0005)
        wait_for(lambda: relay.stats()["1->2"]["received"] >= 50, "the big datagrams")
        time.sleep(0.1)
        assert relay.pending <= 10
        assert relay.stats()["1->2"]["overflow"] > 0
