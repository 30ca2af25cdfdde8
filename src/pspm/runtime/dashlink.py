"""A side's link to the live dashboard: snapshots out, commands in, never waiting on it.

The dashboard (``pspm.dashboard``) runs in a process of its own.  A side talks to it through
Unix datagram sockets in a private directory (mode 0700, made by whoever starts the
dashboard: only this user can reach them): the side binds ``DIR/<role>.sock`` and sends to
``DIR/dash.sock``.

Out, every ``PUBLISH_EVERY`` servo ticks: a snapshot (one JSON datagram of a few kB): the
servo samples taken every ``SAMPLE_EVERY`` ticks since the last one (t, x, f, y, ybar, E, the
hand's reference), the side's energies, its counters (datagrams by outcome, the receiver's
judgement, deadline misses), the servo periods and one-way delays measured since, and the
packets it sent and received since (session, sequence number: the dashboard matches them to
count the energy in flight).  The socket is non-blocking: a snapshot the dashboard cannot take
now (its queue full, the dashboard absent or slow) is dropped and counted, never waited for.

In, read at most ``COMMANDS_PER_TICK`` datagrams every ``SAMPLE_EVERY`` ticks, only from
``DIR/dash.sock``, each at most ``COMMAND_MAX`` bytes, each checked by ``parse_command`` (the
dashboard checked it already, but this socket is the side's own edge): ``start``, ``stop``,
``pspm`` (``enabled``: PSPM on or off), ``hand`` (the pointer ``u`` in [0, 1] per pointer axis
and ``grasp``: the mouse operator).  What is refused is counted by reason and dropped.

May import the standard library, numpy and pspm.runtime.mouse.
"""
import json
import math
import os
import select
import socket
import time

import numpy as np

from pspm.runtime.mouse import pointer_axes

#: servo ticks between two snapshots (1 kHz: 50 per second)
PUBLISH_EVERY = 20
#: servo ticks between two plotted samples (1 kHz: 100 per second), and between two reads of
#: the command socket
SAMPLE_EVERY = 10
#: most commands read per read (a flood of commands cannot hold the servo loop)
COMMANDS_PER_TICK = 4
#: largest command datagram [bytes]
COMMAND_MAX = 512
#: most packets (sent, received) and samples (periods, delays) carried by one snapshot
SNAPSHOT_ITEMS = 256
#: the dashboard's socket and a side's, in the link directory
DASH_SOCK = "dash.sock"
COMMANDS = ("start", "stop", "pspm", "hand")
#: why a command was refused
REFUSALS = ("garbage", "too_large", "unknown_command", "bad_value", "out_of_range", "not_mouse", "foreign")


class CommandError(ValueError):
    """A refused command: ``reason`` (one of ``REFUSALS``) and a one-line message."""

    def __init__(self, reason, message):
        super().__init__(message)
        self.reason = reason


def parse_command(msg, *, dof, mouse, extra=()):
    """Check one command of the dashboard's protocol.

    Parameters
    ----------
    msg : bytes, str or dict
        The command: a JSON object ``{"cmd": NAME, ...}``.
    dof : int
        The scenario's degrees of freedom (a ``hand`` command has ``pointer_axes(dof)``
        fractions).
    mouse : bool
        Whether the operator is the pointer (``operator.mode = "mouse"``); a ``hand`` command
        is refused otherwise.
    extra : tuple of str
        Further command names accepted as they are (the dashboard's own, e.g. ``relay``).

    Returns
    -------
    dict
        ``{"cmd": "start"}``, ``{"cmd": "stop"}``, ``{"cmd": "pspm", "enabled": bool}`` or
        ``{"cmd": "hand", "u": [float, ...], "grasp": bool}`` (extra ones: the object as given).

    Raises
    ------
    CommandError
        With ``reason`` one of ``REFUSALS`` and a one-line message naming what is allowed.
    """
    if isinstance(msg, (bytes, bytearray, str)):
        if len(msg) > COMMAND_MAX:
            raise CommandError("too_large", f"command: at most {COMMAND_MAX} bytes, got {len(msg)}")
        try:
            msg = json.loads(msg)
        except (ValueError, UnicodeDecodeError):
            raise CommandError("garbage", "command: expected a JSON object {\"cmd\": ...}") from None
    if not isinstance(msg, dict) or not isinstance(msg.get("cmd"), str):
        raise CommandError("garbage", "command: expected a JSON object {\"cmd\": ...}")
    cmd = msg["cmd"]
    if cmd in extra:
        return msg
    if cmd not in COMMANDS:
        raise CommandError("unknown_command", f"cmd: must be one of {', '.join(COMMANDS + tuple(extra))}, "
                                              f"got {cmd[:40]!r}")
    allowed = {"start": {"cmd"}, "stop": {"cmd"}, "pspm": {"cmd", "enabled"}, "hand": {"cmd", "u", "grasp"}}[cmd]
    bad = set(msg) - allowed
    if bad:
        raise CommandError("bad_value", f"{cmd}: unknown field {sorted(bad)[0][:40]!r}; allowed: "
                                        f"{', '.join(sorted(allowed))}")
    if cmd == "pspm":
        if not isinstance(msg.get("enabled"), bool):
            raise CommandError("bad_value", "pspm.enabled: expected true or false")
        return {"cmd": "pspm", "enabled": msg["enabled"]}
    if cmd == "hand":
        if not mouse:
            raise CommandError("not_mouse", "hand: the operator is scripted (operator.mode = 'script'); "
                                            "run with --set operator.mode=mouse")
        k = pointer_axes(dof)
        u, grasp = msg.get("u"), msg.get("grasp")
        if not isinstance(grasp, bool):
            raise CommandError("bad_value", "hand.grasp: expected true or false")
        if not isinstance(u, list) or len(u) != k or not all(
                isinstance(q, (int, float)) and not isinstance(q, bool) for q in u):
            raise CommandError("bad_value", f"hand.u: expected a list of {k} numbers in [0, 1]")
        if not all(math.isfinite(q) and 0.0 <= q <= 1.0 for q in u):
            raise CommandError("out_of_range", f"hand.u: each must be in [0, 1], got {u}")
        return {"cmd": "hand", "u": [float(q) for q in u], "grasp": grasp}
    return {"cmd": cmd}


def _ring_since(ring, n0):
    """The samples a ``Ring`` got since it held ``n0`` (at most ``SNAPSHOT_ITEMS``, the latest)."""
    n = ring.n
    a = ring.kept()
    cap = len(ring._a)
    lo = max(n0, n - min(cap, SNAPSHOT_ITEMS))
    return [float(a[j % cap]) for j in range(lo, n)]


class SideLink:
    """The side's end of the link (see the module docstring).

    Parameters
    ----------
    directory : str or Path
        The link directory (private, mode 0700).
    role : {"master", "slave"}
        This side: its socket is ``directory/<role>.sock``.
    clock : callable
        The side's clock [s] (``wait_start`` polls with it).
    wait : bool
        Whether the run waits for a ``start`` command (``wait_start``).
    """

    def __init__(self, directory, role, *, clock=time.monotonic, wait=True):
        self.dir, self.role = str(directory), role
        self.path = os.path.join(self.dir, f"{role}.sock")
        self.peer = os.path.join(self.dir, DASH_SOCK)
        self.clock, self.wait = clock, wait
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            self.sock.bind(self.path)
            self.sock.setblocking(False)
        except OSError:
            self.sock.close()
            raise
        self.state = "waiting" if wait else "running"
        self.published = 0          # snapshots sent
        self.dropped = 0            # snapshots dropped (the dashboard's queue full, or absent)
        self.applied = {c: 0 for c in COMMANDS}
        self.refused = dict.fromkeys(REFUSALS, 0)
        self.last_error = None
        self.rows = []
        self._n_per = self._n_del = self._n_sent = self._n_recv = self._n_ev = 0
        self._cum = [0.0, 0.0, 0.0]    # dEx sent, dEy credited, dEd discarded [J], summed
        self._idx = None

    def close(self):
        try:
            self.sock.close()
        finally:
            try:
                os.unlink(self.path)
            except OSError:
                pass

    # -- commands -----------------------------------------------------------------------
    def _commands(self, side, limit=COMMANDS_PER_TICK):
        for _ in range(limit):
            try:
                data, addr = self.sock.recvfrom(COMMAND_MAX + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if addr != self.peer:         # only the dashboard's socket (another process of this user)
                self.refused["foreign"] += 1
                continue
            try:
                c = parse_command(data, dof=side.n, mouse=getattr(side.dev, "hand", None) is not None)
            except CommandError as exc:
                self.refused[exc.reason] += 1
                self.last_error = str(exc)
                continue
            self._apply(side, c)

    def _apply(self, side, c):
        cmd = c["cmd"]
        self.applied[cmd] += 1
        if cmd == "start":
            if self.state == "waiting":
                self.state = "running"
        elif cmd == "stop":
            side.stop = True
            side.stop_reason = side.stop_reason or "stopped from the dashboard"
        elif cmd == "pspm":
            side.enabled = c["enabled"]
        elif cmd == "hand":
            side.dev.hand.set(c["u"], c["grasp"])

    def wait_start(self, side):
        """Before the servo clock starts: take commands (and say so to the dashboard four times
        a second) until ``start``, or until the side is stopped (a signal, ``stop``)."""
        last = None
        while self.state == "waiting" and not side.stop:
            now = self.clock()
            if last is None or now - last >= 0.25:
                self._send(self._status(side, now))
                last = now
            try:
                select.select([self.sock], [], [], 0.05)
            except (OSError, ValueError):
                pass
            self._commands(side, limit=64)

    # -- snapshots ----------------------------------------------------------------------
    def _status(self, side, t):
        return {"v": 1, "role": self.role, "side": side.side, "state": self.state, "t": t, "enabled": side.enabled,
                "mouse": getattr(side.dev, "hand", None) is not None, "link": self.stats()}

    def _send(self, doc):
        try:
            self.sock.sendto(json.dumps(doc, separators=(",", ":")).encode(), self.peer)
            self.published += 1
        except (BlockingIOError, InterruptedError, FileNotFoundError, ConnectionRefusedError, OSError):
            self.dropped += 1            # never wait on the dashboard

    def tick(self, side, row, it):
        """At the end of servo tick ``it`` (``row``: its servo.csv row): a sample every
        ``SAMPLE_EVERY`` ticks (and the commands read), a snapshot every ``PUBLISH_EVERY``."""
        if it % SAMPLE_EVERY:
            return
        if self._idx is None:
            cols, n, s = side.servo.cols, side.n, side.side

            def ix(c):
                return [cols.index(q) for q in ([f"{c}{s}"] if n == 1 else [f"{c}{s}_{j}" for j in range(n)])]
            self._idx = np.array([cols.index("t"), *ix("x"), *ix("f"), *ix("y"), *ix("ybar"), cols.index(f"E{s}")])
            self._ke = cols.index(f"ke{s}")
            self._W = cols.index(f"W{s}") if f"W{s}" in cols else None
        dev = side.dev
        sample = row[self._idx].tolist()
        if getattr(dev, "operator", False):
            sample += [float(q) for q in dev.xh] + [1.0 if dev.grasp else 0.0]
        self.rows.append(sample)
        self._commands(side)
        if it % PUBLISH_EVERY == 0:
            self._publish(side, row)

    def _publish(self, side, row):
        ev = side.event_totals()          # the whole run's (a streamed run keeps few rows in memory)
        if ev["events"] > self._n_ev:
            self._cum = [ev["dEx"], ev["dEy"], ev["dEd"]]
            self._n_ev = ev["events"]
        sent = side.packets.sent_since(self._n_sent)
        self._n_sent = side.packets.n_sent
        recv = side.packets.received_since(self._n_recv)
        self._n_recv = side.packets.n_received
        n = side.n
        x = row[self._idx[1:1 + n]]
        yb = row[self._idx[1 + 3 * n:1 + 4 * n]]
        doc = self._status(side, float(row[0]))
        doc.update(
            rows=self.rows, E=side.E, Ebar=side.Ebar, K=side.K.tolist(), ke=float(row[self._ke]),
            W=None if self._W is None else float(row[self._W]),
            spring=float(0.5 * np.sum(side.K * (x - yb) ** 2)),
            energy_sent=self._cum[0], energy_credited=self._cum[1], energy_discarded=self._cum[2],
            decode=side.decode_stats.as_dict(), receiver=side.receiver.stats(), sent=side.sent,
            misses=side.misses, session=side.transport.live is not None,
            periods=_ring_since(side.periods, self._n_per), delays=_ring_since(side.delays, self._n_del),
            pk_sent=[[int(q[1]), int(q[2]), float(q[3]), float(q[4])] for q in sent[-SNAPSHOT_ITEMS:] if q[0]],
            pk_recv=[[int(q[0]), int(q[1])] for q in recv[-SNAPSHOT_ITEMS:]])
        self._n_per, self._n_del = side.periods.n, side.delays.n
        self.rows = []
        self._send(doc)

    def finish(self, side):
        """The run is over: a last snapshot says so."""
        self.state = "done"
        self._send(self._status(side, self.clock()))

    def stats(self):
        """Counters for the run summary: snapshots published and dropped, commands applied and
        refused (by reason), the latest refusal."""
        return {"published": self.published, "dropped": self.dropped, "applied": dict(self.applied),
                "refused": dict(self.refused), "last_error": self.last_error}
