"""UDP relay that applies a scenario's channel model to real datagrams, in both directions.

The master sends to the relay's master-side socket (``listen_master``), the slave to its
slave-side socket (``listen_slave``).  Each datagram received on one side gets its fate from
``pspm.network.channel.draw_copies`` -- the simulator's channel model: duplication, one-way
delay from the scenario's ``network.delay`` distribution, trace or recording (``recorded``: by
the datagram's time since the start), Bernoulli loss per copy or Gilbert-Elliott bursts
(``network.loss_model = "gilbert"``, one chain per direction; a live ``loss`` switches it to
Bernoulli loss) --
and every surviving copy leaves through the *other* side's socket at arrival time + delay, so
each side sees the relay at the address it sends to.  Datagrams are never parsed (the relay
holds no key: wire format 3 is sealed end to end): empty, garbage and 64 KiB datagrams are
forwarded like any other.  During a partition window every datagram that arrives is dropped.

Live control (``--control PATH``, used by the dashboard of ``pspm teleop``): a Unix datagram
socket (in a private directory: only this user reaches it) takes JSON commands ``{"cmd":
"relay", "delay_min": S, "delay_max": S, "loss": P, "duplicate": P}`` (any of the four) that
change the channel model from the next datagram on; each is checked (``check_channel``), and
the sender gets one JSON datagram back: ``{"ok": true, "channel": {...}}`` or ``{"ok": false,
"error": ONE LINE}``.  Every change is recorded in the stats (``channel_changes``).

Against floods: each socket is connected to its one configured peer (``listen_master`` to the
master, ``listen_slave`` to the slave), so the kernel drops datagrams from any other address
before the relay sees them, and nothing is ever sent anywhere else; the queue of copies in
flight is bounded (``QUEUE_MAX`` copies, ``QUEUE_BYTES`` bytes): a copy beyond is dropped and
counted as ``overflow``.

Directions are named as in the simulator's results: ``"1->2"`` (index 0, master -> slave) and
``"2->1"`` (index 1, slave -> master).  The index of a datagram in its direction (0, 1, ...) is
its sequence number for the channel model (the row of a delay trace).

Its command (``pspm relay``) is ``pspm.apps.relay``.  May import numpy, pspm.parse, pspm.network,
pspm.scenarios and the header constants of pspm.runtime.wire.
"""
import heapq
import itertools
import json
import math
import os
import selectors
import socket
import threading
import time

import numpy as np

from pspm.network.channel import GilbertElliott, draw_copies, load_delay_spec
from pspm.parse import check_partitions  # noqa: F401 (also this module's API)
from pspm.parse import hostport as parse_addr  # noqa: F401 (this module's name of it)
from pspm.runtime.wire import DATA, MAGIC, VERSION

DIRECTIONS = ("1->2", "2->1")
STAT_KEYS = ("received", "forwarded", "lost", "duplicated", "partitioned", "overflow", "bytes", "errors", "data",
             "data_dropped")
#: largest datagram read whole (a UDP payload is at most 65 507 bytes over IPv4)
MAX_DATAGRAM = 65536
#: longest select() wait [s]: bounds how late a ``stop_event`` or an injected clock is noticed
POLL = 0.05
#: most datagrams read from one socket per wake-up, so that due copies are not starved
BURST = 256
#: socket buffer asked for [bytes]: bursts of small datagrams must not overflow the kernel queue
SOCKET_BUFFER = 4 * 1024 * 1024
#: largest control command [bytes]
CONTROL_MAX = 1024
#: the fields of a live channel change and their bounds
CHANNEL_KEYS = ("delay_min", "delay_max", "loss", "duplicate")
#: the longest one-way delay a live change may set [s]
DELAY_MAX = 10.0
#: most copies in flight, both directions together (genuine traffic: 2 x 200 datagrams/s x the
#: longest delay x 2 copies, ~600 at 0.7 s), and most bytes they may hold
QUEUE_MAX = 8192
QUEUE_BYTES = 16 * 1024 * 1024


def _is_data(datagram):
    """Whether a datagram's cleartext header says wire format 3 data (magic, version, type)."""
    return len(datagram) >= 6 and datagram[:4] == MAGIC and datagram[4] == VERSION and datagram[5] == DATA


def format_addr(addr):
    """'HOST:PORT' (IPv6 hosts in brackets) of a (host, port, ...) socket address."""
    host, port = addr[0], addr[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def check_channel(cmd, current):
    """A live change of the channel model, checked: ``cmd`` a dict with any of ``CHANNEL_KEYS``
    (and ``"cmd": "relay"``), ``current`` the channel now (``Relay.channel()``).

    Returns
    -------
    dict
        The new channel: ``{"delay": {"kind": "uniform", "min": S, "max": S}, "loss": P,
        "duplicate": P}`` (a delay given switches a trace to a uniform delay).

    Raises
    ------
    ValueError
        One line naming the field and what is allowed.
    """
    if not isinstance(cmd, dict):
        raise ValueError("relay: expected a JSON object")
    bad = set(cmd) - set(CHANNEL_KEYS) - {"cmd"}
    if bad:
        raise ValueError(f"relay: unknown field {sorted(bad)[0][:40]!r}; allowed: {', '.join(CHANNEL_KEYS)}")
    if not any(k in cmd for k in CHANNEL_KEYS):
        raise ValueError(f"relay: give at least one of {', '.join(CHANNEL_KEYS)}")
    for k in CHANNEL_KEYS:
        if k in cmd:
            v = cmd[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"relay.{k}: expected a finite number, got {str(v)[:40]!r}")
            hi = DELAY_MAX if k.startswith("delay") else 1.0
            if not 0.0 <= v <= hi:
                unit = " s" if k.startswith("delay") else ""
                raise ValueError(f"relay.{k}: must be in [0, {hi:g}]{unit}, got {v:g}")
    d = dict(current["delay"])
    if "delay_min" in cmd or "delay_max" in cmd:
        lo = float(cmd.get("delay_min", d["min"]))
        hi = float(cmd.get("delay_max", d["max"]))
        if hi < lo:
            raise ValueError(f"relay.delay_max: must be >= delay_min ({lo:g} s), got {hi:g}")
        d = {"kind": "uniform", "min": lo, "max": hi}
    return {"delay": d, "loss": float(cmd.get("loss", current["loss"])),
            "duplicate": float(cmd.get("duplicate", current["duplicate"]))}


def _sockaddr(name, addr, *, family=socket.AF_UNSPEC, passive=False):
    """(family, sockaddr) of a (host, port) address; OSError naming it if it does not resolve."""
    try:
        host, port = addr
        infos = socket.getaddrinfo(host or None, int(port), family, socket.SOCK_DGRAM, 0,
                                   socket.AI_PASSIVE if passive else 0)
    except (TypeError, ValueError):
        raise ValueError(f"relay {name}: expected a (host, port) address, got {addr!r}") from None
    except socket.gaierror as exc:
        raise OSError(exc.errno, f"relay {name}: cannot resolve {format_addr((str(host), port))}: "
                                 f"{exc.strerror}") from None
    return infos[0][0], infos[0][4]


def _bind(name, addr):
    family, sa = _sockaddr(name, addr, passive=True)
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        # no SO_REUSEADDR: a second relay (or side) on the same port must fail, not share it
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER)
            except OSError:
                pass            # the kernel's default buffer still works, only smaller
        sock.bind(sa)
        sock.setblocking(False)
    except OSError as exc:
        sock.close()
        raise OSError(exc.errno, f"relay {name}: cannot bind {format_addr(addr)}: "
                                 f"{exc.strerror or exc}") from None
    return sock


class Relay:
    """UDP relay applying a scenario's channel model in both directions.

    Sockets are bound on construction (binding an address in use raises ``OSError`` naming the
    address) and closed by ``close`` or on leaving a ``with`` block.

    Parameters
    ----------
    cfg : dict
        Resolved scenario config (``pspm.scenarios.resolve``); uses ``network.loss``,
        ``network.duplicate``, ``network.delay`` and, without ``seed``, ``seed``.
    listen_master, listen_slave : (str, int)
        Addresses bound for the master's and the slave's datagrams (port 0: any free port, see
        ``listen_master_addr``).
    master_addr, slave_addr : (str, int)
        Where datagrams go: those received on ``listen_master`` to ``slave_addr`` (direction 0,
        sent from ``listen_slave``), those on ``listen_slave`` to ``master_addr`` (direction 1,
        sent from ``listen_master``).
    seed : int or numpy.random.SeedSequence, optional
        Seed of ``numpy.random.default_rng``; default ``cfg["seed"]``.  Each direction has its
        own stream, so the fate of the k-th datagram of a direction depends only on the seed.
    partitions : sequence of (float, float)
        Windows [t0, t1) [s] during which every arriving datagram is dropped, counted from the
        start of the first ``run`` or, with ``partition_from="first"``, from the first datagram
        (the sides of a teleoperator start a few seconds after their relay).
    partition_from : {"start", "first"}
        The origin of the partition windows.
    clock : callable
        Monotonic clock [s] (injected for tests); default ``time.monotonic``.
    queue_max, queue_bytes : int
        Bounds of the queue of copies in flight (``QUEUE_MAX``, ``QUEUE_BYTES``).
    control : str, optional
        Path of a Unix datagram socket to bind for live changes of the channel model (see the
        module docstring; removed by ``close``).
    """

    def __init__(self, *, cfg, listen_master, listen_slave, master_addr, slave_addr, seed=None,
                 partitions=(), clock=time.monotonic, partition_from="start", queue_max=QUEUE_MAX,
                 queue_bytes=QUEUE_BYTES, control=None):
        net = cfg["network"]
        self._delay = {k: v for k, v in net["delay"].items()}
        self._recorded, self._duration = net.get("recorded"), cfg["duration"]
        self._spec = load_delay_spec(net["delay"], recorded=self._recorded, duration=self._duration)
        self._loss = float(net["loss"])
        self._ge = [GilbertElliott.from_config(net) for _ in DIRECTIONS]    # None: Bernoulli loss
        self._duplicate = float(net["duplicate"])
        self.partitions = check_partitions(partitions)
        self._clock = clock
        self._rng = np.random.default_rng(cfg["seed"] if seed is None else seed).spawn(2)
        self._stats = [dict.fromkeys(STAT_KEYS, 0) for _ in DIRECTIONS]
        self._index = [0, 0]
        self._queue = []                       # heap of (due [s], tie-break, direction, datagram)
        self._queue_max, self._queue_bytes, self._bytes = int(queue_max), int(queue_bytes), 0
        self._tie = itertools.count()
        self._t0 = None
        if partition_from not in ("start", "first"):
            raise ValueError(f"partition_from: must be 'start' or 'first', got {partition_from!r}")
        self._from_first = partition_from == "first"
        self._t_first = None
        self._stop = threading.Event()
        self._run_lock = threading.Lock()
        self._socks, self._wake, self._sel = [], [], None
        self._control = None
        self.control_stats = {"applied": 0, "refused": 0, "last_error": None}
        self.channel_changes = []          # (clock time [s], the channel set)
        try:
            self._socks = [_bind("listen_master", listen_master)]
            self._socks.append(_bind("listen_slave", listen_slave))
            # direction d leaves through the other side's socket, so in that socket's family
            self._dest = tuple(_sockaddr(name, addr, family=self._socks[1 - d].family)[1]
                               for d, (name, addr) in enumerate((("slave_addr", slave_addr),
                                                                 ("master_addr", master_addr))))
            # each socket talks to its one peer only: the kernel drops anything from elsewhere
            for d, sock in enumerate(self._socks):
                try:
                    sock.connect(self._dest[1 - d])
                except OSError as exc:
                    raise OSError(exc.errno, f"relay: cannot connect to {format_addr(self._dest[1 - d])}: "
                                             f"{exc.strerror or exc}") from None
            self._wake = list(socket.socketpair())
            for s in self._wake:
                s.setblocking(False)
            self._sel = selectors.DefaultSelector()
            for d, s in enumerate(self._socks):
                self._sel.register(s, selectors.EVENT_READ, d)
            self._sel.register(self._wake[0], selectors.EVENT_READ, None)
            if control is not None:
                self._control = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                try:
                    self._control.bind(str(control))
                except OSError as exc:
                    raise OSError(exc.errno, f"relay --control: cannot bind {control}: {exc.strerror or exc}") from None
                self._control.setblocking(False)
                self._sel.register(self._control, selectors.EVENT_READ, "control")
        except BaseException:
            self.close()
            raise

    # -- context manager -------------------------------------------------------------------
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        """Stop ``run`` (waiting for it to return) and close every socket; idempotent."""
        self.stop()
        with self._run_lock:
            if self._sel is not None:
                self._sel.close()
                self._sel = None
            for s in self._socks + self._wake:
                s.close()
            if self._control is not None:
                path = self._control.getsockname()
                self._control.close()
                self._control = None
                try:
                    os.unlink(path)
                except (OSError, TypeError):
                    pass
            self._socks, self._wake = [], []
            self._queue.clear()
            self._bytes = 0

    @property
    def closed(self):
        """Whether the sockets are closed."""
        return self._sel is None

    # -- addresses and statistics ----------------------------------------------------------
    @property
    def listen_master_addr(self):
        """(host, port) actually bound for the master's datagrams."""
        return self._socks[0].getsockname()[:2]

    @property
    def listen_slave_addr(self):
        """(host, port) actually bound for the slave's datagrams."""
        return self._socks[1].getsockname()[:2]

    @property
    def t0(self):
        """Clock time [s] at which the first ``run`` started (partitions count from it), or None."""
        return self._t0

    @property
    def pending(self):
        """Copies waiting for their send time."""
        return len(self._queue)

    def channel(self):
        """The channel model now: {"delay": {kind, min, max[, file]}, "loss", "duplicate"}."""
        ch = {"delay": {k: v for k, v in self._delay.items()}, "loss": self._loss, "duplicate": self._duplicate}
        if self._ge[0] is not None:
            g = self._ge[0]
            ch.update(loss_model="gilbert", gilbert={"p": g.p, "r": g.r, "loss_good": g.loss_good,
                                                     "loss_bad": g.loss_bad})
        return ch

    def set_channel(self, **change):
        """Change the channel model from the next datagram on (``check_channel``'s fields:
        ``delay_min``, ``delay_max`` [s], ``loss``, ``duplicate``); ValueError on a bad value,
        nothing changed.  Returns the new channel."""
        new = check_channel(change, self.channel())
        self._delay = new["delay"]
        self._spec = load_delay_spec(new["delay"], recorded=self._recorded, duration=self._duration)
        self._loss, self._duplicate = new["loss"], new["duplicate"]
        if "loss" in change:            # a loss given: Bernoulli loss from now on
            self._ge = [None for _ in DIRECTIONS]
        self.channel_changes.append((self._clock(), self.channel()))
        return self.channel()

    def _on_control(self):
        for _ in range(16):
            try:
                data, addr = self._control.recvfrom(CONTROL_MAX + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            try:
                if len(data) > CONTROL_MAX:
                    raise ValueError(f"relay: a command is at most {CONTROL_MAX} bytes, got {len(data)}")
                try:
                    cmd = json.loads(data)
                except (ValueError, UnicodeDecodeError):
                    raise ValueError("relay: expected a JSON object") from None
                if isinstance(cmd, dict) and cmd.get("cmd", "relay") != "relay":
                    raise ValueError(f"relay: cmd must be 'relay', got {str(cmd.get('cmd'))[:40]!r}")
                ch = self.set_channel(**{k: v for k, v in cmd.items() if k != "cmd"}) if isinstance(cmd, dict) \
                    else check_channel(cmd, self.channel())
                reply = {"ok": True, "channel": ch}
                self.control_stats["applied"] += 1
            except (ValueError, TypeError) as exc:
                msg = str(exc).splitlines()[0] if str(exc) else "relay: bad command"
                reply = {"ok": False, "error": msg}
                self.control_stats["refused"] += 1
                self.control_stats["last_error"] = msg
            if addr:
                try:
                    self._control.sendto(json.dumps(reply).encode(), addr)
                except OSError:
                    pass        # the asker is gone: nothing to tell

    def stats(self):
        """Counts per direction ``"1->2"``, ``"2->1"``.

        Returns
        -------
        dict of dict of int
            ``received`` datagrams and their ``bytes``; ``partitioned`` (dropped by a partition
            window); ``duplicated`` (datagrams given a second copy); copies ``lost``,
            ``overflow`` (dropped: the queue was full) and ``forwarded``; ``errors`` (copies
            the kernel refused to send, failed receives); ``data``: datagrams whose cleartext
            header says data (wire format 3), and ``data_dropped``: those of them none of whose
            copies was queued (lost by the channel model, a partition or the queue bound), the
            relay's own count of lost packets (a copy queued may still fail at ``errors``, or be
            in flight when the relay stops).
        """
        return {name: dict(s) for name, s in zip(DIRECTIONS, self._stats, strict=True)}

    # -- the loop --------------------------------------------------------------------------
    def stop(self):
        """Make ``run`` return soon, and any later ``run`` at once (safe from another thread or a
        signal handler)."""
        self._stop.set()
        if self._wake:
            try:
                self._wake[1].send(b"\0")
            except OSError:
                pass            # wake-up already pending (buffer full) or socket closing

    def run(self, duration=None, stop_event=None):
        """Relay until ``duration`` [s] of the clock has passed, ``stop_event`` is set or
        ``stop`` is called.  Copies still in flight stay queued for a later ``run``.

        Parameters
        ----------
        duration : float, optional
            Seconds to run; default until stopped.
        stop_event : threading.Event, optional
            Stops the relay when set (checked at least every ``POLL`` s).
        """
        if not self._run_lock.acquire(blocking=False):
            raise RuntimeError("Relay.run is already running")
        try:
            if self._sel is None:
                raise ValueError("relay is closed")
            now = self._clock()
            if self._t0 is None:
                self._t0 = now
            end = None if duration is None else now + float(duration)
            while not self._stop.is_set() and not (stop_event is not None and stop_event.is_set()):
                now = self._clock()
                self._send_due(now)
                if end is not None and now >= end:
                    break
                timeout = POLL
                if self._queue:
                    timeout = min(timeout, self._queue[0][0] - now)
                if end is not None:
                    timeout = min(timeout, end - now)
                for key, _ in self._sel.select(max(timeout, 0.0)):
                    if key.data is None:
                        self._drain_wake()
                    elif key.data == "control":
                        self._on_control()
                    else:
                        self._receive(key.data)
        finally:
            self._run_lock.release()

    def _drain_wake(self):
        try:
            while self._wake[0].recv(4096):
                pass
        except OSError:
            pass

    def _receive(self, d):
        sock, st = self._socks[d], self._stats[d]
        for _ in range(BURST):
            try:
                data, _ = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:         # e.g. an ICMP error queued on the socket: not a datagram
                st["errors"] += 1
                return
            self._admit(d, data, self._clock())

    def _admit(self, d, data, t):
        st = self._stats[d]
        seq = self._index[d]
        self._index[d] += 1
        if self._t_first is None:
            self._t_first = t
        age = t - (self._t_first if self._from_first else self._t0)
        queued = 0
        if any(t0 <= age < t1 for t0, t1 in self.partitions):
            st["partitioned"] += 1
        else:
            _, delays, lost = draw_copies(self._rng[d], [seq], delay_spec=self._spec, loss=self._loss,
                                          duplicate=self._duplicate, direction=d, t_send=[age],
                                          loss_model=self._ge[d])
            for delay in delays[~lost]:
                if len(self._queue) >= self._queue_max or self._bytes + len(data) > self._queue_bytes:
                    st["overflow"] += 1           # a flood must not grow the relay's memory
                    continue
                heapq.heappush(self._queue, (t + float(delay), next(self._tie), d, data))
                self._bytes += len(data)
                queued += 1
            st["duplicated"] += len(delays) - 1
            st["lost"] += int(lost.sum())
        if _is_data(data):      # the cleartext header's type byte only: the relay reads nothing else
            st["data"] += 1
            st["data_dropped"] += queued == 0
        st["bytes"] += len(data)
        # counted last: whoever reads ``received`` from another thread sees the copies queued
        st["received"] += 1

    def _send_due(self, now):
        q = self._queue
        while q and q[0][0] <= now:
            _, _, d, data = q[0]
            try:
                self._socks[1 - d].send(data)          # connected to self._dest[d]
                self._stats[d]["forwarded"] += 1
            except OSError:         # full send buffer, unreachable peer, too large for the path
                self._stats[d]["errors"] += 1
            heapq.heappop(q)
            self._bytes -= len(data)        # after counting: ``pending == 0`` means every count is final
