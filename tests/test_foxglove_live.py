"""``--foxglove``: the bridge republishes a side's snapshots over the Foxglove WebSocket protocol.

A real bridge process (``FoxgloveLive``, port 0) and a real side loop in this process, linked to
it (the slave of ``test_side_loop``'s fake network, on the host's clock for 1.5 s): a WebSocket
client speaking the protocol (``foxglove.sdk.v1``: serverInfo, advertise, subscribe, binary
message data) decodes what it receives, and each servo sample, energy and packet message must
equal the side's own logs exactly.  A client that never reads does not hold the bridge up.
Skips without foxglove-sdk (the ``foxglove`` extra) or websockets.
"""
import asyncio
import base64
import json
import os
import re
import socket
import struct
import threading
import time

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="the 'foxglove' extra")
websockets = pytest.importorskip("websockets")

from foxglove_rules import foxglove_reads  # noqa: E402
from test_side_loop import cfg_of, make_side  # noqa: E402

from pspm.interop.foxglove_live import Bridge, FoxgloveLive, check  # noqa: E402
from pspm.runtime.dashlink import SideLink  # noqa: E402
from pspm.scenarios import ConfigError  # noqa: E402

PROTOCOL = "foxglove.sdk.v1"


class HostClock:
    """test_side_loop's fake clock's interface on the host's monotonic clock."""

    clock, sleep = staticmethod(time.monotonic), staticmethod(time.sleep)

    @property
    def now(self):
        return time.monotonic()


async def _collect(port, until, out, ready):
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL], max_size=None) as ws:
        assert ws.subprotocol == PROTOCOL
        chans, subs, nsub = {}, {}, 0
        ready.set()
        while not until.is_set() or True:
            try:
                m = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                if until.is_set():
                    return
                continue
            if isinstance(m, str):
                d = json.loads(m)
                out.setdefault("_text", []).append(d)
                unknown = re.fullmatch(r"Unknown channel ID: (\d+)", d.get("message", ""))
                if d["op"] == "status" and unknown:
                    # the server can advertise a channel a moment before it takes subscriptions
                    # to it (seen with foxglove-sdk 0.30 on a loaded host): subscribe again
                    await asyncio.sleep(0.05)
                    cid = int(unknown.group(1))
                    nsub += 1
                    subs[nsub] = chans[cid]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": nsub, "channelId": cid}]}))
                if d["op"] == "advertise":
                    new = []
                    for c in d["channels"]:
                        chans[c["id"]] = c
                        nsub += 1
                        subs[nsub] = c
                        new.append({"id": nsub, "channelId": c["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            op, sub, log_time = struct.unpack_from("<BIQ", m)
            assert op == 1
            c = subs[sub]
            out.setdefault(c["topic"], []).append((log_time, json.loads(m[13:]), c))


def test_live_messages_equal_the_sides_logs():
    cfg = cfg_of("duration=5.0")
    with FoxgloveLive(roles=("slave",), port=0) as fl:
        assert fl.url == f"ws://127.0.0.1:{fl.port}" and fl.relay_path is None
        got, until, ready = {}, threading.Event(), threading.Event()
        th = threading.Thread(target=lambda: asyncio.run(_collect(fl.port, until, got, ready)))
        th.start()
        assert ready.wait(10)
        s, peer, net = make_side(cfg, 2, HostClock())
        s.link = SideLink(fl.dir, "slave")           # waits for the bridge's start
        now = time.monotonic()
        for q in range(100):                          # the peer's data: the session goes live, packets are sent
            net.deliver(now + 0.5 + 0.01 * q, peer.seal(now + 0.5 + 0.01 * q, (-0.05,), 0.0))
        with s:
            s.run(duration=1.5)
            s.link.finish(s)
        time.sleep(0.5)
        until.set()
        th.join(10)
        servo = s.servo.data()
        cols = s.servo.cols
        sent = s.packets.sent_rows()
    rows = {float(r[0]): r for r in servo}
    msgs = got["/slave/servo"]
    assert len(msgs) > 0.5 * len(servo) / 10             # most of the samples of every 10th tick
    fields = ["t", "x2", "f2", "y2", "ybar2", "E2"]
    for log_time, m, c in msgs:
        assert list(m) == fields and c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
        assert c["schemaName"] == "pspm.slave.servo"
        foxglove_reads(json.loads(c["schema"]))
        r = rows[m["t"]]                                   # a tick the side logged, exactly
        assert [m[f] for f in fields] == [float(r[cols.index(f)]) for f in fields]
        assert log_time == round(m["t"] * 1e9)
    ts = [m["t"] for _, m, _ in msgs]
    assert ts == sorted(ts) and len(set(np.round(np.diff(ts), 6))) <= 3     # 10 ms apart, gaps only if dropped
    for _, m, _ in got["/slave/energy"]:
        assert m["E"] == float(rows[m["t"]][cols.index("E2")])
    by_seq = {int(q["seq"]): q for q in sent if q["sent"]}
    pk = got.get("/slave/packets_sent", [])
    assert pk and all(m["session"] == f"{int(by_seq[m['seq']]['session']):016x}" and
                      m["t_send"] == float(by_seq[m["seq"]]["t_send"]) and m["dE"] == float(by_seq[m["seq"]]["dE"])
                      for _, m, _ in pk)
    for topic in ("/slave/energy", "/slave/state", "/slave/packets_sent"):
        schema = json.loads(got[topic][0][2]["schema"])
        foxglove_reads(schema)
        kinds = {"number": (int, float), "integer": (int,), "string": (str,), "boolean": (bool,)}
        for _, m, _ in got[topic]:
            assert all(v is None or isinstance(v, kinds[schema["properties"][k]["type"]]) for k, v in m.items())
    states = [m["state"] for _, m, _ in got["/slave/state"]]
    assert "running" in states and states[-1] == "done"


def _stalled_client(port):
    """A WebSocket client that subscribes to everything advertised so far and then never reads."""
    sk = socket.create_connection(("127.0.0.1", port))
    sk.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    sk.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {PROTOCOL}\r\n\r\n"
                ).encode())
    buf = b""
    while b"\r\n\r\n" not in buf:
        buf += sk.recv(4096)
    assert b" 101 " in buf.split(b"\r\n", 1)[0]
    payload = json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": i} for i in range(1, 5)]})
    mask = os.urandom(4)
    data = bytes(b ^ mask[i % 4] for i, b in enumerate(payload.encode()))
    sk.sendall(bytes([0x81, 0x80 | 126]) + struct.pack(">H", len(data)) + mask + data)
    return sk


def test_a_client_that_never_reads_does_not_hold_the_bridge(tmp_path):
    d = tmp_path / "link"
    d.mkdir(mode=0o700)
    b = Bridge(str(d), ("master",), port=0)
    th = None
    try:
        stop = threading.Event()
        th = threading.Thread(target=b.serve, kwargs={"stop": stop.is_set})
        th.start()
        tx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        tx.bind(str(d / "master.sock"))
        tx.connect(str(d / "dash.sock"))
        tx.setblocking(False)
        rows = [[0.01 * i, -0.05, 0.1, -0.05, -0.05, 0.015] for i in range(10)]

        def snap(k):
            return json.dumps({"v": 1, "role": "master", "side": 1, "state": "running", "t": 0.2 * k, "rows": rows,
                               "K": [100.0], "E": 0.015, "Ebar": 0.03, "ke": 0.0, "W": 0.0, "spring": 0.0,
                               "energy_sent": 0.0, "energy_credited": 0.0, "energy_discarded": 0.0, "misses": 0,
                               "sent": k, "session": True, "pk_sent": []}).encode()
        tx.send(snap(0))
        deadline = time.monotonic() + 5
        while b.messages < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        sk = _stalled_client(b.port)                      # subscribed to the channels, never reads
        n, dropped = 2000, 0
        for k in range(1, n + 1):
            try:
                tx.send(snap(k))
            except BlockingIOError:
                dropped += 1                              # the side's rule: dropped, never waited for
            time.sleep(0.001)                             # ~1000 snapshots a second: 20 times a side's rate
        deadline = time.monotonic() + 20
        while b.snapshots < n + 1 - dropped and time.monotonic() < deadline:
            time.sleep(0.01)
        assert b.snapshots == n + 1 - dropped             # the bridge took every snapshot that was sent
        assert b.messages >= 12 * b.snapshots             # and published it (10 rows, energy, state each)
        assert dropped <= n // 20                         # (a busy host may drop a few: the queue holds 10)
        sk.close()
        stop.set()
    finally:
        if th is not None:
            th.join(5)
        b.close()


def test_options_checked():
    class A:
        foxglove, foxglove_port, dashboard = False, 9000, False
    with pytest.raises(ConfigError, match="^--foxglove-port: only with --foxglove"):
        check(A())
    A.foxglove, A.dashboard = True, True
    with pytest.raises(ConfigError, match="^--foxglove: not with --dashboard"):
        check(A())
    with pytest.raises(ConfigError, match="^--foxglove-port: must be in 0..65535"):
        FoxgloveLive(roles=("master",), port=70000)


def test_a_busy_port_is_one_line(tmp_path):
    with FoxgloveLive(roles=("master",), port=0) as a:
        with pytest.raises(OSError, match=r"^--foxglove: the bridge did not start: .*"):
            FoxgloveLive(roles=("master",), port=a.port)


# -- issue 26 (left by 23): off loopback, the dashboard's token rule ------------------------------
def test_off_loopback_the_bridge_wants_the_token(tmp_path):
    """``--foxglove-host 0.0.0.0``: the URL carries a token; a WebSocket without it, or with a
    wrong one, gets 403 before a byte reaches the SDK's server; with it, the Foxglove protocol's
    serverInfo arrives.  On loopback (the default) no token."""
    with FoxgloveLive(roles=("master",), port=0) as fl:
        assert fl.token is None and "token" not in fl.url and fl.url.startswith("ws://127.0.0.1:")
    with FoxgloveLive(roles=("master",), port=0, host="0.0.0.0") as fl:
        assert fl.token and fl.url.endswith(f"/?token={fl.token}")

        async def connect(query):
            async with websockets.connect(f"ws://127.0.0.1:{fl.port}/{query}", subprotocols=[PROTOCOL],
                                          open_timeout=20) as ws:
                return json.loads(await asyncio.wait_for(ws.recv(), 20))

        for query in ("", "?token=", f"?token={fl.token}x", f"?x=1&token={fl.token[:-1]}"):
            with pytest.raises(websockets.exceptions.InvalidStatus) as e:
                asyncio.run(connect(query))
            assert e.value.response.status_code == 403, query
        assert asyncio.run(connect(f"?token={fl.token}"))["op"] == "serverInfo"


def test_the_gate_refuses_heads_it_cannot_read():
    """Raw TCP at the gate: garbage, a head without its end, or no token: 403 and closed; the
    backend never sees a byte of them."""
    from pspm.interop.foxglove_live import TokenGate

    seen = []
    backend = socket.socket()
    backend.bind(("127.0.0.1", 0))
    backend.listen(8)
    backend.settimeout(0.2)
    gate = TokenGate("127.0.0.1", 0, backend.getsockname()[1], "s3cret").start()
    try:
        for raw in (b"\x00\x01garbage\r\n\r\n", b"GET / HTTP/1.1\r\nHost: x\r\n\r\n",
                    b"GET /?token=wrong HTTP/1.1\r\n\r\n", b"GET /?token=s3cret\r\n\r\n"):
            with socket.create_connection(("127.0.0.1", gate.port), timeout=10) as c:
                c.sendall(raw)
                got = b""
                while True:
                    chunk = c.recv(4096)
                    if not chunk:
                        break
                    got += chunk
            assert got.startswith(b"HTTP/1.1 403 Forbidden"), (raw, got)
        with pytest.raises(TimeoutError):
            seen.append(backend.accept())
        with socket.create_connection(("127.0.0.1", gate.port), timeout=10) as c:
            c.sendall(b"GET /ws?a=1&token=s3cret HTTP/1.1\r\nHost: x\r\n\r\nrest")
            conn, _ = backend.accept()
            conn.settimeout(10)
            data = b""
            while not data.endswith(b"rest"):
                data += conn.recv(4096)
            assert data.startswith(b"GET /ws?a=1 HTTP/1.1\r\n") and b"s3cret" not in data
            conn.close()
        assert (gate.accepted, gate.refused) == (1, 4)
    finally:
        gate.close()
        backend.close()
