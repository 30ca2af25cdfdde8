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

Loopback only: the Foxglove WebSocket protocol has no access token to give a page bound
elsewhere (the dashboard's rule off loopback), so there is no host option; view it from
another machine through a tunnel (``ssh -L 8766:127.0.0.1:8766 HOST``).  Needs the ``foxglove``
extra (``pip install 'pspm[foxglove]'``), imported lazily.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

from pspm.extras import MissingExtra
from pspm.runtime.dashlink import DASH_SOCK
from pspm.scenarios.config import ConfigError

EXTRA_MESSAGE = "--foxglove needs the 'foxglove' extra: pip install 'pspm[foxglove]'"
DEFAULT_PORT = 8766               # the dashboard's is 8765
READY = "foxglove.json"           # the bridge writes its port here once it serves
START_TIMEOUT = 20.0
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


class Bridge:
    """The bridge's loop (in its own process): link socket in, Foxglove channels out.

    Parameters
    ----------
    directory : str
        The link directory; the bridge binds ``directory/dash.sock``.
    roles : sequence of str
        The sides it serves (and starts once all wait).
    port : int
        TCP port of the WebSocket server on 127.0.0.1 (0: any free one).
    """

    def __init__(self, directory, roles, *, port=DEFAULT_PORT):
        self._fg = require()
        self.dir, self.roles = str(directory), tuple(roles)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(os.path.join(self.dir, DASH_SOCK))
        self.sock.settimeout(0.1)
        self.server = self._fg.start_server(name="pspm", host="127.0.0.1", port=port)
        self.port = self.server.port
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
        with contextlib.suppress(Exception):
            self.server.stop()
        self.sock.close()


class FoxgloveLive:
    """The bridge's process and its link directory, for ``pspm side``/``teleop`` (a context
    manager: both always go).  Duck-types what ``pspm teleop`` uses of ``Dashboard``: ``dir``,
    ``relay_path`` (None: no live channel control), ``notify``, ``url``."""

    relay_path = None

    def __init__(self, *, roles, port=None, python=sys.executable):
        require()           # one line before anything starts
        port = DEFAULT_PORT if port is None else port
        if not 0 <= port <= 65535:
            raise ConfigError(f"--foxglove-port: must be in 0..65535 (0: any free port), got {port}")
        self.dir = tempfile.mkdtemp(prefix="pspm-foxglove-")          # mode 0700
        self.proc = self._log = None
        try:
            env = {k: v for k, v in os.environ.items() if k != "PSPM_KEY"}    # it holds no key
            # its stderr to a file, never a pipe: a pipe nobody reads would stall it once full
            log = os.path.join(self.dir, "bridge.log")
            self._log = open(log, "w")  # noqa: SIM115 -- closed in close()
            self.proc = subprocess.Popen([python, "-m", "pspm.interop.foxglove_live", "--dir", self.dir,
                                          "--roles", ",".join(roles), "--port", str(port)],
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
            self.url = f"ws://127.0.0.1:{self.port}"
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
        if getattr(a, "foxglove_port", None) is not None:
            raise ConfigError("--foxglove-port: only with --foxglove")
        return False
    if getattr(a, "dashboard", False):
        raise ConfigError("--foxglove: not with --dashboard (a side's link has one peer: the page or the bridge)")
    return True


def run_side(a, side_main):
    """``pspm side ... --foxglove``: the bridge in its own process, the side linked to it."""
    from pspm.scenarios import resolve

    if resolve(a.scenario, a.set, seed=a.seed)["operator"]["mode"] == "mouse":
        raise ConfigError("operator.mode: 'mouse' needs --dashboard (Foxglove has no pointer for the hand)")
    with FoxgloveLive(roles=(a.role,), port=a.foxglove_port) as fl:
        print(f"foxglove: {fl.url} (open it in Foxglove: Open connection, Foxglove WebSocket)", flush=True)
        a.dashboard_link = fl.dir
        return side_main(a)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m pspm.interop.foxglove_live")
    p.add_argument("--dir", required=True)
    p.add_argument("--roles", required=True)
    p.add_argument("--port", type=int, default=DEFAULT_PORT)
    a = p.parse_args(argv)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    with contextlib.suppress(ProcessLookupError, PermissionError, OSError):
        os.nice(10)                     # below the servo loops, as the dashboard
    try:
        b = Bridge(a.dir, a.roles.split(","), port=a.port)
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
