"""Wire format 3 and its sessions: the layout against the spec (an independent ChaCha20-Poly1305
open), the handshake, a receive path that never raises and never accepts a forged, altered,
replayed or reflected datagram, the rejection reasons of authenticated but bad values, the
replay window, the receiver rule (energy credited once per (session, seq)), key handling, the
benches.  Pure and in-process: no clock but the injected ones, no socket but the bench's."""
import math
import os
import stat
import struct

import pytest
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pspm.bench import crypto_costs, loopback_roundtrip
from pspm.network import ACCEPT, DUPLICATE, STALE
from pspm.runtime import receiver as receiver_mod
from pspm.runtime import session as session_mod
from pspm.runtime import wire
from pspm.runtime.receiver import Receiver
from pspm.runtime.session import ReplayWindow, Transport
from pspm.runtime.wire import (
    HELLO_SIZE,
    INSECURE_KEY,
    OUTCOMES,
    REASONS,
    REPLY_SIZE,
    DecodeStats,
    Packet,
    check_insecure_allowed,
    data_size,
    keygen,
    load_key,
)
from pspm.scenarios import resolve

KEY = bytes(range(32))
CAP = 1.0
PRO = wire.prologue(resolve("teleop-demo"))
# no hypothesis deadlines: this host stalls at random and the first classify call may compile

positions = st.floats(-10.0, 10.0, allow_nan=False)
u64 = st.integers(0, 2 ** 64 - 1)


class Wall:
    """An injected wall clock [ns] that moves on at every reading."""

    def __init__(self, t=10 ** 18):
        self.t = t

    def __call__(self):
        self.t += 1000
        return self.t


def pair(dof=1, key=KEY, prologue=PRO, **kw):
    """(initiator, responder) with a live session on both ends (the first data confirmed)."""
    a = Transport(key, initiator=True, prologue=prologue, dof=dof, dE_cap=CAP, x_limit=10.0, wall_ns=Wall(), **kw)
    b = Transport(key, initiator=False, prologue=prologue, dof=dof, dE_cap=CAP, x_limit=10.0, wall_ns=Wall(), **kw)
    hello = a.poll(0.0)[0]
    why, _, reply = b.receive(hello, 0.0)
    assert why == "handshake" and reply is not None
    assert a.receive(reply, 0.0)[0] == "handshake"
    first = a.seal(0.0, (0.0,) * dof, 0.0)
    assert b.receive(first, 0.0)[0] == "ok"
    assert a.session == b.session is not None
    return a, b


def check(t, data):
    """Transport.receive never raises and returns a documented outcome."""
    why, pkt, reply = t.receive(data, 0.0)
    assert why in OUTCOMES
    assert (pkt is not None) == (why == "ok")
    return why, pkt, reply


# --- format -----------------------------------------------------------------------------------

def test_data_layout_matches_spec():
    a, b = pair(dof=2)
    d = a.seal(1.25, (0.5, -0.25), 0.125)
    assert len(d) == data_size(2) == 8 + 8 + 8 + (1 + 2 + 1) * 8 + 16
    assert d[:8] == b"PSPM\x03\x03\x02\x00"
    assert struct.unpack_from("<Q", d, 8)[0] == a.session
    seq = struct.unpack_from("<Q", d, 16)[0]
    assert seq == 1                                   # the pair's confirming packet was 0
    # an independent open, from the spec: the session key of this direction, the nonce of
    # Noise's ChaChaPoly (4 zero bytes, the u64 little-endian), the 24 header bytes as AD
    nonce = b"\0\0\0\0" + seq.to_bytes(8, "little")
    plain = ChaCha20Poly1305(b.live.rx_key).decrypt(nonce, d[24:], d[:24])
    assert struct.unpack("<dddd", plain) == (1.25, 0.5, -0.25, 0.125)
    assert b.live.rx_key == a.live.tx_key != a.live.rx_key
    assert b.receive(d, 0.0)[1] == Packet(a.session, 1, 1.25, (0.5, -0.25), 0.125)


def test_handshake_sizes_no_amplification():
    a = Transport(KEY, initiator=True, prologue=PRO, dof=1)
    b = Transport(KEY, initiator=False, prologue=PRO, dof=1)
    hello = a.poll(0.0)[0]
    assert len(hello) == HELLO_SIZE == 104 and hello[:8] == b"PSPM\x03\x01\x01\x00"
    reply = b.receive(hello, 0.0)[2]
    assert len(reply) == REPLY_SIZE == 80 <= len(hello) and reply[:8] == b"PSPM\x03\x02\x01\x00"
    assert reply[8:16] == hello[8:16]                  # the sid answered


def test_noise_split_is_one_key_per_direction():
    a, b = pair()
    assert a.live.sid == b.live.sid
    d_ab, d_ba = a.seal(1.0, (0.1,), 0.0), b.seal(1.0, (0.1,), 0.0)
    assert d_ab[24:] != d_ba[24:]                      # same seq, same content, other key
    assert b.receive(d_ab, 0.0)[0] == "ok" and a.receive(d_ba, 0.0)[0] == "ok"


@settings(deadline=None, max_examples=50)
@given(st.integers(1, 6).flatmap(lambda n: st.tuples(
    st.lists(positions, min_size=n, max_size=n), st.floats(0.0, CAP), st.floats(-1e9, 1e9))))
def test_roundtrip(args):
    x, dE, t = args
    a, b = pair(dof=len(x))
    d = a.seal(t, tuple(x), dE)
    why, pkt, _ = b.receive(d, 0.0)
    assert why == "ok" and pkt == Packet(a.session, 1, t, tuple(x), dE)
    assert b.receive(d, 0.0)[0] == "duplicate"         # never twice


# --- forged, altered, replayed, reflected -------------------------------------------------------

@pytest.fixture(scope="module")
def live_pair():
    return pair()


#: ``range`` too: a sequence number >= 2**63 is refused before the replay window (and the tag)
PRE_AUTH = ("short", "long", "magic", "version", "type", "dof", "reserved", "role", "session", "mac", "range",
            "duplicate", "old", "rate", "budget")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_raise_never_accepted(live_pair, data):
    for t in live_pair:
        why, _, reply = check(t, data)
        assert why in PRE_AUTH + ("auth",)
        assert reply is None


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=data_size(1) - 16, max_size=data_size(1) - 16), st.integers(0, 2 ** 62))
def test_right_header_live_session_random_ciphertext_fails_auth(live_pair, rest, seq):
    a, b = live_pair
    data = wire.header(wire.DATA, 1, b.session) + struct.pack("<Q", seq + 10 ** 6) + rest[8:]
    b._fail[False].tokens = session_mod.AUTH_FAIL_BURST     # within the failed-decryption budget
    assert check(b, data)[0] == "auth"


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_single_bit_flip_rejected(data):
    a, b = pair()
    d = a.seal(0.5, (0.01,), 0.001)
    bit = data.draw(st.integers(0, 8 * len(d) - 1))
    bad = bytearray(d)
    bad[bit // 8] ^= 1 << (bit % 8)
    why, pkt, _ = check(b, bytes(bad))
    assert pkt is None and why in PRE_AUTH + ("auth",)
    assert check(b, d)[0] == "ok"                       # the genuine one still passes afterwards


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_corrupted_datagrams_rejected(data):
    a, b = pair()
    d = a.seal(0.5, (0.01,), 0.001)
    kind = data.draw(st.sampled_from(["overwrite", "truncate", "extend", "splice"]))
    x = bytearray(d)
    if kind == "overwrite":
        for _ in range(data.draw(st.integers(1, 8))):
            x[data.draw(st.integers(0, len(x) - 1))] = data.draw(st.integers(0, 255))
    elif kind == "truncate":
        del x[data.draw(st.integers(0, len(x) - 1)):]
    elif kind == "extend":
        x += data.draw(st.binary(min_size=1, max_size=40))
    else:
        i = data.draw(st.integers(0, len(x) - 1))
        j = data.draw(st.integers(i, len(x)))
        x[i:j] = data.draw(st.binary(max_size=40))
    assume(bytes(x) != d)
    why, pkt, _ = check(b, bytes(x))
    assert pkt is None and why in PRE_AUTH + ("auth",)


def test_wrong_key_or_other_scenario_never_handshakes():
    a = Transport(KEY, initiator=True, prologue=PRO, dof=1)
    hello = a.poll(0.0)[0]
    other = wire.prologue(resolve("teleop-demo", ["slave.K=60"]))
    # another key: the MAC fails (nothing else is tried); the same key, another scenario: the
    # MAC passes, the Noise read (the prologue) fails
    for b, why in ((Transport(os.urandom(32), initiator=False, prologue=PRO, dof=1), "mac"),
                   (Transport(INSECURE_KEY, initiator=False, prologue=PRO, dof=1), "mac"),
                   (Transport(KEY, initiator=False, prologue=other, dof=1), "auth")):
        assert b.receive(hello, 0.0) == (why, None, None)
        assert b.stats()["pending"] == 0


def test_prologue_binds_shared_parameters_and_roles():
    cfg = resolve("teleop-demo")
    assert wire.prologue(cfg) == wire.prologue(resolve("teleop-demo", ["duration=3", "network.loss=0.5"]))
    for change in ("master.K=90", "slave.Ebar=0.05", "pspm.iir=false", "network.period=0.01", "servo_rate=2000"):
        assert wire.prologue(resolve("teleop-demo", [change])) != wire.prologue(cfg), change
    assert b"initiator master" in wire.prologue(cfg)


def test_reflection_of_own_datagrams_is_rejected():
    a, b = pair()
    hello = Transport(KEY, initiator=True, prologue=PRO, dof=1).poll(0.0)[0]
    assert a.receive(hello, 0.0)[0] == "role"           # the master never answers a hello
    reply = b.receive(Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=lambda: 2 * 10 ** 18)
                      .poll(0.0)[0], 5.0)[2]
    assert b.receive(reply, 0.0)[0] == "role"           # the slave never takes a reply
    for t in (a, b):
        t.live.next_seq = 100                           # a sequence number its receive window has not seen
        own = t.seal(1.0, (0.02,), 0.01)
        assert t.receive(own, 0.0)[0] == "auth"         # its own direction's key is not its receive key


def test_replay_of_data_is_rejected_before_decryption(monkeypatch):
    a, b = pair()
    d = a.seal(1.0, (0.02,), 0.01)
    assert b.receive(d, 0.0)[0] == "ok"
    opened = []
    monkeypatch.setattr(wire.DataCipher, "open", lambda *args, **kw: opened.append(1))
    for _ in range(100):
        assert b.receive(d, 0.0)[0] == "duplicate"
    assert opened == []                                 # no decryption for a replay


def test_session_replaced_only_by_a_completed_handshake():
    wall = Wall()
    a1 = Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=wall)
    b = Transport(KEY, initiator=False, prologue=PRO, dof=1, wall_ns=wall)
    a1.receive(b.receive(a1.poll(0.0)[0], 0.0)[2], 0.0)
    capture = [a1.seal(float(i), (0.0225,), 0.01) for i in range(20)]
    for d in capture[:10]:
        assert b.receive(d, 0.0)[0] == "ok"
    s1 = b.session
    # a genuine new hello (the master restarted) is answered, but nothing changes until data
    a2 = Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=wall)
    h2 = a2.poll(10.0)[0]
    why, _, r2 = b.receive(h2, 10.0)
    assert why == "handshake" and b.session == s1
    assert b.receive(capture[10], 10.0)[0] == "ok"      # the live session still works
    assert a2.receive(r2, 10.0)[0] == "handshake"
    d2 = a2.seal(11.0, (-0.05,), 0.0)
    assert b.receive(d2, 11.0)[0] == "ok" and b.session == a2.session != s1
    # the old session's packets never seen: credited once, as the previous session's (the
    # receiver rule takes no position from it); those seen: duplicates
    assert b.receive(capture[11], 11.0)[1].session == s1
    assert b.receive(capture[0], 11.0)[0] == "duplicate"
    # a third session forgets the first: its datagrams are then unknown
    a3 = Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=wall)
    a3.receive(b.receive(a3.poll(20.0)[0], 20.0)[2], 20.0)
    assert b.receive(a3.seal(21.0, (0.0,), 0.0), 21.0)[0] == "ok"
    assert {b.receive(d, 21.0)[0] for d in capture[12:]} == {"session"}


def test_recorded_handshake_and_data_of_an_earlier_session():
    """Everything recorded of session 1, replayed at the responder of session 2 (the same
    process, and a restarted one): no reply to a recorded hello at a running responder; a
    restarted one answers each at most once with a smaller reply, and nothing starts a session
    or gets credited."""
    wall = Wall()
    a1 = Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=wall)
    b = Transport(KEY, initiator=False, prologue=PRO, dof=1, wall_ns=wall)
    capture = [a1.poll(0.0)[0]]
    a1.receive(b.receive(capture[0], 0.0)[2], 0.0)
    capture += [a1.seal(float(i), (0.0225,), 0.01) for i in range(50)]
    for d in capture[1:]:
        b.receive(d, 0.0)
    a2 = Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=wall)
    a2.receive(b.receive(a2.poll(5.0)[0], 5.0)[2], 5.0)
    b.receive(a2.seal(5.0, (-0.05,), 0.0), 5.0)
    s2 = b.session
    outcomes = [b.receive(d, 6.0 + i) for i, d in enumerate(capture)]
    assert outcomes[0] == ("hello_replay", None, None)
    assert all(o[0] == "duplicate" for o in outcomes[1:])
    assert b.session == s2
    # a restarted responder (no memory): each recorded hello costs at most one smaller reply;
    # no recorded datagram opens under the keys of a handshake it did not complete
    fresh = Transport(KEY, initiator=False, prologue=PRO, dof=1)
    replies = []
    for i, d in enumerate(capture * 3):
        why, pkt, reply = fresh.receive(d, 100.0 + 0.01 * i)     # within session_mod.FORGET
        assert pkt is None
        if reply is not None:
            replies.append(reply)
    assert len(replies) <= 1 and all(len(r) <= len(capture[0]) for r in replies)
    assert fresh.session is None and fresh.sessions == 0


def test_hello_rate_and_pending_bounds():
    b = Transport(KEY, initiator=False, prologue=PRO, dof=1)
    hellos = [Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=Wall(10 ** 18 + i * 10 ** 9)).poll(0.0)[0]
              for i in range(40)]
    out = [b.receive(h, 0.0)[0] for h in hellos]        # 40 fresh genuine hellos at one instant
    assert out.count("handshake") == session_mod.HELLO_BURST and out.count("rate") == 40 - session_mod.HELLO_BURST
    assert b.stats()["pending"] <= session_mod.PENDING_MAX
    assert b.replies_sent == session_mod.HELLO_BURST
    # the bucket refills at HELLO_RATE
    assert b.receive(Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=Wall(2 * 10 ** 18)).poll(0.0)[0],
                     1.0)[0] == "handshake"


def test_initiator_retries_and_restarts_after_idle():
    a = Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=Wall())
    b = Transport(KEY, initiator=False, prologue=PRO, dof=1, wall_ns=Wall())
    assert len(a.poll(0.0)) == 1 and a.poll(0.5) == [] and len(a.poll(1.0)) == 1   # a lost hello: again
    h = a.poll(2.0)[0]
    a.receive(b.receive(h, 2.0)[2], 2.0)
    s1 = a.session
    assert a.seal(2.0, (0.0,), 0.0) is not None
    assert b.receive(a.seal(2.0, (0.0,), 0.0), 2.0)[0] == "ok"
    assert a.receive(b.seal(2.1, (0.0,), 0.0), 2.1)[0] == "ok"
    assert a.poll(3.0) == []                            # the peer talks: no handshake
    h = a.poll(2.1 + session_mod.IDLE)                  # silent for IDLE: the peer may have restarted
    assert len(h) == 1 and a.session == s1              # the old session stays until a new one completes
    b2 = Transport(KEY, initiator=False, prologue=PRO, dof=1)
    assert a.receive(b2.receive(h[0], 5.0)[2], 5.0)[0] == "handshake" and a.session != s1


def test_forged_reply_does_not_make_a_session():
    a = Transport(KEY, initiator=True, prologue=PRO, dof=1)
    h = a.poll(0.0)[0]
    forged = wire.header(wire.REPLY, 1, struct.unpack_from("<Q", h, 8)[0]) + os.urandom(64)
    assert a.receive(forged, 0.0)[0] == "mac" and a.session is None
    other = Transport(os.urandom(32), initiator=False, prologue=PRO, dof=1)
    assert other.receive(h, 0.0)[0] == "mac"
    assert a.seal(0.0, (0.0,), 0.0) is None             # nothing is sent without a session


# --- authenticated but bad --------------------------------------------------------------------

NAN, INF = math.nan, math.inf


@pytest.mark.parametrize("x, dE, t_send, reason", [
    ((NAN,), 0.0, 0.0, "nonfinite"), ((INF,), 0.0, 0.0, "nonfinite"), ((0.0,), NAN, 0.0, "nonfinite"),
    ((0.0,), INF, 0.0, "nonfinite"), ((0.0,), 0.0, NAN, "nonfinite"),
    ((10.5,), 0.0, 0.0, "range"), ((0.0,), 0.0, 1e12, "range"),
    ((0.0,), -1e-12, 0.0, "negative_dE"), ((0.0,), -5.0, 0.0, "negative_dE"),
    ((0.0,), CAP * 1.000001, 0.0, "dE_cap"), ((0.0,), 1e6, 0.0, "dE_cap"),
])
def test_rejection_reasons_of_a_key_holder(x, dE, t_send, reason):
    a, b = pair()
    assert b.receive(a.seal(t_send, x, dE), 0.0)[0] == reason
    assert b.receive(a.seal(0.0, (10.0,), CAP), 0.0)[0] == "ok"      # the edges are accepted


def test_header_reasons():
    a, b = pair()
    d = a.seal(0.0, (0.0,), 0.0)
    cases = {"short": d[:-1], "long": d + b"\0", "magic": b"PSPN" + d[4:], "version": d[:4] + b"\x01" + d[5:],
             "type": d[:5] + b"\x09" + d[6:], "dof": d[:6] + b"\x02" + d[7:], "reserved": d[:7] + b"\x01" + d[8:],
             "session": d[:8] + os.urandom(8) + d[16:]}
    for reason, data in cases.items():
        assert b.receive(data, 0.0)[0] == reason, reason
    old = a.seal(0.0, (0.0,), 0.0)
    for _ in range(session_mod.WINDOW + 1):
        a.live.next_seq += 1
    assert b.receive(a.seal(0.0, (0.0,), 0.0), 0.0)[0] == "ok"
    assert b.receive(old, 0.0)[0] == "old"


def test_x_limit_nan_fails_safe():
    a, b = pair()
    b.x_limit = NAN
    assert b.receive(a.seal(0.0, (0.0,), 0.0), 0.0)[0] == "range"


@settings(deadline=None)
@given(st.lists(st.sampled_from(OUTCOMES)))
def test_decode_stats(outcomes):
    s = DecodeStats()
    for o in outcomes:
        s.count(o)
    d = s.as_dict()
    assert set(d) == set(OUTCOMES)
    assert all(d[r] == outcomes.count(r) for r in d)
    assert s.received == len(outcomes)
    assert s.dropped == sum(outcomes.count(r) for r in REASONS)
    with pytest.raises(ValueError, match="unknown"):
        s.count("bogus")


# --- replay window ----------------------------------------------------------------------------

@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 3 * session_mod.WINDOW), min_size=1, max_size=80))
def test_replay_window_matches_exact_set_where_it_remembers(seqs):
    w = ReplayWindow()
    seen, high = set(), -1
    for q in seqs:
        r = w.check(q)
        if q > high - session_mod.WINDOW:
            assert r == ("duplicate" if q in seen else "ok")
        else:
            assert r == "old"
        if r == "ok":
            w.add(q)
            seen.add(q)
            high = max(high, q)


# --- receiver ---------------------------------------------------------------------------------

def pkt(session, seq, dE=0.0):
    return Packet(session, seq, 0.0, (0.0,), dE)


@st.composite
def streams(draw):
    """Arrivals (a list of Packet): packets of a few sessions, each sent once in order, then shuffled, with
    duplicates and replays of earlier copies mixed in."""
    sessions = draw(st.lists(u64, min_size=1, max_size=3, unique=True))
    sent = [pkt(s, q, draw(st.floats(0.0, CAP)))
            for s in sessions for q in range(draw(st.integers(1, 30)))]
    copies = sent + draw(st.lists(st.sampled_from(sent), max_size=40))
    return draw(st.permutations(copies))


@settings(max_examples=300, deadline=None)
@given(streams())
def test_energy_credited_exactly_once(stream):
    arrivals = stream
    r = Receiver()
    total, credited_keys = 0.0, set()
    for p in arrivals:
        code, credit = r.offer(p)
        key = (p.session, p.seq)
        if key in credited_keys:
            assert credit == 0.0 and code == DUPLICATE
        else:
            assert credit == p.dE and code in (ACCEPT, STALE)
            credited_keys.add(key)
        total += credit
    distinct = {(p.session, p.seq): p.dE for p in arrivals}
    assert credited_keys == set(distinct)
    assert total == pytest.approx(sum(distinct.values()))
    assert r.credited == pytest.approx(total)
    assert r.accepted + r.stale + r.duplicates == len(arrivals)
    assert r.duplicates == len(arrivals) - len(distinct)


@settings(max_examples=300, deadline=None)
@given(streams())
def test_positions_only_newer_of_current_session(stream):
    arrivals = stream
    r = Receiver()
    followed = []
    for p in arrivals:
        before_session, before_newest = r.session, r.newest
        code, _ = r.offer(p)
        if p.session not in followed:
            followed.append(p.session)                     # first packet of a never-seen session
            assert r.session == p.session and code == ACCEPT and r.newest == p.seq
        elif p.session != before_session:
            assert code in (STALE, DUPLICATE)               # retired: never a position
            assert (r.session, r.newest) == (before_session, before_newest)
        elif code == ACCEPT:
            assert p.seq > before_newest and r.newest == p.seq
        else:
            assert r.newest == before_newest
    assert r.sessions_followed == len(followed) and r.restarts == len(followed) - 1


def test_restart_followed_old_session_stale_credited_once():
    r = Receiver()
    for q in range(10):
        assert r.offer(pkt(111, q, 0.1)) == (ACCEPT, 0.1)
    assert r.offer(pkt(111, 12, 0.1)) == (ACCEPT, 0.1)
    assert r.offer(pkt(222, 0, 0.2)) == (ACCEPT, 0.2)       # restart: seq 0 < 12, yet accepted
    assert (r.session, r.newest, r.restarts) == (222, 0, 1)
    assert r.offer(pkt(222, 1, 0.2)) == (ACCEPT, 0.2)
    assert r.offer(pkt(111, 11, 0.3)) == (STALE, 0.3)       # late packet of the old life
    assert r.offer(pkt(111, 13, 0.3)) == (STALE, 0.3)       # newer than its newest: still stale
    assert r.offer(pkt(111, 11, 0.3)) == (DUPLICATE, 0.0)
    assert r.offer(pkt(111, 5, 0.1)) == (DUPLICATE, 0.0)    # replay of the old life
    assert r.offer(pkt(222, 1, 0.2)) == (DUPLICATE, 0.0)
    assert (r.session, r.newest) == (222, 1)
    assert r.retired_packets == 4
    assert r.stats() == r.as_dict()
    assert r.stats()["credited_J"] == pytest.approx(11 * 0.1 + 2 * 0.2 + 2 * 0.3)


def test_window_bounds_memory_and_never_recredits():
    w = receiver_mod.WINDOW
    r = Receiver()
    assert r.offer(pkt(1, 0, 1.0)) == (ACCEPT, 1.0)
    assert r.offer(pkt(1, 5, 1.0)) == (ACCEPT, 1.0)
    assert r.offer(pkt(1, 5 + w, 1.0)) == (ACCEPT, 1.0)     # jumps the window
    assert r.offer(pkt(1, 0, 1.0)) == (DUPLICATE, 0.0)      # below the window: counts as seen
    assert r.offer(pkt(1, 3, 1.0)) == (DUPLICATE, 0.0)      # never seen, but too old: no credit
    assert r.offer(pkt(1, 6, 1.0)) == (STALE, 1.0)          # inside the window, never seen
    assert r.offer(pkt(1, 6, 1.0)) == (DUPLICATE, 0.0)
    # a window slot reused after wrap-around is cleared for its new sequence number
    assert r.offer(pkt(1, 6 + w, 1.0)) == (ACCEPT, 1.0)
    assert r.offer(pkt(1, 6 + w, 1.0)) == (DUPLICATE, 0.0)
    assert r.offer(pkt(1, 5 + 2 * w, 1.0)) == (ACCEPT, 1.0)
    assert r.offer(pkt(1, 7 + w, 1.0)) == (STALE, 1.0)      # slot of 7 cleared when the window moved


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(0, 3 * 2 ** 16), min_size=1, max_size=60))
def test_window_matches_exact_set_where_it_remembers(seq_list):
    """Against an unbounded set: same answer inside the window, and never a credit the exact
    rule would not give."""
    w = receiver_mod.WINDOW
    r = Receiver()
    seen, high = set(), -1
    for q in seq_list:
        code, credit = r.offer(pkt(9, q, 1.0))
        if q > high - w:
            assert (code == DUPLICATE) == (q in seen)
        else:
            assert code == DUPLICATE
        assert credit == (0.0 if q in seen or code == DUPLICATE else 1.0)
        seen.add(q)
        high = max(high, q)


def test_exactly_the_last_retired_windows_are_kept():
    """After RETIRED_WINDOWS + 1 restarts, each of the RETIRED_WINDOWS most recently retired
    sessions still credits a packet it never sent before (once), and the one before them is
    forgotten: exactly RETIRED_WINDOWS windows, not one fewer or more."""
    n = receiver_mod.RETIRED_WINDOWS
    r = Receiver()
    for s in range(n + 2):                    # sessions 0 .. n+1; 0 .. n retired, n+1 live
        r.offer(pkt(s, 0, 1.0))
    assert r.session == n + 1
    assert r.offer(pkt(0, 7, 1.0)) == (DUPLICATE, 0.0)            # the oldest: forgotten
    for s in range(1, n + 1):                                     # the n most recent: kept
        assert r.offer(pkt(s, 7, 1.0)) == (STALE, 1.0), s
        assert r.offer(pkt(s, 7, 1.0)) == (DUPLICATE, 0.0), s


def test_forgotten_retired_sessions_never_credit():
    n = receiver_mod.RETIRED_WINDOWS + 2
    r = Receiver()
    for s in range(n):
        r.offer(pkt(s, 0, 1.0))
    assert r.restarts == n - 1
    assert r.offer(pkt(0, 1, 1.0)) == (DUPLICATE, 0.0)      # window dropped: safe, no credit
    assert r.offer(pkt(n - 2, 1, 1.0)) == (STALE, 1.0)      # recent retired: window kept
    assert r.session == n - 1


# --- keys -------------------------------------------------------------------------------------

def test_load_key(tmp_path):
    assert load_key(None, {}) is None
    f = tmp_path / "k"
    f.write_text("  " + "ab" * 32 + "\n")
    f.chmod(0o600)
    assert load_key(str(f), {"PSPM_KEY": "00" * 32}) == b"\xab" * 32        # the file wins
    assert load_key(None, {"PSPM_KEY": "0f" * 40}) == b"\x0f" * 40
    assert load_key(None, {"PSPM_KEY": "AB" * 32}) == b"\xab" * 32


@pytest.mark.parametrize("content, env, match", [
    ("ab" * 31, {}, "at least 32 bytes"),              # 31 bytes after hex decoding
    ("this is a long raw pass phrase, not hex at all!", {}, "hex digits"),
    ("", {}, "hex digits"),
    (None, {"PSPM_KEY": "sixteen-byte-key"}, "hex digits"),
    (None, {"PSPM_KEY": "0f" * 16}, "at least 32 bytes"),
    (None, {"PSPM_KEY": "ab cd " * 20}, "hex digits"),
    (None, {"PSPM_KEY": ""}, "hex digits"),
])
def test_load_key_errors(tmp_path, content, env, match):
    path = None
    if content is not None:
        path = tmp_path / "k"
        path.write_text(content)
        path.chmod(0o600)
        path = str(path)
    with pytest.raises(ValueError, match=match) as e:
        load_key(path, env)
    msg = str(e.value)
    assert "\n" not in msg and ("--key-file" if path else "PSPM_KEY") in msg and "pspm keygen" in msg


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o644, 0o602])
def test_key_file_readable_by_others_is_refused(tmp_path, mode):
    f = tmp_path / "k"
    f.write_text("ab" * 32)
    f.chmod(mode)
    with pytest.raises(ValueError, match="group or others") as e:
        load_key(str(f), {})
    assert "\n" not in str(e.value) and "chmod 600" in str(e.value)


def test_load_key_missing_file(tmp_path):
    with pytest.raises(ValueError, match="--key-file .*cannot read"):
        load_key(str(tmp_path / "nope"), {})


def test_keygen_writes_0600_and_never_overwrites(tmp_path):
    f = tmp_path / "k"
    keygen(str(f))
    assert stat.S_IMODE(f.stat().st_mode) == 0o600
    text = f.read_text()
    assert len(text.strip()) == 64 and bytes.fromhex(text.strip())
    assert load_key(str(f), {}) == bytes.fromhex(text.strip())
    with pytest.raises(ValueError, match="exists") as e:
        keygen(str(f))
    assert "\n" not in str(e.value) and f.read_text() == text          # untouched
    g = tmp_path / "g"
    keygen(str(g))
    assert g.read_text() != text                                          # random
    with pytest.raises(ValueError, match="cannot create"):
        keygen(str(tmp_path / "no" / "such" / "dir"))


@pytest.mark.parametrize("bind, peer", [
    ("127.0.0.1", "127.0.0.1"), ("127.1.2.3", "localhost"), ("::1", "[::1]"), ("LOCALHOST", "::1"),
    ("::ffff:127.0.0.1", "127.0.0.1"),
])
def test_insecure_allowed_on_loopback(bind, peer):
    check_insecure_allowed(bind, peer)


@pytest.mark.parametrize("bind, peer, named", [
    ("0.0.0.0", "127.0.0.1", "--bind"), ("", "127.0.0.1", "--bind"),
    ("127.0.0.1", "10.0.0.2", "--peer"), ("127.0.0.1", "no-such-host.invalid", "--peer"),
    ("::", "::1", "--bind"), ("192.168.1.1", "fe80::1", "--bind '192.168.1.1' and --peer"),
])
def test_insecure_refused_off_loopback(bind, peer, named):
    with pytest.raises(ValueError, match="--insecure") as e:
        check_insecure_allowed(bind, peer)
    assert named in str(e.value) and "PSPM_KEY" in str(e.value) and "\n" not in str(e.value)


def test_localhost_is_resolved_not_trusted(monkeypatch):
    """A name is loopback only if every address it resolves to is (``localhost`` may be
    mapped anywhere by /etc/hosts)."""
    import socket

    real = socket.getaddrinfo

    def fake(host, *a, **kw):
        if str(host).lower() == "localhost":
            return [(socket.AF_INET, socket.SOCK_DGRAM, 17, "", ("10.1.2.3", 0))]
        return real(host, *a, **kw)

    monkeypatch.setattr(socket, "getaddrinfo", fake)
    with pytest.raises(ValueError, match="--peer 'localhost'"):
        check_insecure_allowed("127.0.0.1", "localhost")


# --- bench ------------------------------------------------------------------------------------

@pytest.mark.parametrize("dof", [1, 3])
def test_loopback_roundtrip(dof):
    res = loopback_roundtrip(n=100, dof=dof)
    assert res["n"] == 100
    assert 0 < res["roundtrip_us_p50"] <= res["roundtrip_us_p99"] < math.inf


def test_crypto_costs():
    res = crypto_costs(n=200, n_handshakes=5)
    for k in ("seal_us", "open_us", "handshake_us", "hello_replay_us"):
        assert 0 < res[k] < math.inf, k


def test_crypto_costs_with_the_default_count_of_replayed_hellos():
    """More replayed hellos than ``session.FORGET`` seconds: the bench's replays, a second apart,
    outlived FORGET, the responder took one again and voided the pending session, and every
    data datagram failed (``pspm bench`` raised "data rejected (budget)")."""
    res = crypto_costs(n=50, n_handshakes=int(session_mod.FORGET) + 10)
    assert res["open_us"] > 0


def test_bench_transport_only(capsys):
    """``pspm bench --transport --no-flood --json``: the transport's figures and the host's load,
    none of the simulator's."""
    import json

    from conftest import run_cli

    assert run_cli("bench", "--transport", "--no-flood", "--json") == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) == {"udp_loopback", "crypto", "host"}
    assert len(res["host"]["load_before"]) == 3 and res["host"]["cpus"] >= 1


# --- issue 23: the door stays open, a forged reply changes nothing, the window holds -----------

def test_junk_hellos_never_reach_the_rate_limit():
    """Hellos without the key (junk, or another key's) are dropped on their MAC, before the rate
    limit: 1,000 of them in one instant leave every token for the genuine hello right after."""
    b = Transport(KEY, initiator=False, prologue=PRO, dof=1)
    stranger = Transport(os.urandom(32), initiator=True, prologue=PRO, dof=1)
    junk = [wire.header(wire.HELLO, 1, i) + os.urandom(HELLO_SIZE - 16) for i in range(500)]
    junk += [stranger.poll(float(i))[0] for i in range(500)]
    assert {b.receive(h, 0.0)[0] for h in junk} == {"mac"}
    a = Transport(KEY, initiator=True, prologue=PRO, dof=1)
    why, _, reply = b.receive(a.poll(0.0)[0], 0.0)
    assert why == "handshake" and a.receive(reply, 0.0)[0] == "handshake"


def test_replayed_hello_is_refused_on_its_stamp_before_the_rate_limit():
    """Copies of a taken hello cost a MAC and a comparison: the rate limit's tokens stay."""
    b = Transport(KEY, initiator=False, prologue=PRO, dof=1)
    a = Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=Wall())
    h = a.poll(0.0)[0]
    assert b.receive(h, 0.0)[0] == "handshake"
    assert {b.receive(h, 0.0)[0] for _ in range(1000)} == {"hello_replay"}
    assert b.receive(a.poll(2.0)[0], 0.0)[0] == "handshake"         # the next genuine one: taken
    # a stamp altered in clear fails the MAC; under a recomputed MAC (a key holder) it must
    # match the sealed one
    h3 = bytearray(a.poll(4.0)[0])
    h3[16] ^= 1
    assert b.receive(bytes(h3), 0.0)[0] == "mac"
    body = bytes(h3[:-wire.MAC_SIZE])
    assert b.receive(body + wire.mac(wire.mac_key(wire.noise_psk(KEY)), body), 0.0)[0] == "auth"


def test_a_forged_reply_leaves_the_pending_handshake_as_it_was():
    """A reply under a valid MAC (a key holder) that fails the Noise read, or one with a bad MAC,
    aimed at the pending hello's session id: the genuine reply after it still completes."""
    a = Transport(KEY, initiator=True, prologue=PRO, dof=1)
    b = Transport(KEY, initiator=False, prologue=PRO, dof=1)
    h = a.poll(0.0)[0]
    sid = struct.unpack_from("<Q", h, 8)[0]
    genuine = b.receive(h, 0.0)[2]
    mk = wire.mac_key(wire.noise_psk(KEY))
    for _ in range(5):
        body = wire.header(wire.REPLY, 1, sid) + os.urandom(48)
        assert a.receive(body + wire.mac(mk, body), 0.0)[0] == "auth"
        assert a.receive(body + os.urandom(16), 0.0)[0] == "mac"
        flipped = bytearray(genuine)
        flipped[20] ^= 0x40
        body = bytes(flipped[:-16])
        assert a.receive(body + wire.mac(mk, body), 0.0)[0] == "auth"
    assert a.stats()["pending"] == 1 and a.session is None
    assert a.receive(genuine, 0.0)[0] == "handshake" and a.session == sid
    assert b.receive(a.seal(0.0, (0.0,), 0.0), 0.0)[0] == "ok" and b.session == sid


def test_seq_out_of_range_never_moves_the_replay_window():
    """A key holder's seq of 2**64 - 1 (or 2**63) is refused as ``range`` before the window moves:
    the direction keeps working."""
    a, b = pair()
    high = b.live.window.high
    for seq in (2 ** 64 - 1, 2 ** 63):
        ad = wire.header(wire.DATA, 1, a.session) + struct.pack("<Q", seq)
        plain = struct.pack("<ddd", 0.0, 0.0, 0.0)
        d = ad + ChaCha20Poly1305(a.live.tx_key).encrypt(wire.nonce(seq), plain, ad)
        assert b.receive(d, 0.0)[0] == "range"
    assert b.live.window.high == high
    assert b.receive(a.seal(0.0, (0.01,), 0.0), 0.0)[0] == "ok"


def test_failed_decryptions_are_budgeted_before_decryption(monkeypatch):
    """Forgeries with the live session id and fresh sequence numbers: at most
    ``AUTH_FAIL_BURST`` + ``AUTH_FAIL_RATE`` x t decryptions fail in t seconds per band; the
    rest are refused as ``budget`` without being decrypted.  A flood far from the next sequence
    numbers never refuses the genuine stream; one aimed at them is budgeted as well (the
    genuine packets then lose, the servo loop does not).  Genuine data never spends it."""
    a, b = pair()
    opened = []
    real_open = wire.DataCipher.open
    monkeypatch.setattr(wire.DataCipher, "open", lambda *args, **kw: (opened.append(1), real_open(*args, **kw))[1])
    def forged(seq):
        return wire.header(wire.DATA, 1, b.session) + struct.pack("<Q", seq) + os.urandom(24 + 16)
    out = []
    for t in (1.0, 1.5):
        for i in range(1000):
            out.append(b.receive(forged(10 ** 6 + i), t)[0])
            if i % 10 == 0:                              # the genuine stream, amid the far flood
                assert b.receive(a.seal(0.0, (0.0,), 0.0), t)[0] == "ok"
    assert set(out) == {"auth", "budget"} and out.count("budget") > 1000
    n_far = len(opened) - 200
    assert n_far <= session_mod.AUTH_FAIL_BURST + 0.5 * session_mod.AUTH_FAIL_RATE + 1
    # aimed at the next sequence numbers: budgeted too
    opened.clear()
    near = [b.receive(forged(b.live.window.high + 1 + i % 5), 3.0)[0] for i in range(1000)]
    assert near.count("auth") <= session_mod.AUTH_FAIL_BURST and len(opened) <= session_mod.AUTH_FAIL_BURST
    assert b.receive(a.seal(0.0, (0.0,), 0.0), 4.0)[0] == "ok"      # refilled
    for i in range(100):                                 # genuine traffic never spends it
        assert b.receive(a.seal(0.0, (0.0,), 0.0), 4.0)[0] == "ok"


def test_a_restarted_master_whose_clock_moved_back_is_taken_after_forget():
    """A master an hour ahead, restarted with the right clock: refused as a replay while the
    slave heard its old life within ``FORGET`` s, taken once it has been silent that long."""
    hour = 3600 * 10 ** 9
    b = Transport(KEY, initiator=False, prologue=PRO, dof=1)
    ahead = Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=Wall(10 ** 18 + hour))
    ahead.receive(b.receive(ahead.poll(0.0)[0], 0.0)[2], 0.0)
    assert b.receive(ahead.seal(0.0, (0.0,), 0.0), 1.0)[0] == "ok"
    right = Transport(KEY, initiator=True, prologue=PRO, dof=1, wall_ns=Wall(10 ** 18))
    assert b.receive(right.poll(2.0)[0], 2.0)[0] == "hello_replay"
    assert b.receive(right.poll(1.0 + session_mod.FORGET - 1.0)[0], 1.0 + session_mod.FORGET - 1.0)[0] \
        == "hello_replay"
    t = 1.0 + session_mod.FORGET
    why, _, reply = b.receive(right.poll(t)[0], t)
    assert why == "handshake" and right.receive(reply, t)[0] == "handshake"
    assert b.receive(right.seal(t, (0.0,), 0.0), t)[0] == "ok" and b.session == right.session


def test_key_file_over_64_kib_is_refused(tmp_path):
    p = tmp_path / "big.key"
    p.write_text(os.urandom(32).hex() + "\n" + "0" * (1 << 16))
    os.chmod(p, 0o600)
    with pytest.raises(ValueError, match=r"--key-file .*larger than 65536 bytes") as e:
        load_key(str(p), {})
    assert "\n" not in str(e.value)
    p.write_text("ab" * (1 << 15))                       # exactly 64 KiB of hex: read whole
    assert len(load_key(str(p), {})) == 1 << 15
