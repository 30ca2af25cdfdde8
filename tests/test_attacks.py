"""The attacks of issue 9 against running sides on loopback, each bounded in time and count,
each a test that the attack now does no harm:

- replay of recorded datagrams and handshakes of an earlier session (a running slave, and a
  restarted one);
- reflection of a side's own datagrams back to it;
- a key holder sending energy over the caps (and ``--insecure``'s lower caps);
- packets stamped ahead: the held list is bounded;
- garbage and replay floods;
- the logs survive: a fault (a non-finite device reading), an exception, SIGHUP;
  ``--duration nan`` fails before anything opens.

The test plays the other side (``wirepeer.Peer``: a key holder's transport on the side's peer
port).  No test asserts a wall-clock time: every wait only guards against a hang.
"""
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_runtime import (
    HANG,
    check_side_dir,
    finish,
    insecure_env,
    key_env,
    progress,
    side_cmd,
    start,
    stop_all,
    summary,
    wait_for,
)
from wirepeer import Peer

from pspm.runtime import ledger as ledger_mod
from pspm.runtime import wire
from pspm.runtime.teleop import free_ports
from pspm.scenarios import resolve

HOST = "127.0.0.1"
NO_IIR = ("pspm.iir=false",)        # one PSPM event per accepted packet: y is the peer's x itself


def run_for(peer, seconds, x, dE, period=0.005, proc=None):
    """Send a packet every ``period`` for ``seconds`` (pumping the peer's socket between)."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        peer.send(x, dE)
        peer.pump()
        time.sleep(period)
        if proc is not None and proc.poll() is not None:
            return


# -- replay of an earlier session --------------------------------------------------------------
def test_replay_of_an_earlier_session_takes_nothing_over(tmp_path):
    """Session A (x = +22.5 mm, dE each packet) recorded whole, hello included; the master
    restarts (session B, x = -50 mm); the whole capture of A is replayed three times at the
    running slave: it stays in session B, takes no position of A, credits nothing more than the
    two masters sent.  Then a restarted slave gets the capture: at most one reply to each
    recorded hello, no session, nothing credited."""
    cfg = resolve("teleop-demo", NO_IIR)
    port, peer_port = free_ports(2)
    env, key = key_env()
    out = tmp_path / "slave"
    # long enough for every step below on a loaded host (6 s ran out once at load average ~6)
    p = start(side_cmd("slave", port, peer_port, out, *NO_IIR, duration=10, progress=True), env,
              tmp_path / "slave.log")
    m = Peer(peer_port, port, key, initiator=True, cfg=cfg)
    try:
        # the slave's loop first: hellos retried while it starts (a loaded host) would pile up
        # and each be taken as a new handshake when it reads them
        wait_for(lambda: progress(out) is not None, "the slave to run", [p])
        m.handshake()
        run_for(m, 0.5, (0.0225,), 1e-4, proc=p)
        capture, dE_A = list(m.sent), m.dE_sent
        m.new_transport()                                 # the master restarts: session B
        m.handshake("session B")
        t_B = time.monotonic()
        run_for(m, 0.5, (-0.05,), 1e-4, proc=p)
        wait_for(lambda: (progress(out) or {}).get("arrived", 0) >= 150, "session B's packets", [p])
        arrived = progress(out)["arrived"]
        for _ in range(3):
            for d in capture:
                m.send_raw(d, record=False)
                time.sleep(0.0002)
            run_for(m, 0.05, (-0.05,), 1e-4, proc=p)
        run_for(m, 0.3, (-0.05,), 1e-4, proc=p)
        wait_for(lambda: (progress(out) or {}).get("arrived", 0) > arrived + 40, "the last packets", [p])
        dE_sent = m.dE_sent
        code = finish(p)
    finally:
        stop_all([p])
        m.close()
    assert code == 0, (tmp_path / "slave.log").read_text()
    s, sv, ev = check_side_dir(out, 2)
    mt = s["metrics"]
    dec = mt["decode"]
    assert mt["transport"]["sessions"] == 2 and mt["receiver"]["sessions_followed"] == 2
    hellos = sum(d[5] == wire.HELLO for d in capture)
    # the recorded hellos, never answered again: refused as replays, or by the hello rate limit
    # when the master had to retry many hellos before the slave started (a loaded host)
    assert hellos >= 1 and dec["hello_replay"] + dec.get("rate", 0) >= 3 * hellos, dec
    assert dec["duplicate"] >= 3 * (len(capture) - hellos) - 10, dec
    assert dec["handshake"] >= 2       # replies to the two handshakes (a loaded host may retry hellos)
    # no position of A after B began, and no energy beyond what A and B really sent
    after = ev["t"] > t_B + 0.05
    assert after.sum() > 50 and np.all(ev["y"][after] == -0.05), np.unique(ev["y"][after])
    assert mt["energy_received"] <= dE_sent + 1e-12 and mt["ledger"]["carried_J"] <= dE_sent + 1e-12
    assert dE_A > 0

    # a restarted slave: the capture of A (a hello, data) three times
    port2, peer2 = free_ports(2)
    out2 = tmp_path / "slave2"
    p = start(side_cmd("slave", port2, peer2, out2, *NO_IIR, duration=3, progress=True), env,
              tmp_path / "slave2.log")
    r = Peer(peer2, port2, key, initiator=True, cfg=cfg)
    try:
        wait_for(lambda: (progress(out2) or {}).get("elapsed", 0) >= 0.2, "the second slave to run", [p])
        for _ in range(3):
            for d in capture:
                r.send_raw(d, record=False)
                time.sleep(0.0002)
        code = finish(p)
        time.sleep(0.2)
        r.pump()
    finally:
        stop_all([p])
        r.close()
    assert code == 0, (tmp_path / "slave2.log").read_text()
    s2 = summary(out2)["metrics"]
    replies = [d for d in r.got if d[5] == wire.REPLY]
    # at most one reply per distinct recorded hello, whatever the number of replays, each smaller
    assert len(r.got) == len(replies) <= hellos and all(len(d) <= wire.HELLO_SIZE for d in replies)
    assert s2["transport"]["sessions"] == 0 and s2["decode"]["ok"] == 0 and s2["energy_received"] == 0.0
    dec2 = s2["decode"]
    assert dec2["hello_replay"] + dec2.get("rate", 0) >= 3 * hellos - len(replies), dec2
    assert dec2["auth"] >= len(capture) - hellos, dec2


# -- reflection --------------------------------------------------------------------------------
def test_reflected_datagrams_are_never_taken(tmp_path):
    """The test is the slave of a running master (x = -50 mm, dE each packet) and also sends
    every datagram the master sends straight back to it: the master rejects each reflected one
    (hello: role; data: auth), takes only the slave's positions and credits at most what the
    slave sent."""
    cfg = resolve("teleop-demo", NO_IIR)
    port, peer_port = free_ports(2)
    env, key = key_env()
    out = tmp_path / "master"
    p = start(side_cmd("master", port, peer_port, out, *NO_IIR, duration=3, progress=True), env,
              tmp_path / "master.log")
    s = Peer(peer_port, port, key, initiator=False, cfg=cfg)
    reflected = {"hello": 0, "data": 0}
    try:
        t_end = time.monotonic() + HANG
        while p.poll() is None and time.monotonic() < t_end:
            n = len(s.got)
            s.pump()
            for d in s.got[n:]:
                s.send_raw(d, record=False)              # straight back, as a reflector would
                reflected["hello" if d[5] == wire.HELLO else "data"] += 1
            if s.t.live is not None:
                s.send((-0.05,), 1e-4)
            time.sleep(0.004)
        code = finish(p)
    finally:
        stop_all([p])
        s.close()
    assert code == 0, (tmp_path / "master.log").read_text()
    summ, sv, ev = check_side_dir(out, 1)
    m = summ["metrics"]
    dec = m["decode"]
    assert reflected["hello"] >= 1 and reflected["data"] > 100, reflected
    assert dec["role"] == reflected["hello"]
    # every reflected data datagram is refused: its sequence number seen already (the slave's
    # stream counts alike), or else it fails the tag (its own key is not its receive key)
    # (the last ones may still be in flight, or in the socket, when the master ends: on a loaded
    # host that is more than a few)
    assert 0.9 * reflected["data"] - 5 <= dec["auth"] + dec["duplicate"] <= reflected["data"], (dec, reflected)
    genuine = sum(d[5] == wire.DATA for d in s.sent)
    assert 100 < dec["ok"] <= genuine
    # every session followed is one the master completed with the test's genuine slave: a
    # loaded host may stall the test past IDLE (1.5 s) and the master then starts a second
    # handshake, which the slave answers (seen once: 2 sessions); a reflection never makes one
    replies = sum(d[5] == wire.REPLY for d in s.sent)
    assert 1 <= m["receiver"]["sessions_followed"] <= m["transport"]["sessions"] <= replies, (m["transport"], replies)
    assert np.all(ev["y"] == -0.05)                      # the slave's position only, never its own
    assert m["energy_received"] <= s.dE_sent + 1e-12


# -- a key holder over the caps ----------------------------------------------------------------
@pytest.mark.parametrize("insecure", [False, True], ids=["key", "insecure"])
def test_key_holder_over_the_caps_is_discarded_then_a_fault(insecure, tmp_path):
    """A genuine key holder (or anybody, with ``--insecure``) sends the largest dE a packet may
    carry at 1 kHz, stamped up to 0.4 s ahead: the slave credits no more than the caps allow
    (the power cap on the net inflow: beyond it only the echo of what it sent back),
    holds no more than HOLD_CAP packets, and stops with a fault naming the cap; its logs are
    complete and marked aborted."""
    from pspm.runtime.side import HOLD_CAP

    cfg = resolve("teleop-demo", NO_IIR)
    port, peer_port = free_ports(2)
    if insecure:
        env, key = insecure_env(), wire.INSECURE_KEY
    else:
        env, key = key_env()
    out = tmp_path / "slave"
    p = start(side_cmd("slave", port, peer_port, out, *NO_IIR, duration=20, progress=True, insecure=insecure),
              env, tmp_path / "slave.log")
    m = Peer(peer_port, port, key, initiator=True, cfg=cfg)
    dE = 10.0 * cfg["master"]["Ebar"] * 0.99                # just within the per-packet cap
    try:
        m.handshake()
        m.send((-0.05,), 0.0)
        t_end = time.monotonic() + HANG
        k = 0
        while p.poll() is None and time.monotonic() < t_end:
            ahead = 0.4 if k % 2 else 0.0                   # half of them stamped 0.4 s ahead
            m.send((-0.05,), dE, t_send=time.monotonic() + ahead)
            k += 1
            if k % 10 == 0:
                m.pump()
                time.sleep(0.01)
        code = finish(p)
    finally:
        stop_all([p])
        m.close()
    assert code == 1, (tmp_path / "slave.log").read_text()
    log = (tmp_path / "slave.log").read_text().strip().splitlines()
    assert log[-1].startswith("pspm side: fault: energy from the peer over the caps"), log[-3:]
    s, sv, ev = check_side_dir(out, 2)
    assert s["aborted"] is True and s["reason"].startswith("fault: energy from the peer")
    mt = s["metrics"]
    led = mt["ledger"]
    P = ledger_mod.INSECURE_POWER_CAP if insecure else cfg["runtime"]["power_cap"]
    cap = ledger_mod.INSECURE_EVENT_CAP if insecure else cfg["runtime"]["event_cap"]
    assert led["power_cap_W"] == P and led["event_cap_J"] == cap
    T = sv["t"][-1] - sv["t"][0]
    # the cap is on the net inflow (issue 23): beyond P (T + 1), only what the slave sent back
    # (its full reservoir's overflow) may be credited again, as echo; the net stays capped
    assert led["echo_credited_J"] <= led["sent_J"] + 1e-12
    assert mt["energy_received"] <= P * (T + 1.0) + led["sent_J"] + 1e-9, (mt["energy_received"], P, T, led)
    assert mt["energy_received"] - led["echo_credited_J"] <= P * (T + 1.0) + 1e-9
    assert ev["dEy"].max() <= cap + 1e-12
    assert led["credited_J"] <= led["carried_J"] and led["violations"] >= cfg["runtime"]["cap_violations"]
    assert led["discarded_power_J"] + led["discarded_event_J"] > 0
    assert mt["held_dropped"] >= 0 and len(sv["t"]) < 20000    # stopped early
    assert HOLD_CAP < 1000


def test_held_packets_are_bounded(tmp_path):
    """A key holder stamps every packet 0.45 s ahead (it waits that long for its tick) and sends
    them fast: no more than HOLD_CAP wait; the rest are dropped and counted, never credited."""
    from pspm.runtime.side import HOLD_CAP, Side

    cfg = resolve("teleop-demo", NO_IIR + ("runtime.power_cap=1000", "runtime.event_cap=1000"))
    port = free_ports(1)[0]
    key = os.urandom(32)
    with Side(cfg, 2, bind=(HOST, 0), peer=(HOST, port), key=key) as side:
        m = Peer(port, side.sock.getsockname()[1], key, initiator=True, cfg=cfg)
        try:
            t_end = time.monotonic() + HANG
            while m.t.session is None and time.monotonic() < t_end:     # both ends driven here
                m.pump()
                side._drain(time.monotonic())
            now = time.monotonic()
            for i in range(3 * HOLD_CAP):
                m.send((-0.05,), 0.001, t_send=now + 0.45)
                if i % 8 == 7:
                    side._drain(now)
            for _ in range(50):
                side._drain(now)
                time.sleep(0.001)
        finally:
            m.close()
        # every packet read (the kernel may drop some of such a burst) beyond HOLD_CAP is dropped
        assert side.decode_stats["ok"] > 2 * HOLD_CAP
        assert len(side.pending) == HOLD_CAP
        assert side.held_dropped == side.decode_stats["ok"] - HOLD_CAP
        assert side.ledger.carried == 0.0                 # nothing credited yet: held, not taken


# -- floods ------------------------------------------------------------------------------------
def test_garbage_and_replay_floods_do_no_harm(tmp_path):
    """While a genuine master sends its packets, the same address floods the slave with garbage
    (random bytes), forgeries in the live session (fresh sequence numbers, random ciphertext:
    each costs a decryption) and replays of one genuine datagram, 30 000 in all: each is counted
    and dropped, nothing of it is credited, the slave keeps taking the genuine packets and exits
    0 with its statistics bounded."""
    cfg = resolve("teleop-demo", NO_IIR)
    port, peer_port = free_ports(2)
    env, key = key_env()
    out = tmp_path / "slave"
    p = start(side_cmd("slave", port, peer_port, out, *NO_IIR, duration=5, progress=True), env,
              tmp_path / "slave.log")
    m = Peer(peer_port, port, key, initiator=True, cfg=cfg)
    rng = np.random.default_rng(9)
    size = wire.data_size(1)
    flood = {"garbage": 0, "forged": 0, "replay": 0}
    try:
        m.handshake()
        genuine = m.send((-0.05,), 1e-5)
        sid = m.t.session
        hdr = wire.header(wire.DATA, 1, sid)
        n = 0
        while n < 30000 and p.poll() is None:
            for _ in range(100):
                kind = ("garbage", "forged", "replay")[n % 3]
                if kind == "garbage":
                    d = rng.bytes(int(rng.integers(0, 200)))
                elif kind == "forged":
                    d = hdr + int(10 ** 6 + n).to_bytes(8, "little") + rng.bytes(size - 24)
                else:
                    d = genuine
                m.send_raw(d, record=False)
                flood[kind] += 1
                n += 1
            m.send((-0.05,), 1e-5)                         # the genuine stream goes on
            m.pump()
            time.sleep(0.002)
        arrived = (progress(out) or {}).get("arrived", 0)
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end and p.poll() is None:
            m.send((-0.05,), 1e-5)
            m.pump()
            time.sleep(0.005)
        dE_sent = m.dE_sent
        code = finish(p)
    finally:
        stop_all([p])
        m.close()
    assert code == 0, (tmp_path / "slave.log").read_text()
    s, sv, ev = check_side_dir(out, 2)
    mt = s["metrics"]
    dec = mt["decode"]
    assert sum(flood.values()) == 30000
    rejected = sum(dec[r] for r in wire.REASONS)
    # every flood datagram that got through the kernel was counted as a rejection (the kernel
    # may drop some of a flood at its queue)
    assert 0.2 * 30000 <= rejected <= 30000, dec
    assert dec["auth"] <= flood["forged"] and dec["duplicate"] <= flood["replay"]
    assert dec["auth"] > 0 and dec["duplicate"] > 0
    assert dec["ok"] > arrived and mt["receiver"]["sessions_followed"] == 1
    assert mt["energy_received"] <= dE_sent + 1e-12 and mt["ledger"]["carried_J"] <= dE_sent + 1e-12
    assert np.all(ev["y"] == -0.05)


# -- logs survive ------------------------------------------------------------------------------
class _FaultyDevice:
    """A sim device whose reading turns non-finite (or raises) after ``after`` reads."""

    def __init__(self, dev, after, how):
        self.__dict__["_dev"], self.__dict__["_n"], self.__dict__["_after"] = dev, 0, after
        self.__dict__["_how"], self.__dict__["commands"] = how, []

    def __getattr__(self, name):
        return getattr(self._dev, name)

    def __setattr__(self, name, value):
        setattr(self._dev, name, value)

    def read(self):
        x, v, f = self._dev.read()
        self.__dict__["_n"] += 1
        if self._n > self._after:
            if self._how == "raise":
                raise RuntimeError("device unplugged")
            x = x.copy()
            x[0] = np.nan
        return x, v, f

    def command(self, tau):
        self.commands.append(np.array(tau, dtype=float))
        self._dev.command(tau)


def _side_args(out, port, peer_port, **kw):
    import argparse

    a = dict(role="slave", scenario="teleop-demo", bind=f"{HOST}:{port}", peer=f"{HOST}:{peer_port}", out=str(out),
             key_file=None, insecure=True, device="sim", seed=None, duration=2.0, progress=False, set=[])
    a.update(kw)
    return argparse.Namespace(**a)


@pytest.mark.parametrize("how", ["nan", "raise"])
def test_fault_or_exception_still_writes_the_logs(how, tmp_path, monkeypatch):
    from pspm.apps.side import side_main
    from pspm.runtime import side as side_mod

    made, real = [], side_mod.DEVICES["sim"]

    def faulty(cfg, s):
        d = _FaultyDevice(real(cfg, s), 300, how)
        made.append(d)
        return d

    monkeypatch.setitem(side_mod.DEVICES, "sim", faulty)
    monkeypatch.delenv("PSPM_KEY", raising=False)
    port, peer_port = free_ports(2)
    out = tmp_path / "slave"
    if how == "nan":
        assert side_main(_side_args(out, port, peer_port)) == 1
    else:
        with pytest.raises(RuntimeError, match="unplugged"):
            side_main(_side_args(out, port, peer_port))
    s, sv, ev = check_side_dir(out, 2)
    assert s["aborted"] is True
    if how == "nan":
        assert s["reason"].startswith("fault: non-finite device reading") and "nan" in s["reason"]
        assert np.all(made[0].commands[-1] == 0.0)        # zero force before it stops
    else:
        assert s["reason"] == "RuntimeError: device unplugged"
    assert 250 <= s["metrics"]["ticks"] <= 300 and np.isfinite(sv["x2"]).all()


def test_sighup_stops_a_side_cleanly_with_complete_logs(tmp_path):
    port, peer = free_ports(2)
    out = tmp_path / "side"
    p = start(side_cmd("slave", port, peer, out, duration=60, progress=True, insecure=True), insecure_env(),
              tmp_path / "side.log")
    try:
        wait_for(lambda: (progress(out) or {}).get("elapsed", 0) >= 0.5, "the side to run", [p])
        p.send_signal(signal.SIGHUP)
        code = finish(p)
    finally:
        stop_all([p])
    assert code == 0, (tmp_path / "side.log").read_text()
    s, _, _ = check_side_dir(out, 2)
    assert s["aborted"] is True and s["reason"] == "stopped by SIGHUP" and s["metrics"]["ticks"] < 60000


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "0", "abc"])
def test_bad_duration_fails_before_anything_opens(value, tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:   # were it opened, this port
        busy.bind((HOST, 0))                                         # would fail differently
        port = busy.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "pspm", "side", "slave", "teleop-demo", "--bind", f"{HOST}:{port}",
                            "--peer", f"{HOST}:9", "--out", str(tmp_path / "out"), "--insecure", "--duration", value],
                           capture_output=True, text=True, timeout=HANG, env=insecure_env(), check=False)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert "--duration" in lines[-1] and "Traceback" not in r.stderr and "cannot bind" not in r.stderr
    assert not (tmp_path / "out").exists()


def test_keygen_cli(tmp_path):
    f = tmp_path / "key"
    r = subprocess.run([sys.executable, "-m", "pspm", "keygen", str(f)], capture_output=True, text=True,
                       timeout=HANG, check=False)
    assert r.returncode == 0 and (f.stat().st_mode & 0o777) == 0o600
    before = f.read_text()
    r = subprocess.run([sys.executable, "-m", "pspm", "keygen", str(f)], capture_output=True, text=True,
                       timeout=HANG, check=False)
    assert r.returncode == 2 and f.read_text() == before
    assert len(r.stderr.strip().splitlines()) == 1 and "exists" in r.stderr
    f.chmod(0o644)
    port, peer = free_ports(2)
    r = subprocess.run([sys.executable, "-m", "pspm", "side", "slave", "teleop-demo", "--bind", f"{HOST}:{port}",
                        "--peer", f"{HOST}:{peer}", "--out", str(tmp_path / "out"), "--key-file", str(f)],
                       capture_output=True, text=True, timeout=HANG, env=insecure_env(), check=False)
    assert r.returncode == 2 and "group or others" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_teleop_does_not_hand_the_key_to_the_relay(tmp_path, monkeypatch):
    import pspm.apps.teleop as tp

    envs = {}
    real = subprocess.Popen

    def spy(cmd, *a, env=None, **kw):
        role = "relay" if "relay" in cmd else cmd[cmd.index("side") + 1]
        envs[role] = dict(env or {})
        return real(cmd, *a, env=env, **kw)

    monkeypatch.setattr(tp.subprocess, "Popen", spy)
    tp.teleop("teleop-demo", tmp_path / "run", overrides=["duration=1"], plot=False, quiet=True)
    assert "PSPM_KEY" not in envs["relay"]
    assert len(bytes.fromhex(envs["master"]["PSPM_KEY"])) == 32 and envs["master"]["PSPM_KEY"] == \
        envs["slave"]["PSPM_KEY"]
    assert json.loads((Path(tmp_path) / "run" / "relay.json").read_text())["stats"]["1->2"]["received"] > 0
