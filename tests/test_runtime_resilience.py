"""Issue 23: a runtime that keeps running, under its own echo, junk hellos, floods and a crash.
Real ``pspm side`` processes on loopback (each a few seconds, the direct pairs 30 s as the
issue asks):

- a genuine direct keyed pair (``teleop-demo``, ``stabilize-echo``, echo on: both reservoirs
  full bounce their overflow) never trips its own ledger;
- junk hellos at 1,000/s from the peer's address do not delay the genuine handshake by more
  than one retry; a forged reply ahead of every genuine one changes nothing;
- SIGKILL leaves every file parseable up to its last second; a full disk (a small tmpfs) stops
  the run with one line and a summary that says so;
- ``--insecure`` warns; a side with the wrong key says why it has no session; an oversized key
  file is refused with one line; SIGHUP then SIGTERM exits 0.

No test asserts a wall-clock time: every wait only guards against a hang, and what is compared
is counted by the side itself (hellos, rows, its own clock).
"""
import csv
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from test_runtime import (
    HANG,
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

from pspm.runtime import wire
from pspm.runtime.teleop import free_ports
from pspm.scenarios import resolve


def parse_csv(path):
    """Rows of a CSV, every row as long as the header and every field parseable (the file may
    end anywhere a row ends, never inside one)."""
    text = Path(path).read_text()
    assert text == "" or text.endswith("\n"), f"{path}: ends inside a row"
    rows = list(csv.reader(text.splitlines()))
    header, body = rows[0], rows[1:]
    for r in body:
        assert len(r) == len(header), (path, r)
        for c, v in zip(header, r, strict=True):
            if c == "session":
                assert v == "" or int(v, 16) >= 0
            else:
                float(v)
    return header, body


# -- 1: a genuine direct pair and its echo --------------------------------------------------------
@pytest.mark.parametrize("scenario", ["teleop-demo", "stabilize-echo"])
def test_a_direct_keyed_pair_never_trips_its_own_ledger(scenario, tmp_path):
    """Both sides with one key, connected directly (no relay), 30 s: no violation, no fault.
    Before: both reservoirs full, the overflow bouncing over the 5 W cap, the sides faulted."""
    pm, ps = free_ports(2)
    env, _ = key_env()
    procs = [start(side_cmd("slave", ps, pm, tmp_path / "slave", scenario=scenario, duration=30), env,
                   tmp_path / "slave.log"),
             start(side_cmd("master", pm, ps, tmp_path / "master", scenario=scenario, duration=30), env,
                   tmp_path / "master.log")]
    try:
        codes = [finish(p, timeout=HANG + 30) for p in procs]
    finally:
        stop_all(procs)
    assert codes == [0, 0], [(tmp_path / f"{n}.log").read_text()[-2000:] for n in ("slave", "master")]
    for name in ("master", "slave"):
        s = summary(tmp_path / name)
        led = s["metrics"]["ledger"]
        assert s["aborted"] is False and led["fault"] is None, (name, led)
        assert led["violations"] == 0 and led["discarded_power_J"] == 0.0, (name, led)
        assert led["credited_J"] <= led["carried_J"] + 1e-12
    if scenario == "stabilize-echo":
        # the echo really circulated, over what the cap alone would let in (5 W x 31 s)
        assert max(summary(tmp_path / n)["metrics"]["ledger"]["echo_credited_J"] for n in ("master", "slave")) > 0


# -- 2: junk hellos never lock the door ------------------------------------------------------------
def test_junk_hellos_at_1000_per_s_do_not_delay_the_handshake(tmp_path):
    """From the peer's own address, 1,000 junk hellos a second (and copies of an old genuine
    hello) while the genuine master handshakes: the first or second genuine hello is answered.
    Before, the rate limit spent its tokens on the junk and 0 of 8 genuine hellos got through."""
    cfg = resolve("teleop-demo")
    port, peer_port = free_ports(2)
    env, key = key_env()
    out = tmp_path / "slave"
    p = start(side_cmd("slave", port, peer_port, out, duration=8, progress=True), env, tmp_path / "slave.log")
    m = Peer(peer_port, port, key, initiator=True, cfg=cfg)
    try:
        wait_for(lambda: progress(out) is not None, "the slave to run", [p])
        recorded = Transport_hello(key, cfg)
        sent_junk = 0
        t_end = time.monotonic() + HANG
        while m.t.live is None and time.monotonic() < t_end and p.poll() is None:
            # 1,000/s: a burst of 10 every 10 ms
            for i in range(10):
                m.send_raw(wire.header(wire.HELLO, 1, sent_junk) + os.urandom(wire.HELLO_SIZE - 16), record=False)
                sent_junk += 1
            m.send_raw(recorded, record=False)
            m.pump()
            time.sleep(0.01)
        hellos = m.t.hellos_sent
        assert m.t.live is not None, "no handshake"
        # keep the junk going a little while the session runs
        for _ in range(50):
            for i in range(10):
                m.send_raw(wire.header(wire.HELLO, 1, sent_junk) + os.urandom(wire.HELLO_SIZE - 16), record=False)
                sent_junk += 1
            m.send((0.0,), 0.0)
            m.pump()
            time.sleep(0.01)
        p.send_signal(signal.SIGTERM)
        code = finish(p)
    finally:
        stop_all([p])
        m.close()
    assert code == 0, (tmp_path / "slave.log").read_text()
    dec = summary(out)["metrics"]["decode"]
    assert hellos <= 2, hellos                      # at most one retry
    assert dec["mac"] >= 0.9 * sent_junk - 50, (dec, sent_junk)    # every junk hello dropped on its MAC
    assert dec["rate"] <= 1, dec                    # the rate limit never saw the junk


def Transport_hello(key, cfg):
    """A genuine hello of another (earlier) life of the master."""
    from pspm.runtime.session import Transport
    t = Transport(key, initiator=True, prologue=wire.prologue(cfg), dof=cfg["dof"], wall_ns=lambda: 10 ** 18)
    return t.poll(0.0)[0]


# -- 3: a forged reply changes nothing ------------------------------------------------------------
def test_a_forged_reply_ahead_of_every_genuine_one_changes_nothing(tmp_path):
    """An injector that sees the master's hellos (the session id is in clear) but cannot drop
    them answers each first with a forged reply; the genuine slave's reply follows.  The master
    still makes its session.  Before, each forged reply voided the pending
    handshake: 0 sessions (7 of 7 handshakes voided in the issue)."""
    cfg = resolve("teleop-demo")
    port, peer_port = free_ports(2)
    env, key = key_env()
    out = tmp_path / "master"
    p = start(side_cmd("master", port, peer_port, out, duration=4, progress=True), env, tmp_path / "master.log")
    sl = Peer(peer_port, port, key, initiator=False, cfg=cfg)
    forged = 0
    try:
        t_end = time.monotonic() + HANG
        while p.poll() is None and time.monotonic() < t_end:
            try:
                data = sl.sock.recv(4096)
            except BlockingIOError:
                if sl.t.live is not None:
                    sl.send((0.0,), 0.0)
                time.sleep(0.003)
                continue
            sl.got.append(data)
            if data[5] == wire.HELLO:
                sid = data[8:16]
                sl.send_raw(data[:4] + bytes([wire.VERSION, wire.REPLY]) + data[6:8] + sid
                            + os.urandom(wire.REPLY_SIZE - 16), record=False)
                forged += 1
            reason, pkt, reply = sl.t.receive(data, time.monotonic())
            if reply is not None:
                sl.send_raw(reply)
        code = finish(p)
    finally:
        stop_all([p])
        sl.close()
    assert code == 0, (tmp_path / "master.log").read_text()
    m = summary(out)["metrics"]
    assert forged >= 1
    assert m["transport"]["sessions"] >= 1 and m["decode"]["ok"] > 50, m["transport"]
    assert m["decode"]["mac"] >= forged - 1                   # every forged reply dropped on its MAC
    # (no count of hellos is asserted: a loaded host may delay the test's answers past RETRY)


# -- 5: crash-safe logs ------------------------------------------------------------------------------
def test_sigkill_leaves_every_file_parseable_up_to_its_last_second(tmp_path):
    """kill -9 at ~2.5 s of a 10 s run: summary.json (written first) says the run did not finish;
    servo.csv, events.csv and the packet logs hold whole rows up to within a second of the
    last progress record (both on the side's clock).  Before: an empty directory."""
    pm, ps = free_ports(2)
    env, _ = key_env()
    procs = [start(side_cmd("slave", ps, pm, tmp_path / "slave", duration=10, progress=True), env,
                   tmp_path / "slave.log"),
             start(side_cmd("master", pm, ps, tmp_path / "master", duration=10, progress=True), env,
                   tmp_path / "master.log")]
    out = tmp_path / "slave"
    try:
        wait_for(lambda: (progress(out) or {}).get("elapsed", 0) >= 2.5, "2.5 s of the slave", procs)
        elapsed = progress(out)["elapsed"]
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(timeout=HANG)
    finally:
        stop_all(procs)
    s = json.loads((out / "summary.json").read_text())
    assert s["aborted"] is True and s["reason"].startswith("not finished"), s["reason"]
    assert s["side"] == 2 and s["metrics"] is not None
    h, rows = parse_csv(out / "servo.csv")
    assert h[0] == "t"
    t = [float(r[0]) for r in rows]
    assert t and t[-1] - t[0] >= elapsed - 1.0 - 0.05, (t[-1] - t[0], elapsed)
    for name in ("events.csv", "packets_sent.csv", "packets_received.csv"):
        _, body = parse_csv(out / name)
        assert len(body) > 50, name
    # events.csv streamed as the controller's log starts over (EVENT_ROWS in memory): numbered
    # 1..N without a gap, and up to within a second of the kill (an event per accepted packet)
    h, rows = parse_csv(out / "events.csv")
    k = [int(r[h.index("k")]) for r in rows]
    assert k == list(range(1, len(k) + 1))
    te = [float(r[h.index("t")]) for r in rows]
    assert te[-1] - t[0] >= elapsed - 1.0 - 0.1, (te[-1] - t[0], elapsed)


def _mount_tmpfs(path, size):
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()})")


def test_a_full_disk_stops_the_run_cleanly_with_one_line(tmp_path):
    """The run directory on a 512 KiB tmpfs (a 20 s run alone writes ~1 MB): the side stops with exit 1
    and one line naming the file and "No space left on device"; every file holds whole rows and
    summary.json (rewritten in the room held for it) says why the run stopped."""
    mnt = tmp_path / "small"
    _mount_tmpfs(mnt, "512k")
    try:
        port, peer_port = free_ports(2)
        env = insecure_env()
        out = mnt / "slave"
        p = start(side_cmd("slave", port, peer_port, out, duration=20, insecure=True), env, tmp_path / "slave.log")
        code = finish(p)
        log = (tmp_path / "slave.log").read_text().strip().splitlines()
        assert code == 1, log
        assert "Traceback" not in "\n".join(log)
        assert log[-1].startswith("pspm side: fault: run directory not writable"), log[-3:]
        assert "No space left on device" in log[-1] and "servo.csv" in log[-1]
        s = json.loads((out / "summary.json").read_text())
        assert s["aborted"] is True and "No space left on device" in s["reason"], s["reason"]
        for name in ("servo.csv", "events.csv", "packets_sent.csv", "packets_received.csv"):
            parse_csv(out / name)
        t = [float(r[0]) for r in parse_csv(out / "servo.csv")[1]]
        assert len(t) > 100 and t[-1] - t[0] < 19.0       # it stopped before its 20 s
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


# -- 7: the smaller items ---------------------------------------------------------------------------
def test_insecure_warns_on_stderr(tmp_path):
    port, peer_port = free_ports(2)
    p = subprocess.run(side_cmd("slave", port, peer_port, tmp_path / "s", duration=0.2, insecure=True),
                       env=insecure_env(), capture_output=True, text=True, timeout=HANG)
    assert p.returncode == 0, p.stderr
    assert "warning: --insecure" in p.stderr and "public" in p.stderr


def test_a_side_with_the_wrong_key_says_why_it_has_no_session(tmp_path):
    """The master with key A, the slave with key B: after NO_SESSION_AFTER s each says, once,
    that the datagrams failed authentication (the slave: its MAC, another key)."""
    pm, ps = free_ports(2)
    env_a, _ = key_env()
    env_b, _ = key_env()
    procs = [start(side_cmd("slave", ps, pm, tmp_path / "slave", duration=7), env_b, tmp_path / "slave.log"),
             start(side_cmd("master", pm, ps, tmp_path / "master", duration=7), env_a, tmp_path / "master.log")]
    try:
        codes = [finish(p) for p in procs]
    finally:
        stop_all(procs)
    assert codes == [0, 0]
    slave = (tmp_path / "slave.log").read_text()
    lines = [ln for ln in slave.splitlines() if "no session after" in ln]
    assert len(lines) == 1 and "failed authentication" in lines[0] and "mac" in lines[0], slave[-1500:]
    assert "key" in lines[0]


def test_a_side_alone_says_nothing_arrived(tmp_path):
    port, peer_port = free_ports(2)
    env, _ = key_env()
    p = subprocess.run(side_cmd("master", port, peer_port, tmp_path / "m", duration=6), env=env,
                       capture_output=True, text=True, timeout=HANG)
    assert p.returncode == 0
    lines = [ln for ln in p.stderr.splitlines() if "no session after" in ln]
    assert len(lines) == 1 and "nothing at all arrived" in lines[0], p.stderr


def test_an_oversized_key_file_is_refused_with_one_line(tmp_path):
    f = tmp_path / "big.key"
    f.write_text(os.urandom(32).hex() + "\n" + "#" * (1 << 16))
    os.chmod(f, 0o600)
    port, peer_port = free_ports(2)
    cmd = side_cmd("slave", port, peer_port, tmp_path / "s", duration=1) + ["--key-file", str(f)]
    p = subprocess.run(cmd, env=insecure_env(), capture_output=True, text=True, timeout=HANG)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "--key-file" in lines[0] and "larger than 65536 bytes" in lines[0], p.stderr


def test_sighup_then_sigterm_exits_cleanly(tmp_path):
    """SIGHUP stops the run; SIGTERMs right behind it, while the side writes its logs and exits,
    must not kill it (exit 143 before): exit 0, complete logs, the first signal named."""
    port, peer_port = free_ports(2)
    out = tmp_path / "s"
    p = start(side_cmd("slave", port, peer_port, out, duration=30, progress=True), key_env()[0],
              tmp_path / "s.log")
    try:
        wait_for(lambda: (progress(out) or {}).get("elapsed", 0) >= 1.0, "the side to run", [p])
        p.send_signal(signal.SIGHUP)
        # SIGTERMs behind it until the process is gone: through its final write and its exit
        # (Python's finalization resets its handlers to the default: that was the 143)
        t_end = time.monotonic() + HANG
        while p.poll() is None and time.monotonic() < t_end:
            p.send_signal(signal.SIGTERM)
            time.sleep(0.02)
        code = finish(p)
    finally:
        stop_all([p])
    assert code == 0, (code, (tmp_path / "s.log").read_text())
    s = summary(out)
    assert s["aborted"] is True and s["reason"] == "stopped by SIGHUP"
    parse_csv(out / "servo.csv")
