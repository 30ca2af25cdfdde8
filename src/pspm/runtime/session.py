"""The handshake and the sessions of wire format 3: pure (no socket, no clock of its own).

The master is the initiator, the slave the responder (the Noise prologue says so, see
``wire.prologue``):

1. The initiator sends a ``hello``: its wall clock [ns] in clear (the freshness stamp, strictly
   increasing), Noise message 1 sealed under the pre-shared key (its payload: the proposed
   session id and the same stamp), and a MAC over all of it keyed from the pre-shared key
   (``wire.mac``, WireGuard's mac1).  It repeats with a fresh hello every ``RETRY`` s while it
   has no session, or while no authenticated datagram has come for ``IDLE`` s (a peer that
   restarted).
2. The responder checks, cheapest first and before anything costs state: the MAC (a junk hello
   is dropped for one keyed BLAKE2s, whatever the rate: it never reaches the rate limit), the
   stamp under it (not newer than every hello taken: a recording, dropped with no reply), then
   the hello rate (``HELLO_RATE``), and only then the Noise read (the Diffie-Hellman).  So only
   the key holder's fresh hellos ever cost a token of the rate limit: junk hellos at any rate
   cannot lock the door.  A fresh one gets one ``reply`` (Noise message 2 and its MAC, never
   larger than the hello: no amplification) and becomes a *pending* handshake.  There is no
   cookie round trip: a side's socket is connected, so every datagram it reads claims the
   peer's address, and a cookie bound to that address would be the same for the attacker.
3. The initiator checks the reply's MAC, then reads it on a fresh copy of its pending
   handshake (rebuilt from the ephemeral key it keeps): a reply that fails leaves the pending
   handshake exactly as it was, so a forged reply changes nothing.  A good one completes the
   handshake: its keys (one per direction) make the new live session at once.
4. The responder's pending handshake becomes its live session only when a data datagram sealed
   under the new keys arrives.  So a session is replaced only through a completed handshake,
   and no datagram anybody recorded can start one.

Data datagrams are checked, in this order: header, session id (live, previous or pending), the
sequence number's range, the sliding replay window (``ReplayWindow``: before any decryption),
the decryption budget (``AUTH_FAIL_RATE`` and ``AUTH_FAIL_RATE_NEAR``: a flood of forgeries that
carry the live session id costs at most that many failed decryptions a second), the AEAD tag,
the values.
The session replaced last stays as ``previous`` to receive what was in flight (the receiver
rule credits it once, never takes its positions); older ones are forgotten (their datagrams
are ``session`` rejects).

A restarted master whose wall clock moved back (it ran ahead before) sends stamps older than the
newest the slave took: they are refused as ``hello_replay`` until the slave has heard nothing
authenticated for ``FORGET`` s, after which the slave forgets its newest stamp and takes the
next hello that passes the MAC (restarting the slave forgets it at once).

May import pspm.runtime.wire (and ``noise``).
"""
import time
import warnings
from collections import OrderedDict

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey
from noise.connection import Keypair, NoiseConnection

from pspm.runtime import wire

#: [s] between hellos while no session is up (a reply may take a round trip through a relay)
RETRY = 1.0
#: [s] without an authenticated datagram after which the initiator starts a new handshake
IDLE = 1.5
#: hellos the responder reads per second (a token bucket of ``HELLO_BURST``): a flood of them
#: costs at most this many Noise reads
HELLO_RATE = 20.0
HELLO_BURST = 5.0
#: [s] without an authenticated datagram after which the responder forgets the newest hello
#: stamp it took, so that a restarted master whose clock moved back is taken again
FORGET = 30.0
#: failed decryptions of data datagrams allowed per second (token buckets of
#: ``AUTH_FAIL_BURST``), one for the next ``NEAR`` sequence numbers after the highest seen (where
#: the genuine stream goes on: ``AUTH_FAIL_RATE_NEAR``) and one for all others
#: (``AUTH_FAIL_RATE``).  Beyond it, a data datagram that passed the cheap checks is refused as
#: ``budget`` before its decryption.  Genuine traffic never fails one, so a flood far from the
#: genuine stream never refuses a genuine packet; one aimed at the next sequence numbers costs
#: at most ``AUTH_FAIL_RATE_NEAR`` decryptions a second (10 per 1 ms tick, about what fits in a
#: tick's receive budget; a burst of 32 absorbs the ticks run back to back after a stall), and
#: takes the genuine packets' place beyond it (as any flood that fills a queue would).
AUTH_FAIL_RATE = 1000.0
AUTH_FAIL_RATE_NEAR = 10000.0
AUTH_FAIL_BURST = 32.0
NEAR = 256
#: handshakes a responder (or an initiator) keeps waiting for their completion
PENDING_MAX = 4
#: sequence numbers remembered per session and direction (20 s of packets at 200 per second;
#: a datagram further behind than this is "old", which only under-credits)
WINDOW = 4096


class ReplayWindow:
    """The sequence numbers seen in one session and direction, exactly within ``WINDOW`` of the
    highest (a bitmap, bit d for ``high - d``)."""

    __slots__ = ("high", "bits")

    def __init__(self):
        self.high = -1
        self.bits = 0

    def check(self, seq):
        """"ok" for a sequence number not seen, "duplicate" or "old" (below the window)."""
        if seq > self.high:
            return "ok"
        d = self.high - seq
        if d >= WINDOW:
            return "old"
        return "duplicate" if (self.bits >> d) & 1 else "ok"

    def add(self, seq):
        """Record ``seq`` as seen (after ``check`` said "ok" and the datagram authenticated)."""
        if seq > self.high:
            shift = seq - self.high
            self.bits = ((self.bits << shift) | 1) & ((1 << WINDOW) - 1) if shift < WINDOW else 1
            self.high = seq
        else:
            self.bits |= 1 << (self.high - seq)


class _Bucket:
    """A token bucket: ``rate`` tokens a second, at most ``burst``; the caller spends them."""

    __slots__ = ("rate", "burst", "tokens", "t")

    def __init__(self, rate, burst):
        self.rate, self.burst, self.tokens, self.t = rate, burst, burst, None

    def has(self, now):
        """Whether a whole token is there at ``now`` [s] (refilled first)."""
        if self.t is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        return self.tokens >= 1.0


class Session:
    """Keys and counters of one session.

    Attributes
    ----------
    sid : int
        Session id (u64, chosen by the initiator, carried in every datagram).
    t_wall : int
        The initiator's wall clock in its hello [ns] (orders sessions).
    """

    __slots__ = ("sid", "t_wall", "tx_key", "rx_key", "tx", "rx", "window", "next_seq")

    def __init__(self, sid, t_wall, tx_key, rx_key):
        self.sid, self.t_wall = sid, t_wall
        self.tx_key, self.rx_key = tx_key, rx_key
        self.tx, self.rx = wire.DataCipher(tx_key), wire.DataCipher(rx_key)
        self.window = ReplayWindow()
        self.next_seq = 0


def _noise(psk, prologue, initiator, ephemeral=None):
    c = NoiseConnection.from_name(wire.NOISE_NAME)
    if initiator:
        c.set_as_initiator()
    else:
        c.set_as_responder()
    c.set_psks(psk=psk)
    c.set_prologue(prologue)
    if ephemeral is not None:
        # the initiator's own ephemeral key, kept to rebuild its handshake for each reply read
        # (the library warns that a preset ephemeral is for tests: here it is never reused for
        # another hello, only to redo the same one)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            c.set_keypair_from_private_bytes(Keypair.EPHEMERAL, ephemeral)
            c.start_handshake()
    else:
        c.start_handshake()
    return c


def _new_ephemeral():
    return X25519PrivateKey.generate().private_bytes(serialization.Encoding.Raw, serialization.PrivateFormat.Raw,
                                                     serialization.NoEncryption())


class _Hello:
    """An initiator's pending handshake: what rebuilds it (its ephemeral private key and the
    hello's payload), never the Noise state itself, so that reading a reply works on a copy."""

    __slots__ = ("ephemeral", "payload", "t_wall")

    def __init__(self, ephemeral, payload, t_wall):
        self.ephemeral, self.payload, self.t_wall = ephemeral, payload, t_wall


def _keys(conn):
    """(tx key, rx key) of a finished handshake (Noise's split: one CipherState per direction)."""
    p = conn.noise_protocol
    return p.cipher_state_encrypt.k, p.cipher_state_decrypt.k


class Transport:
    """One side's end of the wire: handshakes, sessions, sealing and opening.

    Parameters
    ----------
    key : bytes
        Pre-shared key (>= 32 bytes; see ``wire.noise_psk``).
    initiator : bool
        True for the master (sends hellos), False for the slave (answers them).
    prologue : bytes
        ``wire.prologue(cfg)``: both ends must give the same.
    dof : int
        Position dimension of the data datagrams.
    dE_cap : float
        Largest dE accepted in one packet [J].
    x_limit : float
        Largest accepted |x_i| [m].
    wall_ns : callable
        Wall clock [ns] for the hellos' freshness (injected for tests).
    retry, idle, forget : float
        ``RETRY``, ``IDLE`` and ``FORGET`` [s].
    """

    def __init__(self, key, *, initiator, prologue, dof, dE_cap=float("inf"), x_limit=float("inf"),
                 wall_ns=time.time_ns, retry=RETRY, idle=IDLE, forget=FORGET):
        self.psk = wire.noise_psk(bytes(key))
        self._mac_key = wire.mac_key(self.psk)
        self.initiator, self.prologue, self.dof = bool(initiator), bytes(prologue), int(dof)
        self.dE_cap, self.x_limit = dE_cap, x_limit
        self._wall, self.retry, self.idle, self.forget = wall_ns, retry, idle, forget
        self.live = None              # Session sealing what this side sends
        self.previous = None          # the session replaced last: received from, never sent on
        self._pending = OrderedDict()  # sid -> _Hello (initiator) or Session (responder)
        self._last_t_wall = 0         # initiator: its newest hello; responder: the newest taken
        self._last_hello = None       # initiator: when it sent its last hello [s]
        self._last_rx = None          # when an authenticated data datagram last arrived [s]
        self._tokens, self._t_tokens = HELLO_BURST, None
        # the failed-decryption budgets: near the genuine stream (True) and elsewhere (False)
        self._fail = {True: _Bucket(AUTH_FAIL_RATE_NEAR, AUTH_FAIL_BURST),
                      False: _Bucket(AUTH_FAIL_RATE, AUTH_FAIL_BURST)}
        self._t_taken = None          # responder: when it last took a hello or authenticated data [s]
        self.sessions = 0             # sessions made live
        self.hellos_sent = self.replies_sent = 0

    @property
    def session(self):
        """Id of the live session, or None."""
        return None if self.live is None else self.live.sid

    # -- sending ---------------------------------------------------------------------------
    def poll(self, now):
        """Datagrams to send at time ``now`` [s]: a hello when the initiator needs a handshake
        (none yet, or the peer silent for ``idle`` s) and the last one is ``retry`` s old."""
        if not self.initiator:
            return []
        quiet = self.live is None or self._last_rx is None or now - self._last_rx >= self.idle
        if not quiet or (self._last_hello is not None and now - self._last_hello < self.retry):
            return []
        self._last_hello = now
        return [self._hello()]

    def _hello(self):
        sid = wire.new_session_id()
        self._last_t_wall = t_wall = max(int(self._wall()), self._last_t_wall + 1)
        eph, payload = _new_ephemeral(), wire.HELLO_PAYLOAD.pack(sid, t_wall)
        msg = _noise(self.psk, self.prologue, True, eph).write_message(payload)
        self._pending[sid] = _Hello(eph, payload, t_wall)
        while len(self._pending) > PENDING_MAX:
            self._pending.popitem(last=False)
        self.hellos_sent += 1
        body = wire.header(wire.HELLO, self.dof, sid) + wire.STAMP.pack(t_wall) + msg
        return body + wire.mac(self._mac_key, body)

    def seal(self, t_send, x, dE):
        """Data datagram of one packet in the live session (its next sequence number), or None
        when there is no live session yet (the packet is then lost, like one the network drops)."""
        s = self.live
        if s is None:
            return None
        seq = s.next_seq
        s.next_seq += 1
        return s.tx.seal(s.sid, seq, t_send, x, dE)

    # -- receiving -------------------------------------------------------------------------
    def receive(self, data, now):
        """Judge one datagram; never raises on bytes-like input.

        Returns
        -------
        (reason, Packet or None, reply bytes or None)
            ``reason`` is "ok" (a data packet, returned), "handshake" (a hello taken: send the
            reply; or a reply taken: the new session is live) or one of ``wire.REASONS``.
        """
        data = bytes(data)
        kind, sid, why = wire.parse_header(data, self.dof)
        if why != "ok":
            return why, None, None
        if kind == wire.DATA:
            return self._data(data, sid, now)
        if kind == wire.HELLO:
            return self._on_hello(data, sid, now) if not self.initiator else ("role", None, None)
        return self._on_reply(data, sid) if self.initiator else ("role", None, None)

    def _data(self, data, sid, now):
        s = None
        for cand in (self.live, self.previous):
            if cand is not None and cand.sid == sid:
                s = cand
                break
        pending = False
        if s is None and not self.initiator:
            s = self._pending.get(sid)
            pending = s is not None
        if s is None:
            return "session", None, None
        seq = wire.data_seq(data)
        if seq >= wire.SEQ_LIMIT:             # before the window: a seq of 2**64 - 1 must not move it
            return "range", None, None
        w = s.window.check(seq)               # before any other work
        if w != "ok":
            return w, None, None
        bucket = self._fail[s.window.high < seq <= s.window.high + NEAR]
        if not bucket.has(now):
            return "budget", None, None
        pkt, why = s.rx.open(data, self.dof, dE_cap=self.dE_cap, x_limit=self.x_limit)
        if why == "auth":
            bucket.tokens -= 1.0
            return why, None, None
        s.window.add(seq)                     # authenticated: never taken again, whatever its values
        self._last_rx = self._t_taken = now
        if pending:                           # the initiator has the keys: the handshake completed
            self._make_live(s)
            del self._pending[sid]
            for other in [k for k, p in self._pending.items() if p.t_wall < s.t_wall]:
                del self._pending[other]
        return why, pkt, None

    def _make_live(self, s):
        if self.live is not None:
            self.previous = self.live
        self.live = s
        self.sessions += 1

    def _rate_ok(self, now):
        if self._t_tokens is not None:
            self._tokens = min(HELLO_BURST, self._tokens + (now - self._t_tokens) * HELLO_RATE)
        self._t_tokens = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True

    def _on_hello(self, data, sid, now):
        body = data[:-wire.MAC_SIZE]
        if not wire.mac_ok(self._mac_key, body, data[-wire.MAC_SIZE:]):
            return "mac", None, None              # junk: dropped before any state, rate or DH
        stamp = wire.STAMP.unpack_from(data, wire.HEADER_SIZE)[0]
        if self._t_taken is not None and now - self._t_taken >= self.forget:
            self._last_t_wall = 0                 # the peer long silent: take a clock moved back
        if stamp <= self._last_t_wall:
            return "hello_replay", None, None     # recorded, or a copy of one taken: no reply
        if not self._rate_ok(now):
            return "rate", None, None
        conn = _noise(self.psk, self.prologue, False)
        try:
            payload = conn.read_message(body[wire.HEADER_SIZE + wire.STAMP.size:])
            p_sid, t_wall = wire.HELLO_PAYLOAD.unpack(payload)
        except Exception:        # noqa: BLE001 - whatever the Noise library raises on hostile bytes
            return "auth", None, None
        if p_sid != sid or t_wall != stamp:
            return "auth", None, None
        self._last_t_wall = t_wall
        self._t_taken = now
        reply = wire.header(wire.REPLY, self.dof, sid) + conn.write_message(b"")
        reply += wire.mac(self._mac_key, reply)
        tx, rx = _keys(conn)
        self._pending[sid] = Session(sid, t_wall, tx, rx)
        while len(self._pending) > PENDING_MAX:
            self._pending.popitem(last=False)
        self.replies_sent += 1
        return "handshake", None, reply

    def _on_reply(self, data, sid):
        entry = self._pending.get(sid)
        if entry is None:
            return "session", None, None
        body = data[:-wire.MAC_SIZE]
        if not wire.mac_ok(self._mac_key, body, data[-wire.MAC_SIZE:]):
            return "mac", None, None
        # read on a copy: the hello's handshake rebuilt from its ephemeral key; a failed read
        # leaves the pending handshake as it was (a forged reply changes nothing)
        conn = _noise(self.psk, self.prologue, True, entry.ephemeral)
        conn.write_message(entry.payload)
        try:
            conn.read_message(body[wire.HEADER_SIZE:])
        except Exception:        # noqa: BLE001 - whatever the Noise library raises on hostile bytes
            return "auth", None, None
        if not conn.handshake_finished:
            return "auth", None, None
        tx, rx = _keys(conn)
        self._make_live(Session(sid, entry.t_wall, tx, rx))
        self._pending.clear()                 # one handshake completes: the others are void
        return "handshake", None, None

    def stats(self):
        """{session (hex or None), sessions, hellos_sent, replies_sent, pending}."""
        return {"session": None if self.live is None else f"{self.live.sid:016x}", "sessions": self.sessions,
                "hellos_sent": self.hellos_sent, "replies_sent": self.replies_sent, "pending": len(self._pending)}
