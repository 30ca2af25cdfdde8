"""The datagram format between the two sides, its authenticated decoder, and the key rules.

Wire format, version 1: fixed layout, little-endian, ``packet_size(dof) = 72 + 8 * dof`` bytes::

    offset  size      field
    0       4         magic b"PSPM"
    4       1         version, u8 (= 1)
    5       1         dof, u8 (1 .. 255)
    6       2         reserved, u16 (= 0)
    8       8         session id, u64 (random, chosen at process start)
    16      8         sequence number, u64 (0, 1, 2, ... within a session; < 2**63)
    24      8         send time t_send [s], f64 (the sender's monotonic clock)
    32      8 * dof   position x [m], dof x f64
    32+8dof 8         dE [J], f64 (energy shuffled to the receiver, >= 0)
    40+8dof 32        HMAC-SHA256 over all preceding bytes, pre-shared key

``decode`` checks, in this order, and returns the first failing reason: length (``short``,
``long``: exact size for the expected dof), ``magic``, ``version``, ``dof``, ``mac``, then the
authenticated values: ``reserved``, ``nonfinite``, ``range``, ``negative_dE``, ``dE_cap``.  It
never raises on any bytes-like input, so a receiving loop counts and drops without ``try``.
Only stdlib and numpy; may import nothing of pspm.
"""
import hashlib
import hmac
import ipaddress
import math
import os
import re
import socket
import struct
import time
from dataclasses import dataclass
from functools import cache

MAGIC = b"PSPM"
VERSION = 1
MAC_SIZE = 32
MAX_DOF = 255
#: sequence numbers are u64 on the wire but int64 in the receiver rule (numba): larger is "range"
SEQ_LIMIT = 2 ** 63
#: |t_send| above this [s] (~30 years of host uptime) is not a monotonic clock reading: "range"
T_SEND_LIMIT = 1e9
#: ``--insecure`` key: publicly known, so only accepted when both ends are loopback
INSECURE_KEY = b"pspm-insecure-loopback-only"
MIN_KEY_BYTES = 16

#: reasons a datagram is dropped, in the order ``decode`` checks them
REASONS = ("short", "long", "magic", "version", "dof", "mac", "reserved", "nonfinite", "range",
           "negative_dE", "dE_cap")

_HEADER = struct.Struct("<4sBBHQQd")       # magic, version, dof, reserved, session, seq, t_send


@dataclass(frozen=True)
class Packet:
    """One datagram's content.

    Attributes
    ----------
    session : int
        Sender's session id, u64, random per process start.
    seq : int
        Sequence number within the session, 0 <= seq < 2**63.
    t_send : float
        Send time on the sender's monotonic clock [s].
    x : tuple of float, length dof
        Position [m] (the sender's device position).
    dE : float
        Energy shuffled to the receiver with this packet [J], >= 0.
    """

    session: int
    seq: int
    t_send: float
    x: tuple[float, ...]
    dE: float


def packet_size(dof):
    """Datagram size [bytes] for ``dof`` position coordinates (1 .. 255)."""
    if not 1 <= dof <= MAX_DOF:
        raise ValueError(f"dof must be in 1 .. {MAX_DOF}, got {dof}")
    return _HEADER.size + 8 * dof + 8 + MAC_SIZE


@cache
def _body(dof):
    """struct of the MAC'd part: header, x (dof f64), dE."""
    return struct.Struct(f"<4sBBHQQd{dof}dd")


def _mac(key, body):
    return hmac.digest(key, body, hashlib.sha256)


def encode(key, pkt):
    """Datagram of ``pkt`` authenticated with ``key``.

    Parameters
    ----------
    key : bytes
        Pre-shared HMAC-SHA256 key.
    pkt : Packet
        Content; ``len(pkt.x)`` is the dof.  Float values are not judged here (the receiver's
        ``decode`` does); integers out of their field's range raise ``ValueError``.

    Returns
    -------
    bytes, length ``packet_size(len(pkt.x))``
    """
    dof = len(pkt.x)
    if not 1 <= dof <= MAX_DOF:
        raise ValueError(f"packet dof (len(x)) must be in 1 .. {MAX_DOF}, got {dof}")
    if not 0 <= pkt.session < 2 ** 64:
        raise ValueError(f"packet session must be a u64, got {pkt.session}")
    if not 0 <= pkt.seq < SEQ_LIMIT:
        raise ValueError(f"packet seq must be in 0 .. 2**63 - 1, got {pkt.seq}")
    body = _body(dof).pack(MAGIC, VERSION, dof, 0, pkt.session, pkt.seq, pkt.t_send, *pkt.x, pkt.dE)
    return body + _mac(key, body)


def decode(key, data, *, dof, dE_cap, x_limit=10.0):
    """Verify and parse one datagram; never raises on bytes-like ``data``.

    Parameters
    ----------
    key : bytes
        Pre-shared HMAC-SHA256 key.
    data : bytes, bytearray or memoryview
        The datagram as received.  (A non-buffer object is a caller bug: ``TypeError``.)
    dof : int
        Expected position dimension (1 .. 255).
    dE_cap : float
        Largest dE accepted in one packet [J]; a NaN cap rejects every packet.
    x_limit : float
        Largest accepted |x_i| [m].

    Returns
    -------
    (Packet, "ok") or (None, reason)
        ``reason`` is one of ``REASONS``.
    """
    if not isinstance(data, bytes):
        data = memoryview(data).tobytes()
    n = _HEADER.size + 8 * dof + 8
    if len(data) < n + MAC_SIZE:
        return None, "short"
    if len(data) > n + MAC_SIZE:
        return None, "long"
    magic, version, d, reserved, session, seq, t_send = _HEADER.unpack_from(data)
    if magic != MAGIC:
        return None, "magic"
    if version != VERSION:
        return None, "version"
    if d != dof:
        return None, "dof"
    if not hmac.compare_digest(_mac(key, data[:n]), data[n:]):
        return None, "mac"
    # authenticated from here on: what remains guards against a buggy or hostile key holder
    if reserved != 0:
        return None, "reserved"
    values = _body(dof).unpack_from(data)[6:]          # t_send, x..., dE
    if not all(map(math.isfinite, values)):
        return None, "nonfinite"
    x, dE = values[1:-1], values[-1]
    # written as not (a <= b) so that a NaN limit rejects instead of accepting everything
    if seq >= SEQ_LIMIT or not abs(t_send) <= T_SEND_LIMIT or not all(abs(v) <= x_limit for v in x):
        return None, "range"
    if dE < 0.0:
        return None, "negative_dE"
    if not dE <= dE_cap:
        return None, "dE_cap"
    return Packet(session, seq, t_send, x, dE + 0.0), "ok"   # + 0.0: -0.0 -> 0.0


class DecodeStats:
    """Datagrams counted by ``decode`` outcome: ``"ok"`` and each of ``REASONS``."""

    def __init__(self):
        self._n = dict.fromkeys(("ok",) + REASONS, 0)

    def count(self, reason):
        """Count one datagram with outcome ``reason``; returns its new count."""
        if reason not in self._n:
            raise ValueError(f"unknown decode outcome {reason!r}; expected 'ok' or one of {REASONS}")
        self._n[reason] += 1
        return self._n[reason]

    def __getitem__(self, reason):
        return self._n[reason]

    @property
    def received(self):
        """All datagrams counted."""
        return sum(self._n.values())

    @property
    def dropped(self):
        """Datagrams dropped (every outcome but "ok")."""
        return self.received - self._n["ok"]

    def as_dict(self):
        """{outcome: count} for "ok" and every reason (zeros included)."""
        return dict(self._n)

    def __repr__(self):
        return f"DecodeStats({self.as_dict()})"


def new_session_id():
    """A random u64 session id (once per process start: a restarted peer is recognisable)."""
    return int.from_bytes(os.urandom(8), "little")


# --- keys -------------------------------------------------------------------------------------

_HEX = re.compile(rb"(?:[0-9a-fA-F]{2})+")


def _parse_key(raw, source):
    raw = raw.strip()
    # strictly an even number of hex digits and nothing else (bytes.fromhex would skip spaces)
    hexed = _HEX.fullmatch(raw) is not None
    key = bytes.fromhex(raw.decode("ascii")) if hexed else raw
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"{source}: key must be at least {MIN_KEY_BYTES} bytes, got {len(key)}"
                         f"{' (hex-decoded)' if hexed else ''}; use e.g. 64 hex digits "
                         "(pass --key-file F or set PSPM_KEY)")
    return key


def load_key(key_file, env):
    """The pre-shared key from ``key_file`` or else ``env["PSPM_KEY"]``; None if neither is given.

    Parameters
    ----------
    key_file : str or None
        Path of a file holding the key (``--key-file``).
    env : Mapping
        Environment (``os.environ``); ``PSPM_KEY`` is used when ``key_file`` is None.

    The content is stripped of surrounding whitespace; if what remains is hexadecimal it is
    decoded, otherwise its bytes are the key.  Raises ``ValueError`` (one line, naming
    --key-file / PSPM_KEY) for an unreadable file or a key shorter than 16 bytes.
    """
    if key_file is not None:
        try:
            with open(key_file, "rb") as f:
                raw = f.read()
        except OSError as e:
            raise ValueError(f"--key-file {key_file}: cannot read ({e.strerror or e})") from None
        return _parse_key(raw, f"--key-file {key_file}")
    value = env.get("PSPM_KEY")
    if value is None:
        return None
    if isinstance(value, str):
        value = value.encode("utf-8", "surrogateescape")    # as os.environb would give it
    return _parse_key(value, "PSPM_KEY")


def _is_loopback(host):
    host = str(host).strip()
    if host.lower() == "localhost":
        return True
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return False               # other names are not resolved: DNS could point anywhere
    mapped = getattr(ip, "ipv4_mapped", None)
    return ip.is_loopback or (mapped is not None and mapped.is_loopback)


def check_insecure_allowed(bind_host, peer_host):
    """Raise ``ValueError`` unless both hosts are loopback (127.0.0.0/8, ::1, localhost).

    ``--insecure`` uses the public ``INSECURE_KEY``, i.e. no authentication at all, which is
    acceptable only when no other machine can reach either socket.
    """
    bad = [f"{what} {h!r}" for what, h in (("--bind", bind_host), ("--peer", peer_host))
           if not _is_loopback(h)]
    if bad:
        raise ValueError(f"--insecure is allowed only on loopback (127.0.0.0/8, ::1, localhost), got "
                         f"{' and '.join(bad)}; pass --key-file F or set PSPM_KEY instead")


# --- bench ------------------------------------------------------------------------------------

def loopback_roundtrip(n=2000, dof=1):
    """Round trip of a packet on 127.0.0.1: encode + MAC, sendto, recvfrom, decode + verify,
    encode the reply, send it back, receive and decode it.

    Returns
    -------
    dict
        ``roundtrip_us_p50``, ``roundtrip_us_p99`` [us] over ``n`` round trips (after a short
        untimed warm-up), and ``n``.
    """
    import numpy as np

    key, session = os.urandom(32), new_session_id()
    x = tuple(0.01 * (i + 1) for i in range(dof))
    size = packet_size(dof)
    us = np.empty(n)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        a.settimeout(2.0)              # loopback does not lose one datagram in flight; never hang
        b.settimeout(2.0)
        a_addr, b_addr = a.getsockname(), b.getsockname()
        warm = min(50, n)
        for i in range(-warm, n):
            t0 = time.perf_counter_ns()
            a.sendto(encode(key, Packet(session, i + warm, time.monotonic(), x, 1e-6)), b_addr)
            got, _ = b.recvfrom(size + 1)
            pkt, why = decode(key, got, dof=dof, dE_cap=1.0)
            if pkt is None:
                raise RuntimeError(f"loopback round trip: forward packet rejected ({why})")
            b.sendto(encode(key, pkt), a_addr)
            got, _ = a.recvfrom(size + 1)
            back, why = decode(key, got, dof=dof, dE_cap=1.0)
            if back is None:
                raise RuntimeError(f"loopback round trip: reply rejected ({why})")
            if i >= 0:
                us[i] = (time.perf_counter_ns() - t0) / 1e3
    return {"roundtrip_us_p50": float(np.percentile(us, 50)) if n else float("nan"),
            "roundtrip_us_p99": float(np.percentile(us, 99)) if n else float("nan"), "n": int(n)}
