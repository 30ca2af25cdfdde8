"""The wire format and the receiver rule on real datagrams: round trip, a decoder that never
raises and never accepts a forged or altered datagram, rejection reasons of authenticated but
bad values, energy credited once per (session, seq) under duplication and replay, peer restarts,
key handling, the loopback bench."""
import hashlib
import hmac
import math
import struct

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pspm.network import ACCEPT, DUPLICATE, STALE
from pspm.runtime import receiver as receiver_mod
from pspm.runtime.receiver import Receiver
from pspm.runtime.wire import (
    INSECURE_KEY,
    REASONS,
    DecodeStats,
    Packet,
    check_insecure_allowed,
    decode,
    encode,
    load_key,
    loopback_roundtrip,
    packet_size,
)

KEY = bytes(range(32))
CAP = 1.0
# no hypothesis deadlines: this host stalls at random and the first classify call may compile

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
positions = st.floats(-10.0, 10.0, allow_nan=False)
u64 = st.integers(0, 2 ** 64 - 1)
seqs = st.integers(0, 2 ** 63 - 1)


@st.composite
def packets(draw, dof=None):
    dof = draw(st.integers(1, 6)) if dof is None else dof
    return Packet(session=draw(u64), seq=draw(seqs), t_send=draw(st.floats(-1e9, 1e9)),
                  x=tuple(draw(st.lists(positions, min_size=dof, max_size=dof))),
                  dE=draw(st.floats(0.0, CAP)))


def raw(key=KEY, *, magic=b"PSPM", version=1, dof=None, reserved=0, session=1, seq=0, t_send=0.0,
        x=(0.0,), dE=0.0):
    """A datagram laid out from the spec independently of ``encode``, with a valid MAC over
    whatever is given (so the value checks behind the MAC can be reached)."""
    dof = len(x) if dof is None else dof
    body = struct.pack(f"<4sBBHQQd{len(x)}dd", magic, version, dof, reserved, session, seq, t_send, *x, dE)
    return body + hmac.new(key, body, hashlib.sha256).digest()


#: reasons a datagram without a valid MAC can get
PRE_MAC = ("short", "long", "magic", "version", "dof", "mac")


def mac_ok(data, key=KEY):
    return hmac.compare_digest(hmac.new(key, data[:-32], hashlib.sha256).digest(), data[-32:])


def check_decode(data, dof=1):
    """decode never raises, always returns one of the documented outcomes."""
    pkt, why = decode(KEY, data, dof=dof, dE_cap=CAP)
    assert (pkt is None) == (why != "ok")
    assert why == "ok" or why in REASONS
    return pkt, why


# --- format -----------------------------------------------------------------------------------

def test_layout_matches_spec():
    p = Packet(session=0x0102030405060708, seq=7, t_send=1.25, x=(0.5, -0.25), dE=0.125)
    d = encode(KEY, p)
    assert len(d) == packet_size(2) == 4 + 1 + 1 + 2 + 8 + 8 + 8 + 2 * 8 + 8 + 32
    assert d == raw(session=p.session, seq=7, t_send=1.25, x=(0.5, -0.25), dE=0.125)
    assert d[:8] == b"PSPM\x01\x02\x00\x00"
    assert d[8:16] == bytes([8, 7, 6, 5, 4, 3, 2, 1])     # little-endian


@settings(deadline=None)
@given(packets())
def test_roundtrip(p):
    d = encode(KEY, p)
    assert len(d) == packet_size(len(p.x))
    for data in (d, bytearray(d), memoryview(d)):
        assert decode(KEY, data, dof=len(p.x), dE_cap=CAP) == (p, "ok")


def test_encode_rejects_unrepresentable_ints():
    with pytest.raises(ValueError, match="seq"):
        encode(KEY, Packet(1, 2 ** 63, 0.0, (0.0,), 0.0))
    with pytest.raises(ValueError, match="session"):
        encode(KEY, Packet(-1, 0, 0.0, (0.0,), 0.0))
    with pytest.raises(ValueError, match="dof"):
        encode(KEY, Packet(1, 0, 0.0, (), 0.0))


# --- forged and altered datagrams -------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.integers(1, 6))
def test_random_bytes_never_raise_never_accepted(data, dof):
    pkt, why = check_decode(data, dof)
    assert pkt is None or mac_ok(data)
    assert why in PRE_MAC or mac_ok(data)


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 6).flatmap(lambda dof: st.tuples(
    st.just(dof), st.binary(min_size=packet_size(dof) - 8, max_size=packet_size(dof) - 8))))
def test_right_length_right_header_random_bytes_fail_mac(dof_data):
    dof, rest = dof_data
    data = b"PSPM" + bytes([1, dof, 0, 0]) + rest          # passes every check before the MAC
    pkt, why = check_decode(data, dof)
    assert pkt is None and why == "mac"


@st.composite
def valid_datagrams(draw):
    p = draw(packets())
    return p, encode(KEY, p)


@settings(deadline=None)
@given(valid_datagrams(), st.data())
def test_single_bit_flip_rejected(pd, data):
    p, d = pd
    bit = data.draw(st.integers(0, 8 * len(d) - 1))
    bad = bytearray(d)
    bad[bit // 8] ^= 1 << (bit % 8)
    pkt, why = check_decode(bytes(bad), len(p.x))
    assert pkt is None
    assert why in PRE_MAC


@st.composite
def corruptions(draw):
    p, d = draw(valid_datagrams())
    kind = draw(st.sampled_from(["overwrite", "truncate", "extend", "splice"]))
    b = bytearray(d)
    if kind == "overwrite":
        for _ in range(draw(st.integers(1, 8))):
            b[draw(st.integers(0, len(b) - 1))] = draw(st.integers(0, 255))
    elif kind == "truncate":
        del b[draw(st.integers(0, len(b) - 1)):]
    elif kind == "extend":
        b += draw(st.binary(min_size=1, max_size=40))
    else:                                          # cut a piece out and put random bytes in
        i = draw(st.integers(0, len(b) - 1))
        j = draw(st.integers(i, len(b)))
        b[i:j] = draw(st.binary(max_size=40))
    bad = bytes(b)
    assume(bad != d)
    return p, bad


@settings(max_examples=300, deadline=None)
@given(corruptions())
def test_corrupted_datagrams_rejected(pbad):
    p, bad = pbad
    pkt, why = check_decode(bad, len(p.x))
    assert pkt is None and why in PRE_MAC       # the value checks sit behind the MAC


@settings(deadline=None)
@given(valid_datagrams(), st.binary(min_size=16, max_size=64))
def test_wrong_key_is_mac(pd, other):
    assume(other != KEY)
    p, d = pd
    assert decode(other, d, dof=len(p.x), dE_cap=CAP) == (None, "mac")


def test_insecure_key_does_not_verify_keyed_packets():
    d = encode(KEY, Packet(1, 0, 0.0, (0.0,), 0.0))
    assert decode(INSECURE_KEY, d, dof=1, dE_cap=CAP) == (None, "mac")


# --- authenticated but bad --------------------------------------------------------------------

NAN, INF = math.nan, math.inf


@pytest.mark.parametrize("data, dof, reason", [
    (raw()[:-1], 1, "short"),
    (b"", 1, "short"),
    (raw() + b"\0", 1, "long"),
    (raw(x=(0.0, 0.0)), 1, "long"),             # a valid dof-2 packet to a dof-1 receiver
    (raw(x=(0.0,)), 2, "short"),
    (raw(magic=b"PSPN"), 1, "magic"),
    (raw(version=2), 1, "version"),
    (raw(version=0), 1, "version"),
    (raw(dof=2, x=(0.0,)), 1, "dof"),            # right length, wrong dof byte
    (raw(KEY[::-1]), 1, "mac"),
    (raw(reserved=1), 1, "reserved"),
    (raw(x=(NAN,)), 1, "nonfinite"),
    (raw(x=(INF,)), 1, "nonfinite"),
    (raw(x=(-INF,)), 1, "nonfinite"),
    (raw(dE=NAN), 1, "nonfinite"),
    (raw(dE=INF), 1, "nonfinite"),
    (raw(t_send=NAN), 1, "nonfinite"),
    (raw(x=(0.0, NAN, 0.0)), 3, "nonfinite"),
    (raw(x=(10.5,)), 1, "range"),
    (raw(x=(0.0, -11.0)), 2, "range"),
    (raw(t_send=1e12), 1, "range"),
    (raw(seq=2 ** 63), 1, "range"),
    (raw(dE=-1e-12), 1, "negative_dE"),
    (raw(dE=-5.0), 1, "negative_dE"),
    (raw(dE=CAP * 1.000001), 1, "dE_cap"),
])
def test_rejection_reasons(data, dof, reason):
    assert decode(KEY, data, dof=dof, dE_cap=CAP) == (None, reason)


def test_edge_values_accepted():
    assert decode(KEY, raw(x=(10.0,), dE=CAP), dof=1, dE_cap=CAP)[1] == "ok"
    pkt, why = decode(KEY, raw(dE=-0.0), dof=1, dE_cap=CAP)
    assert why == "ok" and math.copysign(1.0, pkt.dE) == 1.0
    assert decode(KEY, raw(x=(1.0,)), dof=1, dE_cap=CAP, x_limit=0.5) == (None, "range")
    # a NaN limit fails safe: rejects instead of accepting everything
    assert decode(KEY, raw(dE=0.1), dof=1, dE_cap=NAN) == (None, "dE_cap")


@settings(deadline=None)
@given(st.lists(st.sampled_from(("ok",) + REASONS)))
def test_decode_stats(outcomes):
    s = DecodeStats()
    for o in outcomes:
        s.count(o)
    d = s.as_dict()
    assert set(d) == {"ok", *REASONS}
    assert all(d[r] == outcomes.count(r) for r in d)
    assert s.received == len(outcomes) and s.dropped == len(outcomes) - outcomes.count("ok")
    with pytest.raises(ValueError, match="unknown"):
        s.count("bogus")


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
    assert load_key(str(f), {}) == b"\xab" * 32
    f.write_bytes(b"this is a raw pass phrase\n")
    assert load_key(str(f), {"PSPM_KEY": "00" * 32}) == b"this is a raw pass phrase"   # file wins
    assert load_key(None, {"PSPM_KEY": "0f" * 16}) == b"\x0f" * 16
    assert load_key(None, {"PSPM_KEY": "sixteen-byte-key"}) == b"sixteen-byte-key"
    assert load_key(None, {"PSPM_KEY": "ab cd " * 10}) == b"ab cd " * 9 + b"ab cd"  # spaces: raw


@pytest.mark.parametrize("content, env, match", [
    ("ab" * 15, {}, "--key-file"),                 # 15 bytes after hex decoding
    ("short", {}, "--key-file"),
    ("", {}, "--key-file"),
    (None, {"PSPM_KEY": "tooshort"}, "PSPM_KEY"),
    (None, {"PSPM_KEY": ""}, "PSPM_KEY"),
    (None, {"PSPM_KEY": "00" * 8}, "PSPM_KEY"),
])
def test_load_key_errors(tmp_path, content, env, match):
    path = None
    if content is not None:
        path = tmp_path / "k"
        path.write_text(content)
        path = str(path)
    with pytest.raises(ValueError, match=match) as e:
        load_key(path, env)
    assert "\n" not in str(e.value) and "16 bytes" in str(e.value)


def test_load_key_missing_file(tmp_path):
    with pytest.raises(ValueError, match="--key-file .*cannot read"):
        load_key(str(tmp_path / "nope"), {})


@pytest.mark.parametrize("bind, peer", [
    ("127.0.0.1", "127.0.0.1"), ("127.1.2.3", "localhost"), ("::1", "[::1]"), ("LOCALHOST", "::1"),
    ("::ffff:127.0.0.1", "127.0.0.1"),
])
def test_insecure_allowed_on_loopback(bind, peer):
    check_insecure_allowed(bind, peer)


@pytest.mark.parametrize("bind, peer, named", [
    ("0.0.0.0", "127.0.0.1", "--bind"), ("", "127.0.0.1", "--bind"),
    ("127.0.0.1", "10.0.0.2", "--peer"), ("127.0.0.1", "example.com", "--peer"),
    ("::", "::1", "--bind"), ("192.168.1.1", "fe80::1", "--bind '192.168.1.1' and --peer"),
])
def test_insecure_refused_off_loopback(bind, peer, named):
    with pytest.raises(ValueError, match="--insecure") as e:
        check_insecure_allowed(bind, peer)
    assert named in str(e.value) and "PSPM_KEY" in str(e.value) and "\n" not in str(e.value)


# --- bench ------------------------------------------------------------------------------------

@pytest.mark.parametrize("dof", [1, 3])
def test_loopback_roundtrip(dof):
    res = loopback_roundtrip(n=100, dof=dof)
    assert res["n"] == 100
    assert 0 < res["roundtrip_us_p50"] <= res["roundtrip_us_p99"] < math.inf
