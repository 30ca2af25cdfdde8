"""The datagram format between the two sides (version 3), its sealing and opening, and the keys.

Wire format, version 3: little-endian, three kinds of datagram, each starting with the same
8-byte header ``magic b"PSPM", version u8 (= 3), type u8, dof u8, reserved u8 (= 0)`` and a
u64 session id ``sid``:

``hello`` (type 1, master -> slave, ``HELLO_SIZE`` = 104 bytes)::

    0   8    header
    8   8    sid proposed by the initiator (random)
    16  8    stamp: t_wall u64 [ns] of the initiator's wall clock, in clear (under the MAC)
    24  64   Noise message 1 of Noise_NNpsk0_25519_ChaChaPoly_SHA256: ephemeral key (32) and
             the sealed payload (sid u64, t_wall u64 [ns], the same as the stamp) + tag (16)
    88  16   MAC: keyed BLAKE2s-128 of bytes 0..88 (``mac``), the key derived from the PSK

``reply`` (type 2, slave -> master, ``REPLY_SIZE`` = 80 bytes, never larger than a hello)::

    0   8    header
    8   8    sid of the hello answered
    16  48   Noise message 2: ephemeral key (32) and the tag of an empty payload (16)
    64  16   MAC of bytes 0..64, as the hello's

The MAC is WireGuard's mac1: one keyed hash, checked before any state, rate limit or
Diffie-Hellman, so that a datagram from whoever lacks the key costs the receiver next to nothing.
Version 2 (no stamp, no MAC) is refused as ``version``.

``data`` (type 3, both directions, ``data_size(dof)`` = 56 + 8 dof bytes)::

    0   8    header
    8   8    sid of the session
    16  8    sequence number n (u64, 0, 1, 2, ... per session and direction; < 2**63)
    24  ...  ChaCha20-Poly1305 of (t_send f64 [s] host monotonic clock, x dof x f64 [m],
             dE f64 [J]) + tag (16), under the session key of this direction, nonce
             ``4 zero bytes || n u64`` (Noise's ChaChaPoly nonce), the 24 header bytes as
             associated data

The Noise prologue (``prologue``) binds the scenario's shared parameters and the roles (the
master initiates, the slave responds), so a peer of another scenario or a reflected datagram
never completes a handshake.  The handshake and the sessions are ``pspm.runtime.session``.

The pre-shared key is 32 or more random bytes written as hex (``pspm keygen FILE``); the Noise
PSK is the key itself (32 bytes) or the SHA-256 of a longer one.  May import nothing of pspm
above the standard library, numpy, ``cryptography`` and ``noise`` (``noiseprotocol``).
"""
import hashlib
import hmac
import ipaddress
import json
import math
import os
import re
import socket
import stat
import struct
from dataclasses import dataclass
from functools import cache

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

MAGIC = b"PSPM"
VERSION = 3
HELLO, REPLY, DATA = 1, 2, 3
TYPES = (HELLO, REPLY, DATA)
NOISE_NAME = b"Noise_NNpsk0_25519_ChaChaPoly_SHA256"
TAG_SIZE = 16
MAX_DOF = 255
#: sequence numbers are u64 on the wire but int64 in the receiver rule (numba): larger is "range"
SEQ_LIMIT = 2 ** 63
#: |t_send| above this [s] (~30 years of host uptime) is not a monotonic clock reading: "range"
T_SEND_LIMIT = 1e9
#: ``--insecure`` key: publicly known (any local user holds it), so only accepted when both ends
#: are loopback, and the energy it may credit is capped (``pspm.runtime.ledger``)
INSECURE_KEY = hashlib.sha256(b"pspm-insecure-loopback-only").digest()
MIN_KEY_BYTES = 32

_HEADER = struct.Struct("<4sBBBBQ")          # magic, version, type, dof, reserved, sid
HEADER_SIZE = _HEADER.size                   # 16 with the sid
_SEQ = struct.Struct("<Q")
DATA_AD_SIZE = HEADER_SIZE + 8
HELLO_PAYLOAD = struct.Struct("<QQ")         # sid, t_wall [ns]
STAMP = struct.Struct("<Q")                  # the hello's freshness stamp in clear, t_wall [ns]
MAC_SIZE = 16
HELLO_SIZE = HEADER_SIZE + STAMP.size + 32 + HELLO_PAYLOAD.size + TAG_SIZE + MAC_SIZE
REPLY_SIZE = HEADER_SIZE + 32 + TAG_SIZE + MAC_SIZE
#: largest key file read [bytes]; a longer one is refused, never read in part
MAX_KEY_FILE = 1 << 16

#: rejection reasons, in the order they are checked.  Before any authentication: ``short``,
#: ``magic``, ``version``, ``type``, ``dof``, ``long``, ``reserved``, ``role`` (a type this side never takes:
#: a hello at the master, a reply at the slave), ``session`` (no such session or handshake),
#: ``mac`` (a hello's or reply's MAC: no key), ``duplicate`` / ``old`` (sequence number seen, or below
#: the replay window: checked before the decryption), ``rate`` (hellos beyond the responder's
#: rate), ``budget`` (a data datagram beyond the failed-decryption budget: not decrypted); the
#: cryptography: ``auth`` (AEAD tag or handshake failed: another key, another scenario, a
#: forgery); authenticated (or under the MAC) but refused: ``hello_replay`` (a hello stamped not
#: newer than the newest taken), ``nonfinite``, ``range`` (also a sequence number >= 2**63,
#: refused before the replay window moves), ``negative_dE``, ``dE_cap``
REASONS = ("short", "magic", "version", "type", "dof", "long", "reserved", "role", "session", "mac", "duplicate",
           "old", "rate", "budget", "auth", "hello_replay", "nonfinite", "range", "negative_dE", "dE_cap")
#: outcomes that are not rejections: a data packet taken, a handshake message taken
OUTCOMES = ("ok", "handshake") + REASONS


@dataclass(frozen=True)
class Packet:
    """One data datagram's content.

    Attributes
    ----------
    session : int
        Session id (u64) of the handshake that made the keys it was sealed with.
    seq : int
        Sequence number within the session and direction, 0 <= seq < 2**63.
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


def data_size(dof):
    """Data datagram size [bytes] for ``dof`` position coordinates (1 .. 255)."""
    if not 1 <= dof <= MAX_DOF:
        raise ValueError(f"dof must be in 1 .. {MAX_DOF}, got {dof}")
    return DATA_AD_SIZE + 8 * (dof + 2) + TAG_SIZE


packet_size = data_size


@cache
def _plain(dof):
    """struct of the sealed part of a data datagram: t_send, x (dof f64), dE."""
    return struct.Struct(f"<d{dof}dd")


def header(kind, dof, sid):
    """The 16 cleartext bytes every datagram starts with."""
    return _HEADER.pack(MAGIC, VERSION, kind, dof, 0, sid)


def parse_header(data, dof):
    """(kind, sid, reason) of a datagram's header; reason "ok" or the first failing check
    (``short``, ``magic``, ``version``, ``type``, ``dof``, ``reserved``, ``long``); never raises."""
    if len(data) < HEADER_SIZE:
        return None, None, "short"
    magic, version, kind, d, reserved, sid = _HEADER.unpack_from(data)
    if magic != MAGIC:
        return None, None, "magic"
    if version != VERSION:
        return None, None, "version"
    if kind not in TYPES:
        return None, None, "type"
    if d != dof:
        return None, None, "dof"
    size = data_size(dof) if kind == DATA else HELLO_SIZE if kind == HELLO else REPLY_SIZE
    if len(data) < size:
        return None, None, "short"
    if len(data) > size:
        return None, None, "long"
    if reserved != 0:
        return None, None, "reserved"
    return kind, sid, "ok"


def data_seq(data):
    """The cleartext sequence number of a data datagram (its header checked first)."""
    return _SEQ.unpack_from(data, HEADER_SIZE)[0]


def nonce(seq):
    """ChaCha20-Poly1305 nonce of sequence number ``seq``: Noise's ChaChaPoly encoding."""
    return b"\0\0\0\0" + _SEQ.pack(seq)


class DataCipher:
    """Seals and opens the data datagrams of one session and direction.

    Parameters
    ----------
    key : bytes, length 32
        Session key of this direction (from the Noise handshake's split).
    """

    __slots__ = ("_aead",)

    def __init__(self, key):
        self._aead = ChaCha20Poly1305(key)

    def seal(self, sid, seq, t_send, x, dE):
        """Data datagram of one packet.  ``seq`` must be unused in this session and direction."""
        dof = len(x)
        if not 1 <= dof <= MAX_DOF:
            raise ValueError(f"packet dof (len(x)) must be in 1 .. {MAX_DOF}, got {dof}")
        if not 0 <= seq < SEQ_LIMIT:
            raise ValueError(f"packet seq must be in 0 .. 2**63 - 1, got {seq}")
        ad = header(DATA, dof, sid) + _SEQ.pack(seq)
        return ad + self._aead.encrypt(nonce(seq), _plain(dof).pack(t_send, *x, dE), ad)

    def open(self, data, dof, *, dE_cap, x_limit):
        """(Packet, "ok") or (None, reason) of a data datagram whose header, session and replay
        window were checked: ``auth``, then the authenticated values (``nonfinite``, ``range``,
        ``negative_dE``, ``dE_cap``)."""
        ad = bytes(data[:DATA_AD_SIZE])
        try:
            plain = self._aead.decrypt(nonce(_SEQ.unpack_from(ad, HEADER_SIZE)[0]), bytes(data[DATA_AD_SIZE:]), ad)
        except InvalidTag:
            return None, "auth"
        # authenticated from here on: what remains guards against a buggy or hostile key holder
        values = _plain(dof).unpack(plain)
        if not all(map(math.isfinite, values)):
            return None, "nonfinite"
        t_send, x, dE = values[0], values[1:-1], values[-1]
        seq = _SEQ.unpack_from(ad, HEADER_SIZE)[0]
        # written as not (a <= b) so that a NaN limit rejects instead of accepting everything
        if seq >= SEQ_LIMIT or not abs(t_send) <= T_SEND_LIMIT or not all(abs(v) <= x_limit for v in x):
            return None, "range"
        if dE < 0.0:
            return None, "negative_dE"
        if not dE <= dE_cap:
            return None, "dE_cap"
        return Packet(_HEADER.unpack_from(ad)[5], seq, t_send, x, dE + 0.0), "ok"   # + 0.0: -0.0 -> 0.0


class DecodeStats:
    """Datagrams counted by outcome: ``"ok"``, ``"handshake"`` and each of ``REASONS``."""

    def __init__(self):
        self._n = dict.fromkeys(OUTCOMES, 0)

    def count(self, reason):
        """Count one datagram with outcome ``reason``; returns its new count."""
        if reason not in self._n:
            raise ValueError(f"unknown decode outcome {reason!r}; expected one of {OUTCOMES}")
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
        """Datagrams rejected (every outcome in ``REASONS``)."""
        return sum(self._n[r] for r in REASONS)

    def as_dict(self):
        """{outcome: count} for every outcome (zeros included)."""
        return dict(self._n)

    def __repr__(self):
        return f"DecodeStats({self.as_dict()})"


def new_session_id():
    """A random u64 session id."""
    return int.from_bytes(os.urandom(8), "little")


# --- the prologue: what both sides must agree on -----------------------------------------------

#: config keys both sides must share (as the independent checker's per-side layout check)
SHARED_KEYS = ("dof", "mode", "servo_rate", "pspm.enabled", "pspm.iir", "network.period", "master.K", "master.B",
               "master.E0", "master.Ebar", "slave.K", "slave.B", "slave.E0", "slave.Ebar")


def _lookup(cfg, key):
    for part in key.split("."):
        cfg = cfg[part]
    return cfg


def prologue(cfg):
    """Noise prologue of a scenario: the protocol, the roles and the shared parameters.

    Parameters
    ----------
    cfg : dict
        Resolved scenario config; ``SHARED_KEYS`` are bound.

    Returns
    -------
    bytes
    """
    shared = {k: _lookup(cfg, k) for k in SHARED_KEYS}
    blob = json.dumps(shared, sort_keys=True, separators=(",", ":")).encode()
    return b"pspm wire v3; initiator master (side 1), responder slave (side 2); " + hashlib.sha256(blob).digest()


def mac_key(psk):
    """The key of the handshake datagrams' MAC, derived from the Noise PSK (never the PSK itself)."""
    return hashlib.blake2s(b"pspm mac1 v3" + psk, digest_size=32).digest()


def mac(key, body):
    """MAC of a hello's or reply's bytes before it: keyed BLAKE2s, 16 bytes."""
    return hashlib.blake2s(bytes(body), key=key, digest_size=MAC_SIZE).digest()


def mac_ok(key, body, tag):
    """Whether ``tag`` is the MAC of ``body`` (compared in constant time)."""
    return hmac.compare_digest(mac(key, body), bytes(tag))


def noise_psk(key):
    """The 32-byte Noise PSK of a pre-shared key (the key itself, or SHA-256 of a longer one)."""
    return key if len(key) == 32 else hashlib.sha256(b"pspm psk " + key).digest()


# --- keys -------------------------------------------------------------------------------------

_HEX = re.compile(rb"(?:[0-9a-fA-F]{2})+")


def _parse_key(raw, source):
    raw = raw.strip()
    # strictly an even number of hex digits and nothing else (bytes.fromhex would skip spaces)
    if _HEX.fullmatch(raw) is None:
        raise ValueError(f"{source}: key must be hex digits ({2 * MIN_KEY_BYTES} or more, i.e. >= "
                         f"{MIN_KEY_BYTES} random bytes), got {len(raw)} characters that are not; "
                         "make one with `pspm keygen FILE`")
    key = bytes.fromhex(raw.decode("ascii"))
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"{source}: key must be at least {MIN_KEY_BYTES} bytes ({2 * MIN_KEY_BYTES} hex "
                         f"digits), got {len(key)}; make one with `pspm keygen FILE`")
    return key


def load_key(key_file, env):
    """The pre-shared key from ``key_file`` or else ``env["PSPM_KEY"]``; None if neither is given.

    Parameters
    ----------
    key_file : str or None
        Path of a file holding the key (``--key-file``); it must not be readable by group or
        others (as ``pspm keygen`` writes it, mode 0600).
    env : Mapping
        Environment (``os.environ``); ``PSPM_KEY`` is used when ``key_file`` is None.

    The content is stripped of surrounding whitespace and must be an even number of hex digits
    for at least 32 bytes.  Raises ``ValueError`` (one line, naming --key-file / PSPM_KEY) for an
    unreadable, group/other-readable or over 64 KiB (``MAX_KEY_FILE``) file, or a key that is not hex or is too short.
    """
    if key_file is not None:
        try:
            fd = os.open(key_file, os.O_RDONLY)
        except OSError as e:
            raise ValueError(f"--key-file {key_file}: cannot read ({e.strerror or e})") from None
        with os.fdopen(fd, "rb") as f:
            mode = os.fstat(f.fileno()).st_mode        # the file read, not a name swapped meanwhile
            if mode & (stat.S_IRWXG | stat.S_IRWXO):
                raise ValueError(f"--key-file {key_file}: readable or writable by group or others (mode "
                                 f"{stat.S_IMODE(mode):04o}); run `chmod 600 {key_file}`")
            raw = f.read(MAX_KEY_FILE + 1)
        if len(raw) > MAX_KEY_FILE:
            raise ValueError(f"--key-file {key_file}: larger than {MAX_KEY_FILE} bytes (64 KiB); a key file holds "
                             "one hex key, as `pspm keygen FILE` writes it")
        return _parse_key(raw, f"--key-file {key_file}")
    value = env.get("PSPM_KEY")
    if value is None:
        return None
    if isinstance(value, str):
        value = value.encode("utf-8", "surrogateescape")    # as os.environb would give it
    return _parse_key(value, "PSPM_KEY")


def keygen(path, nbytes=32):
    """Write a fresh random key (``nbytes`` random bytes as hex and a newline) to a new file of
    mode 0600.  Never overwrites: ``ValueError`` (one line) if ``path`` exists or cannot be made.
    """
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise ValueError(f"keygen {path}: file exists (never overwritten); remove it or choose another name") \
            from None
    except OSError as e:
        raise ValueError(f"keygen {path}: cannot create ({e.strerror or e})") from None
    try:
        os.fchmod(fd, 0o600)          # whatever the umask
        os.write(fd, os.urandom(nbytes).hex().encode() + b"\n")
    finally:
        os.close(fd)


def _is_loopback(host):
    host = str(host).strip()
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        ips = [ipaddress.ip_address(host)]
    except ValueError:
        # a name: resolved, and loopback only if every address it resolves to is
        try:
            infos = socket.getaddrinfo(host, None, 0, socket.SOCK_DGRAM)
        except (OSError, UnicodeError):
            return False
        ips = [ipaddress.ip_address(i[4][0].split("%")[0]) for i in infos]
    if not ips:
        return False
    for ip in ips:
        mapped = getattr(ip, "ipv4_mapped", None)
        if not (ip.is_loopback or (mapped is not None and mapped.is_loopback)):
            return False
    return True


def check_insecure_allowed(bind_host, peer_host):
    """Raise ``ValueError`` unless both hosts are loopback (127.0.0.0/8, ::1, or a name such as
    ``localhost`` that resolves to loopback addresses only).

    ``--insecure`` uses the public ``INSECURE_KEY``, i.e. no authentication at all, which is
    acceptable only when no other machine can reach either socket (any local user still can:
    the energy it credits is capped).
    """
    bad = [f"{what} {h!r}" for what, h in (("--bind", bind_host), ("--peer", peer_host))
           if not _is_loopback(h)]
    if bad:
        raise ValueError(f"--insecure is allowed only on loopback (127.0.0.0/8, ::1, localhost), got "
                         f"{' and '.join(bad)}; pass --key-file F or set PSPM_KEY instead")
