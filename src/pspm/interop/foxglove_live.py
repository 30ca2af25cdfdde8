"""Live to Foxglove: ``pspm side|teleop ... --foxglove [--foxglove-port P]``.

A process of its own (``python -m pspm.interop.foxglove_live``), in the dashboard's place: it
binds the dashboard's socket of a private link directory (``pspm.runtime.dashlink``: mode 0700,
only this user reaches it), takes the sides' snapshots (every 20 servo ticks, one JSON
datagram each, sent without waiting: a snapshot it cannot take is dropped and counted by the
side) and republishes them with ``foxglove-sdk``'s WebSocket server (the Foxglove WebSocket
protocol, subprotocol ``foxglove.sdk.v1``) on 127.0.0.1, as JSON messages with JSON Schemas named
like the MCAP export's (``pspm.interop.mcap_export``), so one Foxglove layout serves both:

- ``/{role}/servo``: the samples of every 10th servo tick, fields as servo.csv's (``t``,
  ``x{s}``, ``f{s}``, ``y{s}``, ``ybar{s}``, ``E{s}``, per axis ``x{s}_{j}``; a simulated master's
  ``xh{s}``, ``grasp{s}``), log time ``t`` in ns (the host's monotonic clock, as the side's logs);
- ``/{role}/energy``: per snapshot ``t, E, Ebar, ke, W, spring, energy_sent, energy_credited,
  energy_discarded``;
- ``/{role}/state``: per snapshot and status ``t, state, enabled, misses, sent, session``;
- ``/{role}/packets_sent``: the packets sent since the last snapshot, ``session`` (16 hex
  digits), ``seq``, ``t_send``, ``dE`` as packets_sent.csv.

There is no Start button: once every side it serves has said it is waiting, the bridge sends
each its ``start``.  The servo loop never waits on the bridge (the link's non-blocking socket),
and the bridge never waits on a client: ``Channel.log`` queues into the SDK's server, whose
per-client backlog drops the oldest messages of a client that does not read.

Where it listens is the dashboard's rule: on loopback (the default, ``--foxglove-host``
127.0.0.1) it needs no token; bound anywhere else, every connection must carry the random token
printed in the URL (``ws://HOST:PORT/?token=...``), and one without it gets 403 before a byte
reaches the server.  The Foxglove WebSocket protocol has no access token of its own, so off
loopback the SDK's server listens on 127.0.0.1 only and a small gate (``TokenGate``) on the
host's address checks the token of each connection's HTTP upgrade request and then relays its
bytes both ways.  (An ssh tunnel to the loopback server, ``ssh -L 8766:127.0.0.1:8766 HOST``,
works too and needs no token.)  Needs the ``foxglove`` extra (``pip install 'pspm[foxglove]'``),
imported lazily.
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import hmac
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

from pspm.extras import MissingExtra
from pspm.runtime.dashlink import DASH_SOCK
from pspm.scenarios.config import ConfigError

EXTRA_MESSAGE = "--foxglove needs the 'foxglove' extra: pip install 'pspm[foxglove]'"
DEFAULT_PORT = 8766               # the dashboard's is 8765
READY = "foxglove.json"           # the bridge writes its port here once it serves
START_TIMEOUT = 20.0
TOKEN_ENV = "PSPM_FOXGLOVE_TOKEN"  # the bridge's token: in its environment, never on a command line
#: the gate reads at most this much of a request's head, for at most this long [s]
HEAD_MAX, HEAD_TIMEOUT = 16384, 5.0
_BODY = b"403: forbidden (the URL's token is missing or wrong)\n"
FORBIDDEN = (b"HTTP/1.1 403 Forbidden\r\nContent-Type: text/plain\r\nConnection: close\r\nContent-Length: "
             + str(len(_BODY)).encode() + b"\r\n\r\n" + _BODY)
ENERGY_FIELDS = ("t", "E", "Ebar", "ke", "W", "spring", "energy_sent", "energy_credited", "energy_discarded")
STATE_FIELDS = ("t", "state", "enabled", "misses", "sent", "session")
PACKET_FIELDS = ("session", "seq", "t_send", "dE")
#: (channel, field) -> JSON Schema type where it is not "number"
FIELD_TYPES = {("state", "state"): "string", ("state", "enabled"): "boolean", ("state", "session"): "boolean",
               ("state", "misses"): "integer", ("state", "sent"): "integer", ("packets_sent", "session"): "string",
               ("packets_sent", "seq"): "integer"}


class DependencyNotInstalled(MissingExtra):
    """foxglove-sdk is not installed (``pspm.extras.MissingExtra``: one line, exit 2 from the command
    line)."""

    extra = "foxglove"


def require():
    try:
        import foxglove
    except ImportError as exc:
        raise DependencyNotInstalled(EXTRA_MESSAGE) from exc
    return foxglove


def servo_fields(side, n, operator):
    """Field names of a snapshot's sample row (``SideLink.tick``'s order), as servo.csv's."""
    def ax(c):
        return [f"{c}{side}"] if n == 1 else [f"{c}{side}_{j}" for j in range(n)]
    out = ["t", *ax("x"), *ax("f"), *ax("y"), *ax("ybar"), f"E{side}"]
    if operator:
        out += [*ax("xh"), f"grasp{side}"]
    return out


def _ns(t):
    return max(0, round(float(t) * 1e9))


class TokenGate:
    """A TCP gate in front of a server on 127.0.0.1: each connection's HTTP request (the WebSocket
    upgrade) must carry ``?token=TOKEN`` (compared in constant time), or it gets ``403`` and is
    closed; a good one goes on to the server with the token taken out of its URL, and its bytes
    are relayed both ways until either end closes.  It runs its own event loop in a daemon
    thread (``start``), counting ``accepted`` and ``refused`` connections.

    Parameters
    ----------
    host : str
        Address to listen on (any but loopback: on loopback no gate is needed).
    port : int
        TCP port (0: any free one; ``port`` holds the one bound once ``start`` returns).
    backend : int
        Port of the server on 127.0.0.1.
    token : str
        The access token.
    """

    def __init__(self, host, port, backend, token):
        self.host, self.port, self.backend, self.token = host, port, backend, token
        self.accepted = self.refused = 0
        self._loop = asyncio.new_event_loop()
        self._server = None

    def start(self):
        """Listen (``OSError`` if the port is taken), then serve in a daemon thread."""
        try:
            self._server = self._loop.run_until_complete(asyncio.start_server(self._conn, self.host, self.port))
        except BaseException:
            self._loop.close()
            raise
        self.port = self._server.sockets[0].getsockname()[1]
        self._thread = threading.Thread(target=self._loop.run_forever, name="foxglove-gate", daemon=True)
        self._thread.start()
        return self

    async def _shutdown(self):
        self._server.close()
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    def close(self):
        """Stop listening, end every relayed connection, stop the thread (idempotent)."""
        if self._server is None or self._loop.is_closed():
            return
        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(timeout=5)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)
        if not self._thread.is_alive():
            self._loop.close()

    def _check(self, head):
        """The head to forward (the token taken out of the URL), or None if the token is wrong."""
        line, sep, rest = head.partition(b"\r\n")
        parts = line.split(b" ")
        if len(parts) != 3 or not sep:
            return None
        try:
            url = urlsplit(parts[1].decode("ascii"))
        except UnicodeDecodeError:
            return None
        query = parse_qsl(url.query, keep_blank_values=True)
        got = [v for k, v in query if k == "token"]
        if len(got) != 1 or not hmac.compare_digest(got[0].encode(), self.token.encode()):
            return None
        target = urlunsplit(("", "", url.path or "/", urlencode([(k, v) for k, v in query if k != "token"]), ""))
        return b" ".join([parts[0], target.encode("ascii"), parts[2]]) + sep + rest

    async def _conn(self, reader, writer):
        try:
            try:
                head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HEAD_TIMEOUT)
            except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError):
                head = None
            fwd = None if head is None or len(head) > HEAD_MAX else self._check(head)
            if fwd is None:
                self.refused += 1
                writer.write(FORBIDDEN)
                await writer.drain()
                return
            self.accepted += 1
            br, bw = await asyncio.open_connection("127.0.0.1", self.backend)
            bw.write(fwd)
            await asyncio.gather(self._pipe(reader, bw), self._pipe(br, writer))
        except OSError:
            pass
        finally:
            with contextlib.suppress(OSError):
                writer.close()

    @staticmethod
    async def _pipe(src, dst):
        try:
            while True:
                data = await src.read(1 << 16)
                if not data:
                    break
                dst.write(data)
                await dst.drain()
        except OSError:
            pass
        finally:
            with contextlib.suppress(OSError):
                dst.close()


class Bridge:
    """The bridge's loop (in its own process): link socket in, Foxglove channels out.

    Parameters
    ----------
    directory : str
        The link directory; the bridge binds ``directory/dash.sock``.
    roles : sequence of str
        The sides it serves (and starts once all wait).
    port : int
        TCP port of the WebSocket server (0: any free one).
    host : str
        Address to listen on (default 127.0.0.1).
    token : str, optional
        With it (a host off loopback): the server listens on 127.0.0.1 at any free port and a
        ``TokenGate`` on ``host:port`` lets only connections with the token through.
    """

    def __init__(self, directory, roles, *, port=DEFAULT_PORT, host="127.0.0.1", token=None):
        self._fg = require()
        self.dir, self.roles = str(directory), tuple(roles)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(os.path.join(self.dir, DASH_SOCK))
        self.sock.settimeout(0.1)
        self.gate = None
        if token is None:
            self.server = self._fg.start_server(name="pspm", host=host, port=port)
            self.port = self.server.port
        else:
            self.server = self._fg.start_server(name="pspm", host="127.0.0.1", port=0)
            try:
                self.gate = TokenGate(host, port, self.server.port, token).start()
            except OSError:
                with contextlib.suppress(Exception):
                    self.server.stop()
                raise
            self.port = self.gate.port
        self._chans = {}
        self.waiting, self.started = set(), False
        self.snapshots = self.messages = 0

    def _channel(self, topic, fields):
        ch = self._chans.get(topic)
        if ch is None:
            name = "pspm." + topic.strip("/").replace("/", ".")
            # one type per field (Foxglove's JSON Schema reader refuses a list of types)
            props = {f: {"type": FIELD_TYPES.get((topic.rsplit("/", 1)[-1], f), "number")} for f in fields}
            schema = self._fg.Schema(name=name, encoding="jsonschema",
                                     data=json.dumps({"title": name, "type": "object", "properties": props}).encode())
            ch = self._chans[topic] = self._fg.Channel(topic, schema=schema, message_encoding="json")
        return ch

    def _log(self, topic, fields, values, t):
        self._channel(topic, fields).log(dict(zip(fields, values, strict=True)), log_time=_ns(t))
        self.messages += 1

    def handle(self, doc):
        """One snapshot or status of a side."""
        role, s, t = doc.get("role"), doc.get("side"), doc.get("t", 0.0)
        if role not in self.roles:
            return
        self.snapshots += 1
        if doc.get("state") == "waiting":
            self.waiting.add(role)
            if not self.started and self.waiting >= set(self.roles):
                for r in self.roles:         # no Start button: everyone ready, everyone starts
                    with contextlib.suppress(OSError):
                        self.sock.sendto(b'{"cmd":"start"}', os.path.join(self.dir, f"{r}.sock"))
                self.started = True
        self._log(f"/{role}/state", STATE_FIELDS, [t, doc.get("state"), doc.get("enabled"), doc.get("misses"),
                                                   doc.get("sent"), doc.get("session")], t)
        rows = doc.get("rows")
        if rows is None:
            return
        n = len(doc["K"])
        fields = servo_fields(s, n, bool(rows) and len(rows[0]) > 4 * n + 2)
        for row in rows:
            self._log(f"/{role}/servo", fields, row, row[0])
        self._log(f"/{role}/energy", ENERGY_FIELDS, [t] + [doc.get(k) for k in ENERGY_FIELDS[1:]], t)
        for sess, seq, t_send, dE in doc.get("pk_sent", ()):
            self._log(f"/{role}/packets_sent", PACKET_FIELDS, [f"{sess:016x}", seq, t_send, dE], t_send)

    def serve(self, stop=lambda: False):
        while not stop():
            try:
                data = self.sock.recv(1 << 20)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                doc = json.loads(data)
            except ValueError:
                continue
            if isinstance(doc, dict):
                self.handle(doc)

    def close(self):
        if self.gate is not None:
            self.gate.close()
        with contextlib.suppress(Exception):
            self.server.stop()
        self.sock.close()


class FoxgloveLive:
    """The bridge's process and its link directory, for ``pspm side``/``teleop`` (a context
    manager: both always go).  Duck-types what ``pspm teleop`` uses of ``Dashboard``: ``dir``,
    ``relay_path`` (None: no live channel control), ``notify``, ``url``."""

    relay_path = None

    def __init__(self, *, roles, port=None, host=None, python=sys.executable):
        from pspm.dashboard.launch import is_loopback

        require()           # one line before anything starts
        port = DEFAULT_PORT if port is None else port
        host = "127.0.0.1" if host is None else host
        if not 0 <= port <= 65535:
            raise ConfigError(f"--foxglove-port: must be in 0..65535 (0: any free port), got {port}")
        # the dashboard's rule: a token anywhere but loopback
        self.token = None if is_loopback(host) else secrets.token_urlsafe(18)
        self.dir = tempfile.mkdtemp(prefix="pspm-foxglove-")          # mode 0700
        self.proc = self._log = None
        try:
            env = {k: v for k, v in os.environ.items() if k not in ("PSPM_KEY", TOKEN_ENV)}    # it holds no key
            if self.token is not None:
                env[TOKEN_ENV] = self.token
            # its stderr to a file, never a pipe: a pipe nobody reads would stall it once full
            log = os.path.join(self.dir, "bridge.log")
            self._log = open(log, "w")  # noqa: SIM115 -- closed in close()
            self.proc = subprocess.Popen([python, "-m", "pspm.interop.foxglove_live", "--dir", self.dir,
                                          "--roles", ",".join(roles), "--port", str(port), "--host", host],
                                         env=env, stdout=subprocess.DEVNULL, stderr=self._log, process_group=0)
            ready = os.path.join(self.dir, READY)
            end = time.monotonic() + START_TIMEOUT
            while not os.path.exists(ready):
                if self.proc.poll() is not None:
                    with open(log) as fh:
                        err = fh.read().strip().splitlines()
                    raise OSError(f"--foxglove: the bridge did not start: {err[-1] if err else self.proc.returncode}")
                if time.monotonic() > end:
                    raise OSError(f"--foxglove: the bridge did not start within {START_TIMEOUT:g} s")
                time.sleep(0.02)
            with open(ready) as fh:
                self.port = json.load(fh)["port"]
            shown = socket.gethostname() if host in ("0.0.0.0", "::") else host    # every address: this machine
            shown = f"[{shown}]" if ":" in shown else shown
            self.url = f"ws://{shown}:{self.port}" + (f"/?token={self.token}" if self.token else "")
        except BaseException:
            self.close()
            raise

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def notify(self, doc):
        pass

    def close(self):
        try:
            if self.proc is not None and self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        finally:
            if self._log is not None:
                self._log.close()
            shutil.rmtree(self.dir, ignore_errors=True)


def check(a):
    """``--foxglove`` options of ``pspm side``/``teleop``, checked (one line)."""
    if not getattr(a, "foxglove", False):
        for opt, name in (("--foxglove-port", "foxglove_port"), ("--foxglove-host", "foxglove_host")):
            if getattr(a, name, None) is not None:
                raise ConfigError(f"{opt}: only with --foxglove")
        return False
    host = getattr(a, "foxglove_host", None)
    if host is not None and (not host or len(host) > 253 or any(c.isspace() for c in host)):
        raise ConfigError(f"--foxglove-host: expected a host name or address, got {host!r}")
    if getattr(a, "dashboard", False):
        raise ConfigError("--foxglove: not with --dashboard (a side's link has one peer: the page or the bridge)")
    return True


def run_side(a, side_main):
    """``pspm side ... --foxglove``: the bridge in its own process, the side linked to it."""
    from pspm.scenarios import resolve

    if resolve(a.scenario, a.set, seed=a.seed)["operator"]["mode"] == "mouse":
        raise ConfigError("operator.mode: 'mouse' needs --dashboard (Foxglove has no pointer for the hand)")
    with FoxgloveLive(roles=(a.role,), port=a.foxglove_port, host=getattr(a, "foxglove_host", None)) as fl:
        print(f"foxglove: {fl.url} (open it in Foxglove: Open connection, Foxglove WebSocket)", flush=True)
        a.dashboard_link = fl.dir
        return side_main(a)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m pspm.interop.foxglove_live")
    p.add_argument("--dir", required=True)
    p.add_argument("--roles", required=True)
    p.add_argument("--port", type=int, default=DEFAULT_PORT)
    p.add_argument("--host", default="127.0.0.1")
    a = p.parse_args(argv)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    with contextlib.suppress(ProcessLookupError, PermissionError, OSError):
        os.nice(10)                     # below the servo loops, as the dashboard
    try:
        b = Bridge(a.dir, a.roles.split(","), port=a.port, host=a.host, token=os.environ.get(TOKEN_ENV) or None)
    except Exception as exc:  # noqa: BLE001 -- one line to the parent
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    try:
        tmp = os.path.join(a.dir, READY + ".tmp")
        with open(tmp, "w") as fh:
            json.dump({"port": b.port}, fh)
        os.replace(tmp, os.path.join(a.dir, READY))
        b.serve(stop=lambda: bool(stop))
    finally:
        b.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
