"""The live dashboard without a browser: its protocol, its isolation from the servo loop, its
access control, the relay's live control socket and the command line's one-line errors.

- the commands' checks (``dashlink.parse_command``) and the relay's (``check_channel``);
- the mouse operator's mapping (``mouse.workspace``, ``MouseHand``);
- the aggregator's energy in flight, lost packets and passivity margin from synthetic snapshots;
- a side's loop in-process on a virtual clock with its link: PSPM switched off and on by
  datagrams (``enabled1`` in servo.csv, the reservoir frozen meanwhile), a flood of garbage
  commands refused and counted while every tick runs, a stop; a dashboard absent or never
  reading costs only dropped snapshots;
- ``pspm side --dashboard`` as a process: bound elsewhere than loopback, every request needs the
  token (403 without it); on loopback a foreign Host or Origin is refused; the scripted
  operator's reference streams to the page;
- the relay's control socket changes the channel live and answers bad commands with one line.

The browser test is test_dashboard_browser.py.  No wall-clock time is asserted.
"""
import asyncio
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import read_csv, run_cli
from virtual_time import VirtualTime

from pspm.dashboard.aggregate import Aggregator
from pspm.runtime.dashlink import DASH_SOCK, PUBLISH_EVERY, SAMPLE_EVERY, CommandError, SideLink, parse_command
from pspm.runtime.mouse import MouseHand, pointer_axes, workspace
from pspm.runtime.relay import Relay, check_channel
from pspm.runtime.side import Side
from pspm.runtime.teleop import free_ports
from pspm.scenarios import resolve

HOST = "127.0.0.1"
HANG = 60.0           # [s] guard against a hang only


# -- the protocol ---------------------------------------------------------------------------
@pytest.mark.parametrize("msg, reason", [
    (b"\xff\xfe not json", "garbage"), ("[1, 2]", "garbage"), ('{"nocmd": 1}', "garbage"), ('{"cmd": 7}', "garbage"),
    ("x" * 600, "too_large"), ('{"cmd": "launch"}', "unknown_command"), ('{"cmd": "start", "now": 1}', "bad_value"),
    ('{"cmd": "pspm", "enabled": 1}', "bad_value"), ('{"cmd": "pspm"}', "bad_value"),
    ('{"cmd": "hand", "u": [0.5]}', "bad_value"), ('{"cmd": "hand", "u": ["a"], "grasp": true}', "bad_value"),
    ('{"cmd": "hand", "u": [0.5, 0.5], "grasp": true}', "bad_value"),
    ('{"cmd": "hand", "u": [1.5], "grasp": true}', "out_of_range"),
    ('{"cmd": "hand", "u": [-0.1], "grasp": false}', "out_of_range"),
    ('{"cmd": "hand", "u": [NaN], "grasp": false}', "out_of_range"),
    ('{"cmd": "hand", "u": [Infinity], "grasp": false}', "out_of_range"),
])
def test_bad_commands_refused_with_a_reason_and_one_line(msg, reason):
    with pytest.raises(CommandError) as e:
        parse_command(msg, dof=1, mouse=True)
    assert e.value.reason == reason
    assert "\n" not in str(e.value) and len(str(e.value)) < 200


def test_good_commands_and_the_scripted_operator():
    assert parse_command('{"cmd": "start"}', dof=1, mouse=False) == {"cmd": "start"}
    assert parse_command(b'{"cmd": "pspm", "enabled": false}', dof=3, mouse=False) == {"cmd": "pspm",
                                                                                     "enabled": False}
    assert parse_command({"cmd": "hand", "u": [0, 1], "grasp": True}, dof=2, mouse=True)["u"] == [0.0, 1.0]
    with pytest.raises(CommandError) as e:          # the scripted operator takes no pointer
        parse_command('{"cmd": "hand", "u": [0.5], "grasp": true}', dof=1, mouse=False)
    assert e.value.reason == "not_mouse"
    assert parse_command('{"cmd": "relay", "loss": 0.2}', dof=1, mouse=False, extra=("relay",))["loss"] == 0.2


@pytest.mark.parametrize("cmd, needle", [
    ({"loss": 1.5}, "relay.loss: must be in [0, 1]"), ({"duplicate": -0.1}, "relay.duplicate: must be in [0, 1]"),
    ({"delay_min": 0.5, "delay_max": 0.2}, "relay.delay_max: must be >= delay_min"),
    ({"delay_max": 11}, "relay.delay_max: must be in [0, 10] s"), ({"loss": "x"}, "relay.loss: expected a finite"),
    ({"loss": True}, "relay.loss: expected a finite"), ({"jitter": 1}, "unknown field 'jitter'"),
    ({}, "give at least one of"),
])
def test_relay_channel_changes_checked(cmd, needle):
    cur = {"delay": {"kind": "uniform", "min": 0.1, "max": 0.3}, "loss": 0.0, "duplicate": 0.0}
    with pytest.raises(ValueError, match=re.escape(needle)):
        check_channel(cmd, cur)


def test_relay_control_socket_changes_the_channel_live(tmp_path):
    cfg = resolve("teleop-demo", ["network.loss=0.0", "network.duplicate=0.0",
                                  'network.delay={kind="constant", min=0.0, max=0.0}'])
    d = tempfile.mkdtemp(prefix="pspm-t-")
    ctl, me = os.path.join(d, "relay.sock"), os.path.join(d, "me.sock")
    a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind((HOST, 0))
    b.bind((HOST, 0))
    asker = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    asker.bind(me)
    asker.settimeout(HANG)
    with Relay(cfg=cfg, listen_master=(HOST, 0), listen_slave=(HOST, 0), master_addr=a.getsockname(),
               slave_addr=b.getsockname(), control=ctl) as r:
        th = threading.Thread(target=r.run, daemon=True)
        th.start()

        def ask(doc):
            asker.sendto(doc if isinstance(doc, bytes) else json.dumps(doc).encode(), ctl)
            return json.loads(asker.recv(4096))

        def burst(n):
            before = r.stats()["1->2"]["received"]
            for i in range(n):
                a.sendto(b"x%d" % i, r.listen_master_addr)
            t_end = time.monotonic() + HANG
            while r.stats()["1->2"]["received"] < before + n and time.monotonic() < t_end:
                time.sleep(0.01)
        burst(50)
        assert r.stats()["1->2"]["lost"] == 0
        rep = ask({"cmd": "relay", "loss": 1.0})
        assert rep["ok"] and rep["channel"]["loss"] == 1.0
        burst(50)
        assert r.stats()["1->2"]["lost"] == 50           # the change took effect at once
        for bad in (b"garbage", {"cmd": "relay", "loss": 2}, {"cmd": "other"}, [1, 2], b"{" * 2000):
            rep = ask(bad)
            assert rep["ok"] is False and "\n" not in rep["error"], rep
        rep = ask({"delay_min": 0.05, "delay_max": 0.1, "loss": 0.0})
        assert rep["ok"] and rep["channel"]["delay"] == {"kind": "uniform", "min": 0.05, "max": 0.1}
        assert r.control_stats["applied"] == 2 and r.control_stats["refused"] == 5
        assert len(r.channel_changes) == 2
        r.stop()
        th.join(HANG)
    for s in (a, b, asker):
        s.close()
    assert not os.path.exists(ctl)


# -- the mouse operator --------------------------------------------------------------------
def test_mouse_hand_maps_the_pointer_to_the_workspace():
    cfg = resolve("teleop-demo", ["operator.mode=mouse"])
    lo, hi = workspace(cfg)
    # x0 = -50 mm, the wall at 0, the script's target 30 mm: a span of 80 mm, 25 % more each side
    assert np.allclose(lo, [-0.07]) and np.allclose(hi, [0.05])
    h = MouseHand(cfg)
    assert np.allclose(h.ref, [-0.05]) and not h.grasp
    h.set([0.5], True)
    assert np.allclose(h.target, [-0.01]) and h.grasp
    xh, vh, xs, vs = np.zeros(1), np.zeros(1), np.zeros((10, 1)), np.zeros((10, 1))
    for _ in range(300):                     # 0.3 s at 1 kHz: ten time constants
        assert h.over_tick(xh, vh, xs, vs)
        assert np.all(np.diff(xs[:, 0]) >= 0) and xs[0, 0] >= xh[0]      # a straight line through the tick
    assert abs(xh[0] + 0.01) < 1e-5 and abs(vh[0]) < 1e-3
    h.set([0.5], False)
    assert not h.over_tick(xh, vh, xs, vs)
    cfg2 = resolve("contact-3dof", ["operator.mode=mouse"])
    assert pointer_axes(cfg2["dof"]) == 2
    h2 = MouseHand(cfg2)
    h2.set([0.0, 1.0], True)
    lo2, hi2 = workspace(cfg2)
    assert np.isclose(h2.target[0], lo2[0]) and np.isclose(h2.target[1], hi2[1])


# -- the aggregator --------------------------------------------------------------------------
def _snap(role, t, *, E=0.01, ke=0.0, spring=0.0, W=0.0, sent=(), recv=(), rows=None, **kw):
    return {"v": 1, "role": role, "state": "running", "t": t, "enabled": True, "E": E, "Ebar": 0.03, "ke": ke,
            "spring": spring, "W": W, "energy_sent": 0.0, "energy_credited": 0.0, "energy_discarded": 0.0,
            "decode": {"ok": len(recv)}, "receiver": {"accepted": len(recv)}, "sent": len(sent), "misses": 0,
            "pk_sent": [list(p) for p in sent], "pk_recv": [list(p) for p in recv],
            "rows": rows if rows is not None else [[t, 0.0, 0.0, 0.0, 0.0, E]], "periods": [0.001], "delays": [], **kw}


def test_aggregator_energy_in_flight_lost_and_margin():
    cfg = resolve("teleop-demo")                        # delay.max 0.25 s
    ag = Aggregator(cfg, ("master", "slave"))
    ag.update(_snap("master", 100.0, E=0.02))
    ag.update(_snap("slave", 100.0, E=0.01))
    # the master sends 3 packets of 1 mJ (its reservoir gives 3 mJ); the slave gets packet 1 only
    ag.update(_snap("master", 100.02, E=0.017, sent=[(7, 1, 100.01, 1e-3), (7, 2, 100.01, 1e-3),
                                                     (7, 3, 100.015, 1e-3)]))
    ag.update(_snap("slave", 100.02, E=0.011, recv=[(7, 1)]))
    ag.frame()
    p = ag.panels()
    assert np.isclose(p["inflight"], 2e-3)
    assert np.isclose(p["margin"], 0.0, atol=1e-12)      # what left the master is in flight or with the slave
    # a receipt the sender's snapshot has not told yet is matched when it does
    ag.update(_snap("slave", 100.03, E=0.012, recv=[(7, 4)]))
    ag.update(_snap("master", 100.04, E=0.016, sent=[(7, 4, 100.02, 1e-3)]))
    ag.frame()
    assert np.isclose(ag.panels()["inflight"], 2e-3)
    # 0.25 + 0.3 s later packets 2 and 3 are lost: their energy has left (the margin grows by it)
    ag.update(_snap("master", 100.7, E=0.016))
    ag.update(_snap("slave", 100.7, E=0.012))
    f = ag.frame()
    assert ag.flight["master"].lost == 2 and np.isclose(f["panels"]["inflight"], 0.0)
    assert np.isclose(f["panels"]["margin"], 2e-3) and np.isclose(f["panels"]["margin_min"], 0.0, atol=1e-12)
    assert f["panels"]["network"]["1->2"]["lost"] == 2


def test_aggregator_frames_on_a_common_grid():
    cfg = resolve("teleop-demo")
    ag = Aggregator(cfg, ("master", "slave"))
    for k in range(50):
        t = 10.0 + 0.01 * k
        ag.update(_snap("master", t, rows=[[t + 0.0003, 0.001 * k, 0.1, 0.0, 0.0, 0.02]]))
        ag.update(_snap("slave", t, rows=[[t + 0.0061, -0.001 * k, -0.1, 0.0, 0.0, 0.01]]))
    f = ag.frame()
    n = len(f["t"])
    assert n > 30 and f["t"] == sorted(f["t"]) and np.allclose(np.diff(f["t"]), 0.01)
    assert all(v is not None for v in f["series"]["x1"]) and np.all(np.diff(f["series"]["x1"]) > 0)
    assert sum(v is not None for v in f["series"]["x2"]) >= n - 1
    assert ag.frame()["t"] == []                      # each bin once
    assert len(ag.snapshot_history()["t"]) == n


# -- the side's loop with its link, in-process on a virtual clock -----------------------------
class _Dash:
    """A fake dashboard: the socket DIR/dash.sock, reading snapshots, sending commands."""

    def __init__(self, d, read=True):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(os.path.join(d, DASH_SOCK))
        self.sock.setblocking(False)
        self.d, self.read, self.snaps = d, read, []

    def drain(self):
        while self.read:
            try:
                self.snaps.append(json.loads(self.sock.recv(1 << 16)))
            except BlockingIOError:
                return

    def send(self, role, data):
        try:
            self.sock.sendto(data if isinstance(data, bytes) else json.dumps(data).encode(),
                             os.path.join(self.d, f"{role}.sock"))
            return True
        except BlockingIOError:                     # the side's queue is full: the side reads at its pace
            return False


class _ScriptedLink(SideLink):
    """The side's real link; at given ticks the fake dashboard sends it datagrams."""

    def __init__(self, d, role, dash, script, **kw):
        super().__init__(d, role, **kw)
        self.dash, self.script, self.flood_sent = dash, script, 0

    def tick(self, side, row, it):
        for data in self.script.get(it, ()):
            if data == "flood":
                self.flood_sent += sum(self.dash.send(self.role, b"\x00garbage%d" % i) for i in range(200))
            else:
                self.dash.send(self.role, data)
        if it % PUBLISH_EVERY == 0:
            self.dash.drain()
        super().tick(side, row, it)


def _run_master(out, link_factory, sets=(), peer=False):
    """The master's loop with its link on a virtual clock (and, with ``peer``, the slave in a
    thread on the same clock, real loopback UDP between them); writes out/master (out/slave)."""
    cfg = resolve("teleop-demo", ["duration=1.5", "operator.mode=mouse", "network.loss=0", "network.duplicate=0",
                                  *sets])
    vt = VirtualTime()
    names = ("slave", "master") if peer else ("master",)
    parts = {n: vt.participant(n) for n in names}
    p1, p2 = free_ports(2)
    key = os.urandom(32)
    res = {}

    def go(side, name, bind, to):
        part = parts[name]
        try:
            link = link_factory(cfg) if side == 1 else None
            with Side(cfg, side, bind=(HOST, bind), peer=(HOST, to), key=key, clock=part.clock, sleep=part.sleep,
                      link=link) as s:
                m = s.run()
                s.write(Path(out) / name, m, aborted=s.stop_reason)
                res[name] = (s, m)
        except BaseException as exc:  # noqa: BLE001 - surfaced below, not lost in a thread
            res[name] = exc
        finally:
            part.done()

    threads = [threading.Thread(target=go, args=(1, "master", p1, p2), daemon=True)]
    if peer:
        threads.insert(0, threading.Thread(target=go, args=(2, "slave", p2, p1), daemon=True))
    for th in threads:
        th.start()
    for th in threads:
        th.join(HANG)
        assert not th.is_alive(), "a loop hung"
    for name, r in res.items():
        if isinstance(r, BaseException):
            raise AssertionError(f"{name} failed: {r!r}") from r
    return cfg, res["master"][0], res["master"][1]


def test_side_link_switches_pspm_takes_the_pointer_and_refuses_a_flood(tmp_path):
    d = tempfile.mkdtemp(prefix="pspm-t-")
    dash = _Dash(d)
    script = {300: [{"cmd": "pspm", "enabled": False}], 302: ["flood"],
              400: [{"cmd": "hand", "u": [0.5], "grasp": True}], 500: [b'{"cmd": "hand", "u": [9], "grasp": true}'],
              700: [{"cmd": "pspm", "enabled": True}], 1200: [{"cmd": "stop"}]}
    made = []

    def factory(cfg):
        made.append(_ScriptedLink(d, "master", dash, script, wait=False))
        return made[0]
    cfg, s, m = _run_master(tmp_path, factory, peer=True)
    link = made[0]
    h, a = read_csv(tmp_path / "master" / "servo.csv")
    sv = {c: a[:, i] for i, c in enumerate(h)}
    en = sv["enabled1"]
    # a command is read at the end of a sampling tick (300 is one: it was sent before the read) and
    # shows from the next row on; the flood waits in the socket's queue, read at most
    # COMMANDS_PER_TICK per sampling tick, and delays the commands behind it
    assert 300 % SAMPLE_EVERY == 0
    off = np.flatnonzero(en == 0)
    assert off[0] == 301 and en[:off[0]].all() and en[-1] == 1 and len(off) >= 400
    # the stop from the dashboard: the loop ended there, every tick up to it logged
    assert len(sv["t"]) < 1400 and np.allclose(np.diff(sv["t"]), 1e-3)
    summ = json.loads((tmp_path / "master" / "summary.json").read_text())
    assert summ["reason"] == "stopped from the dashboard" and summ["aborted"] is True
    st = m["dashboard"]
    assert st["applied"]["pspm"] == 2 and st["applied"]["hand"] == 1 and st["applied"]["stop"] == 1
    assert st["refused"]["garbage"] == link.flood_sent > 0 and st["refused"]["out_of_range"] == 1
    # the pointer moved the hand's reference (smoothed) towards -10 mm, and the hand grasped
    assert np.flatnonzero(sv["grasp1"])[0] >= 401 and sv["grasp1"][-1] == 1
    assert abs(sv["xh1"][-1] + 0.01) < 1e-3
    # PSPM off: the reservoir frozen (no event changes E); on again: events as before
    h, a = read_csv(tmp_path / "master" / "events.csv")
    ev = {c: a[:, i] for i, c in enumerate(h)}
    t_off = sv["t"][off]
    during = (ev["t"] >= t_off[0]) & (ev["t"] <= t_off[-1])
    assert during.sum() > 20 and np.all(ev["E"][during] == ev["E_prev"][during])
    assert np.all(ev["dEy"][during] == 0) and np.all(ev["dEx"][during] == 0)
    assert np.all(ev["ybar"][during] == ev["y"][during])          # plain coupling: ybar = y
    after = ev["t"] > t_off[-1]
    assert after.sum() > 20 and np.any(ev["E"][after] != ev["E_prev"][after])
    # the snapshots came, each one JSON with its samples, the last saying so
    snaps = [q for q in dash.snaps if "rows" in q]
    assert len(snaps) >= 50 and snaps[-1]["enabled"] is True
    assert any(not q["enabled"] for q in snaps)
    assert sum(len(q["rows"]) for q in snaps) >= 100
    dash.sock.close()


@pytest.mark.parametrize("dash_up", [False, True], ids=["absent", "never-reading"])
def test_side_never_waits_on_the_dashboard(tmp_path, dash_up):
    d = tempfile.mkdtemp(prefix="pspm-t-")
    dash = _Dash(d, read=False) if dash_up else None
    made = []

    def factory(cfg):
        made.append(SideLink(d, "master", wait=False))
        return made[0]
    cfg, s, m = _run_master(tmp_path, factory, sets=["duration=3.0"])
    st = m["dashboard"]
    n_pub = 3000 // PUBLISH_EVERY + 1
    assert m["ticks"] == 3001
    assert st["published"] + st["dropped"] >= n_pub and st["dropped"] > 0
    if not dash_up:
        assert st["published"] == 0
    if dash is not None:
        dash.sock.close()


# -- the server, as a process ---------------------------------------------------------------
def _side_with_dashboard(out, *args, duration=4):
    p1, p2 = free_ports(2)
    cmd = [sys.executable, "-m", "pspm", "side", "master", "teleop-demo", "--bind", f"{HOST}:{p1}",
           "--peer", f"{HOST}:{p2}", "--insecure", "--out", str(out), "--duration", str(duration),
           "--dashboard", "--port", "0", *args]
    env = {k: v for k, v in os.environ.items() if k != "PSPM_KEY"}
    env["PYTHONUNBUFFERED"] = "1"
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    for line in p.stdout:
        m = re.search(r"dashboard: (http://\S+)", line)
        if m:
            return p, m.group(1)
    p.wait()
    raise AssertionError(f"no URL printed (exit {p.returncode})")


def _get(url, headers=None):
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=HANG) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()


async def _ws(url, origin=None, start=False, until=None):
    """The hello and the frames with samples, read until ``until(frames)`` holds or the run ends
    (the server closes when its side has exited: on a loaded machine the frames come slower)."""
    import websockets

    kw = {"origin": origin} if origin else {}
    async with websockets.connect(url, open_timeout=HANG, **kw) as ws:
        hello = json.loads(await ws.recv())
        got = []
        if start:
            await ws.send(json.dumps({"cmd": "start"}))
        try:
            while until is not None and not until(got):
                m = json.loads(await asyncio.wait_for(ws.recv(), HANG))
                if m.get("type") == "frame" and m["t"]:
                    got.append(m)
                elif m.get("type") == "finished":
                    break
        except websockets.ConnectionClosed:
            pass
        return hello, got


def _ws_status(url, origin=None):
    """The HTTP status a WebSocket handshake got (101: accepted)."""
    import websockets

    try:
        asyncio.run(_ws(url, origin=origin))
        return 101
    except websockets.InvalidStatus as e:
        return e.response.status_code


def _finish(p):
    try:
        out, _ = p.communicate(timeout=HANG)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        raise AssertionError("the side did not finish") from None
    assert p.returncode == 0, out[-2000:]


def test_token_needed_anywhere_but_loopback_and_the_scripted_reference_streams(tmp_path):
    pytest.importorskip("websockets")
    out = tmp_path / "side"
    p, url = _side_with_dashboard(out, "--dashboard-host", "0.0.0.0", duration=5)
    try:
        port, token = re.search(r":(\d+)/\?token=([\w-]+)$", url).groups()
        assert len(token) >= 20
        base = f"http://{HOST}:{port}"
        assert _get(base + "/")[0] == 403
        assert _get(base + "/?token=wrong")[0] == 403
        assert _get(base + "/static/dashboard.js")[0] == 403
        code, html = _get(base + f"/?token={token}")
        assert code == 200 and f"dashboard.js?token={token}" in html
        assert _get(base + f"/static/uPlot.iife.min.js?token={token}")[0] == 200
        assert _get(base + f"/static/../../side.py?token={token}")[0] == 404
        ws = f"ws://{HOST}:{port}/ws"
        assert _ws_status(ws) == 403
        assert _ws_status(ws + f"?token={token}", origin="http://evil.example") == 403
        # with the token: the hello, then frames; the scripted operator's reference streams
        xh = lambda frames: [v for f in frames for v in f["series"].get("xh", []) if v is not None]
        moved = lambda frames: len(xh(frames)) > 100 and max(xh(frames)) - min(xh(frames)) > 0.01
        hello, frames = asyncio.run(_ws(ws + f"?token={token}", start=True, until=moved))
        assert hello["mouse"] is False and hello["roles"] == ["master"]
        assert moved(frames), xh(frames)[::20]           # the script moves the hand from 1 s on
    except BaseException:
        p.kill()
        p.wait()
        raise
    _finish(p)
    h, _ = read_csv(out / "servo.csv")
    assert "xh1" in h and "enabled1" in h


def test_loopback_refuses_a_foreign_host_or_origin(tmp_path):
    pytest.importorskip("websockets")
    p, url = _side_with_dashboard(tmp_path / "side", duration=1)
    try:
        assert "token" not in url
        port = re.search(r":(\d+)/$", url).group(1)
        assert _get(url)[0] == 200
        assert _get(url, {"Host": f"evil.example:{port}"})[0] == 403            # DNS rebinding
        ws = f"ws://{HOST}:{port}/ws"
        assert _ws_status(ws, origin=f"http://{HOST}:{port}") == 101
        assert _ws_status(ws, origin="http://evil.example") == 403              # another site's page
        hello, _ = asyncio.run(_ws(ws, start=True))
    except BaseException:
        p.kill()
        p.wait()
        raise
    _finish(p)


# -- the command line ------------------------------------------------------------------------
@pytest.mark.parametrize("argv, needle", [
    (["teleop", "teleop-demo", "--port", "8000"], "--port: only with --dashboard"),
    (["teleop", "teleop-demo", "--open"], "--open: only with --dashboard"),
    (["teleop", "teleop-demo", "--dashboard", "--port", "70000"], "--port: must be in 0..65535"),
    (["teleop", "teleop-demo", "--set", "operator.mode=mouse"], "operator.mode: 'mouse' needs --dashboard"),
    (["teleop", "mj-wall", "--dashboard"], "--dashboard: not available with a MuJoCo VE"),
    (["teleop", "teleop-demo", "--set", "operator.mode=hand"], "operator.mode: must be one of 'script', 'mouse'"),
    (["run", "teleop-demo", "--set", "operator.mode=mouse"], "operator.mode: 'mouse' is for the live runtime"),
    (["side", "master", "teleop-demo", "--bind", "127.0.0.1:1", "--peer", "127.0.0.1:2", "--insecure",
      "--set", "operator.mode=mouse"], "operator.mode: 'mouse' needs --dashboard"),
    (["side", "master", "teleop-demo", "--bind", "127.0.0.1:1", "--peer", "127.0.0.1:2", "--insecure",
      "--dashboard-host", "0.0.0.0"], "--dashboard-host: only with --dashboard"),
    (["side", "master", "teleop-demo", "--bind", "127.0.0.1:1", "--peer", "127.0.0.1:2", "--insecure",
      "--dashboard", "--device", "openhaptics", "--set", "operator.mode=mouse"], "not 'openhaptics'"),
])
def test_bad_options_one_line_exit_2_nothing_written(tmp_path, capsys, argv, needle):
    out = tmp_path / "out"
    assert run_cli(*argv, "--out", out) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pspm: error: ") and needle in err and "\n" not in err, err
    assert not out.exists()


def test_teleop_out_defaults_only_with_the_dashboard(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert run_cli("teleop", "teleop-demo") == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pspm: error: --out: required") and "\n" not in err, err
    assert not (tmp_path / "runs").exists()


def test_busy_port_is_one_line(tmp_path, capsys):
    pytest.importorskip("uvicorn")
    busy = socket.socket()
    busy.bind((HOST, 0))
    busy.listen(1)
    port = busy.getsockname()[1]
    try:
        out = tmp_path / "out"
        p1, p2 = free_ports(2)
        assert run_cli("side", "master", "teleop-demo", "--bind", f"{HOST}:{p1}", "--peer", f"{HOST}:{p2}",
                       "--insecure", "--out", out, "--dashboard", "--port", port) == 2
        err = capsys.readouterr().err.strip()
        assert f"--port {port}: cannot listen" in err and "\n" not in err, err
        assert not out.exists()
    finally:
        busy.close()


def test_missing_extra_names_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "uvicorn", None)         # import uvicorn -> ImportError
    assert run_cli("teleop", "teleop-demo", "--out", tmp_path / "o", "--dashboard") == 2
    err = capsys.readouterr().err.strip()
    assert "pip install 'pspm[dashboard]'" in err and "\n" not in err, err
    assert not (tmp_path / "o").exists()


def test_page_is_offline():
    """Every script and style the page loads is served from the package (no CDN), with uPlot's license."""
    from importlib import resources

    static = resources.files("pspm.dashboard") / "static"
    html = (static / "index.html").read_text()
    assert not re.search(r"(src|href)=\"(https?:)?//", html)
    for name in re.findall(r"(?:src|href)=\"static/([\w.-]+)__QS__\"", html):
        assert (static / name).is_file(), name
    assert "MIT License" in (static / "LICENSE-uPlot.txt").read_text()
    js = (static / "dashboard.js").read_text()
    assert "http://" not in js.replace('"ws://"', "") and "https://" not in js
    assert Path(str(static / "uPlot.iife.min.js")).stat().st_size > 30000
