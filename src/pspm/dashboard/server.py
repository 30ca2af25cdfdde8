"""The dashboard's server process: ``python -m pspm.dashboard.server`` (started by ``launch``).

An ASGI app (starlette) served by uvicorn on the TCP socket the parent bound (``--fd``):

- ``GET /``: the page (``static/index.html``), ``GET /static/NAME``: its files (a fixed list);
- ``WS /ws``: a ``hello`` (the scenario: roles, dof, gains, ceilings, the workspace, the
  operator's mode), the last 10 s of samples, then a ``frame`` ``FRAME_HZ`` times a second; the
  page sends commands (``dashlink.parse_command``: start, stop, pspm, hand; and ``relay``).

Every request is checked before anything else: bound to loopback, the ``Host`` header must
name a loopback address (a DNS-rebinding page cannot reach the server); elsewhere, the
``token`` query parameter must match (403 otherwise).  A WebSocket whose ``Origin`` is not the
page's own is refused (403): no other web site can drive the robot.  A WebSocket message is
untrusted input: at most ``MESSAGE_MAX`` bytes (uvicorn closes a larger one), at most
``RATE`` a second (a token bucket), and checked field by field; what is refused is counted by
reason (``refused`` in every frame) and answered with one line; nothing reaches a side
unchecked, and each side checks it again.  A page that cannot keep up loses frames (a queue of
``QUEUE`` frames per page), never slows the server.

The sides' snapshots come in on ``DIR/dash.sock`` (only from the sides' and the relay's
sockets in the private directory); the page's commands go out to ``DIR/<role>.sock`` and
``DIR/relay.sock`` without ever waiting.
"""
import argparse
import asyncio
import contextlib
import hmac
import importlib.util
import json
import math
import os
import signal
import socket
import sys
import time
from importlib import resources

from pspm.dashboard.aggregate import Aggregator
from pspm.dashboard.launch import CTL_SOCK, RELAY_SOCK
from pspm.runtime.dashlink import DASH_SOCK, REFUSALS, CommandError, parse_command
from pspm.runtime.mouse import pointer_axes, workspace
from pspm.sim.run import axes

#: frames per second sent to each page
FRAME_HZ = 30
#: panels (percentiles, histograms) recomputed every this many frames
PANEL_EVERY = 10
#: largest WebSocket message taken [bytes]
MESSAGE_MAX = 4096
#: commands per second a page may send (burst ``BURST``)
RATE, BURST = 240.0, 60
#: the server's niceness (the servo loops keep the default 0)
NICE = 10
#: frames queued per page before the oldest is dropped
QUEUE = 4
#: the page's files and their types
STATIC = {"uPlot.iife.min.js": "text/javascript", "uPlot.min.css": "text/css", "dashboard.js": "text/javascript",
          "dashboard.css": "text/css", "LICENSE-uPlot.txt": "text/plain"}
REFUSED = (*REFUSALS, "rate", "relay")


def _finite(o):
    """``o`` with every non-finite float as None (JSON has no NaN)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def dumps(o):
    try:
        return json.dumps(o, separators=(",", ":"), allow_nan=False)
    except ValueError:
        return json.dumps(_finite(o), separators=(",", ":"))


class _Client:
    def __init__(self, ws):
        self.ws = ws
        self.queue = asyncio.Queue(QUEUE)
        self.dropped = 0
        self.tokens, self.t = float(BURST), time.monotonic()

    def offer(self, text):
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(text)

    def allow(self):
        now = time.monotonic()
        self.tokens = min(BURST, self.tokens + (now - self.t) * RATE)
        self.t = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class Hub:
    """The sides' snapshots in, frames out to every page, the pages' commands out to the sides.

    Parameters
    ----------
    cfg : dict
        Resolved scenario config.
    roles : sequence of str
        The sides shown.
    directory : str
        The private link directory.
    relay : str or None
        The relay's control socket (``pspm teleop``), None without a relay.
    """

    def __init__(self, cfg, roles, directory, relay=None):
        self.cfg, self.roles, self.dir = cfg, tuple(roles), directory
        self.agg = Aggregator(cfg, roles)
        self.paths = {r: os.path.join(directory, f"{r}.sock") for r in self.roles}
        self.relay = relay
        self.ctl = os.path.join(directory, CTL_SOCK)
        path = os.path.join(directory, DASH_SOCK)
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.setblocking(False)
        self.clients = set()
        self.refused = dict.fromkeys(REFUSED, 0)
        self.accepted = 0
        self.forward_errors = 0
        self.last_error = None
        self.finished = None
        self.n_frames = 0
        self.mouse = cfg["operator"]["mode"] == "mouse"
        lo, hi = workspace(cfg)
        n = cfg["dof"]
        self.hello = {"type": "hello", "scenario": cfg["name"], "roles": list(self.roles), "dof": n,
                      "pointer_axes": pointer_axes(n), "mouse": self.mouse, "workspace": [lo.tolist(), hi.tolist()],
                      "K1": axes(cfg["master"]["K"], n).tolist(), "K2": axes(cfg["slave"]["K"], n).tolist(),
                      "Ebar1": cfg["master"]["Ebar"], "Ebar2": cfg["slave"]["Ebar"],
                      "wall": {s: cfg[s]["wall"] for s in ("master", "slave")},
                      "relay": relay is not None, "duration": cfg["duration"],
                      "channel": {"delay_min": cfg["network"]["delay"]["min"],
                                  "delay_max": cfg["network"]["delay"]["max"],
                                  "loss": cfg["network"]["loss"], "duplicate": cfg["network"]["duplicate"]},
                      "frame_hz": FRAME_HZ}

    # -- the sides ----------------------------------------------------------------------
    def on_readable(self):
        for _ in range(512):
            try:
                data, addr = self.sock.recvfrom(1 << 16)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            try:
                doc = json.loads(data)
            except (ValueError, UnicodeDecodeError):
                continue
            if not isinstance(doc, dict):
                continue
            if addr in self.paths.values():
                self.agg.update(doc)
            elif self.relay is not None and addr == self.relay:
                if doc.get("ok"):
                    ch = doc["channel"]
                    self.agg.max_delay = float(ch["delay"]["max"])
                    self.agg.relay = ch
                self.broadcast(dumps({"type": "relay", **doc}))
            elif addr == self.ctl:
                self.finished = doc
                self.broadcast(dumps({"type": "finished", **doc}))

    def send_side(self, role, cmd):
        try:
            self.sock.sendto(json.dumps(cmd).encode(), self.paths[role])
        except OSError:
            self.forward_errors += 1           # that side is not up (yet), or its queue is full

    # -- the pages ----------------------------------------------------------------------
    def broadcast(self, text):
        for c in list(self.clients):
            c.offer(text)

    def stats(self):
        return {"accepted": self.accepted, "refused": dict(self.refused), "last_error": self.last_error,
                "forward_errors": self.forward_errors, "pages": len(self.clients),
                "dropped_frames": sum(c.dropped for c in self.clients)}

    def frame(self):
        f = self.agg.frame(panels=self.n_frames % PANEL_EVERY == 0)
        f["server"] = self.stats()
        self.n_frames += 1
        return f

    async def broadcaster(self):
        while True:
            await asyncio.sleep(1.0 / FRAME_HZ)
            try:
                text = dumps(self.frame())
            except Exception as exc:  # noqa: BLE001 - one bad snapshot must not end the stream
                self.last_error = f"frame: {type(exc).__name__}: {exc}"[:200]
                continue
            self.broadcast(text)

    def _refuse(self, reason, message):
        self.refused[reason] += 1
        self.last_error = message
        return {"type": "error", "reason": reason, "message": message}

    def command(self, client, text):
        """One message of a page: checked, counted, forwarded; returns the reply (or None)."""
        if not client.allow():
            return self._refuse("rate", f"commands: at most {RATE:g} per second")
        try:
            c = parse_command(text, dof=self.cfg["dof"], mouse=self.mouse, extra=("relay",))
        except CommandError as exc:
            return self._refuse(exc.reason, str(exc))
        if c["cmd"] == "relay":
            if self.relay is None:
                return self._refuse("relay", "relay: no relay to control (only pspm teleop has one)")
            from pspm.runtime.relay import check_channel

            cur = self.agg.relay or {"delay": {"kind": "uniform", "min": self.hello["channel"]["delay_min"],
                                               "max": self.hello["channel"]["delay_max"]},
                                     "loss": self.hello["channel"]["loss"],
                                     "duplicate": self.hello["channel"]["duplicate"]}
            try:
                check_channel(c, cur)                    # the relay checks it again
            except ValueError as exc:
                return self._refuse("relay", str(exc))
            try:
                self.sock.sendto(json.dumps(c).encode(), self.relay)
            except OSError:
                self.forward_errors += 1
                return self._refuse("relay", "relay: its control socket is not up")
            self.accepted += 1
            return None
        self.accepted += 1
        targets = ("master",) if c["cmd"] == "hand" else self.roles
        if c["cmd"] == "start" and "slave" in targets:
            targets = ("slave", *[r for r in targets if r != "slave"])     # the slave first, like teleop
        for r in targets:
            if r in self.paths:
                self.send_side(r, c)
        return None


def build_app(hub, *, token=None, port=None, loopback=True, static_dir=None):
    """The starlette app of the page and its WebSocket (see the module docstring)."""
    from starlette.applications import Starlette
    from starlette.responses import HTMLResponse, PlainTextResponse, Response
    from starlette.routing import Route, WebSocketRoute
    from starlette.websockets import WebSocketDisconnect

    static = resources.files("pspm.dashboard") / "static" if static_dir is None else static_dir
    hosts = {f"{h}:{port}" for h in ("127.0.0.1", "localhost", "[::1]")}

    def allowed(conn):
        if loopback and conn.headers.get("host", "") not in hosts:
            return False
        if token is not None:
            got = conn.query_params.get("token", "")
            if not hmac.compare_digest(got.encode(), token.encode()):
                return False
        return True

    qs = f"?token={token}" if token else ""

    async def index(request):
        if not allowed(request):
            return PlainTextResponse("403: forbidden (the URL's token is missing or wrong)\n", status_code=403)
        html = (static / "index.html").read_text().replace("__QS__", qs)
        return HTMLResponse(html, headers={"Cache-Control": "no-store"})

    async def static_file(request):
        if not allowed(request):
            return PlainTextResponse("403: forbidden\n", status_code=403)
        name = request.path_params["name"]
        if name not in STATIC:
            return PlainTextResponse("404: not found\n", status_code=404)
        return Response((static / name).read_bytes(), media_type=STATIC[name])

    async def ws_endpoint(websocket):
        origin = websocket.headers.get("origin")
        if not allowed(websocket) or (origin is not None and origin != f"http://{websocket.headers.get('host')}"):
            await websocket.close(code=1008)          # before accept: the handshake gets 403
            return
        await websocket.accept()
        client = _Client(websocket)
        hub.clients.add(client)

        async def sender():
            while True:
                await websocket.send_text(await client.queue.get())

        await websocket.send_text(dumps(hub.hello))
        await websocket.send_text(dumps(hub.agg.snapshot_history()))
        if hub.finished is not None:
            await websocket.send_text(dumps({"type": "finished", **hub.finished}))
        task = asyncio.create_task(sender())
        try:
            while True:
                msg = await websocket.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                text = msg.get("text")
                if text is None:
                    text = msg.get("bytes") or b""
                reply = hub.command(client, text)
                if reply is not None:
                    client.offer(dumps(reply))
        except WebSocketDisconnect:
            pass
        finally:
            hub.clients.discard(client)
            task.cancel()

    async def orphan_watch():
        # the command that started this process ends it; if that command died (SIGKILL), go too
        ppid = os.getppid()
        while True:
            await asyncio.sleep(1.0)
            if os.getppid() != ppid:
                os.kill(os.getpid(), signal.SIGTERM)
                return

    @contextlib.asynccontextmanager
    async def lifespan(app):
        loop = asyncio.get_running_loop()
        loop.add_reader(hub.sock.fileno(), hub.on_readable)
        tasks = [asyncio.create_task(hub.broadcaster()), asyncio.create_task(orphan_watch())]
        try:
            yield
        finally:
            for t in tasks:
                t.cancel()
            loop.remove_reader(hub.sock.fileno())

    return Starlette(routes=[Route("/", index), Route("/static/{name}", static_file),
                             WebSocketRoute("/ws", ws_endpoint)], lifespan=lifespan)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m pspm.dashboard.server")
    p.add_argument("--fd", type=int, required=True, help="the listening TCP socket (inherited)")
    p.add_argument("--dir", required=True, help="the private link directory")
    p.add_argument("--roles", required=True)
    p.add_argument("--scenario", required=True)
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--relay", default=None)
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--loopback", action="store_true")
    a = p.parse_args(argv)
    try:
        # below the servo loops: where the CPU is short, the page's frames wait, not the loops
        os.nice(NICE)
    except OSError:
        pass
    import uvicorn

    from pspm.scenarios import resolve

    cfg = resolve(a.scenario, a.set, seed=a.seed)
    roles = [r for r in a.roles.split(",") if r in ("master", "slave")]
    relay = a.relay if a.relay else None
    if relay is not None and os.path.dirname(relay) != a.dir:
        relay = os.path.join(a.dir, RELAY_SOCK)
    hub = Hub(cfg, roles, a.dir, relay)
    token = os.environ.get("PSPM_DASHBOARD_TOKEN") or None
    app = build_app(hub, token=token, port=a.port, loopback=a.loopback)
    sock = socket.socket(fileno=a.fd)
    # the sans-I/O websockets protocol where this uvicorn has it (the older one warns that it is deprecated)
    sansio = importlib.util.find_spec("uvicorn.protocols.websockets.websockets_sansio_impl") is not None
    config = uvicorn.Config(app, log_level="warning", ws="websockets-sansio" if sansio else "websockets",
                            ws_max_size=MESSAGE_MAX,
                            timeout_graceful_shutdown=1, lifespan="on")
    uvicorn.Server(config).run(sockets=[sock])
    return 0


if __name__ == "__main__":
    sys.exit(main())
