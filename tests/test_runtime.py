"""The real networked runtime: ``pspm side`` / ``pspm relay`` / ``pspm teleop`` as processes on
loopback, with real UDP sockets, real signals and real timing.

End to end through the relay (delay, loss, duplication), a peer absent at start, a partition and
recovery, a peer killed and restarted (the survivor follows the new session), SIGTERM/SIGINT to a
side and to ``pspm teleop`` (no child left behind), a busy port, bad datagrams injected at a
running side; in-process: the bounded receive burst per tick, the peer resolved once, a side
stopped before its first tick.  The two-namespace test with kernel impairment is test_netns.py.

The host stalls up to ~100 ms at random: no test asserts wall-clock timing.  Every wait has a
timeout that only guards against a hang, and every run is a few seconds (``duration``).
"""
import csv
import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from wirepeer import Peer

from pspm.runtime import wire
from pspm.runtime.teleop import free_ports
from pspm.scenarios import resolve

HOST = "127.0.0.1"
HANG = 60.0            # [s] guard against a hung process only; never a timing assertion
PY = [sys.executable, "-m", "pspm"]
#: rejections a genuine run through the relay may show: its duplicated copies (data and hellos)
#: and the replies to hellos retried while an earlier one completed
GENUINE_REJECTS = {"duplicate", "hello_replay", "session"}


# -- helpers ----------------------------------------------------------------------------------
def key_env():
    """Environment with a fresh random key in PSPM_KEY (as ``pspm teleop`` passes it)."""
    key = os.urandom(32)
    return dict(os.environ, PSPM_KEY=key.hex(), PYTHONUNBUFFERED="1"), key


def insecure_env():
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("PSPM_KEY", None)
    return env


def side_cmd(role, bind, peer, out, *sets, scenario="teleop-demo", duration=None, progress=False,
             insecure=False):
    cmd = [*PY, "side", role, scenario, "--bind", f"{HOST}:{bind}", "--peer", f"{HOST}:{peer}", "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    if progress:
        cmd.append("--progress")
    if insecure:
        cmd.append("--insecure")
    return cmd


def start(cmd, env, log):
    """Popen with stdout and stderr to a log file (never a pipe nobody reads)."""
    with open(log, "wb") as fh:
        return subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT)


def finish(p, timeout=HANG):
    """Wait for p (killing it on a hang) and return its exit code."""
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        raise AssertionError(f"process {p.args[:5]} did not finish in {timeout} s") from None


def stop_all(procs):
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


def wait_for(cond, what, procs=()):
    """Poll cond() until true; fail on a hang or if one of procs died meanwhile."""
    t_end = time.monotonic() + HANG
    while not cond():
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{what}: process {p.args[:5]} exited early with {p.returncode}")
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


def progress(d):
    try:
        return json.loads((Path(d) / "progress.json").read_text())
    except (OSError, ValueError):
        return None


def read_table(path):
    """{column: array} of a CSV; asserts every row is complete and every value a finite float."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert header and all(header), f"{path}: bad header {header}"
    for i, r in enumerate(body):
        assert len(r) == len(header), f"{path}: row {i + 1} has {len(r)} fields, header {len(header)}"
    a = np.array(body, dtype=float).reshape(len(body), len(header))
    assert np.isfinite(a).all(), f"{path}: non-finite value"
    return {h: a[:, j] for j, h in enumerate(header)}


def read_table_nan(path):
    """{column: array} of a CSV whose values may be nan (packets.csv: t_arrival of a lost packet)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    a = np.array(rows[1:], dtype=float).reshape(len(rows) - 1, len(rows[0]))
    return {h: a[:, j] for j, h in enumerate(rows[0])}


def summary(d):
    return json.loads((Path(d) / "summary.json").read_text())


def check_verify(verify_run, d):
    r = verify_run(d)
    assert r.returncode == 0, f"verify_run.py {d} failed:\n{r.stdout}\n{r.stderr}"
    return r


def check_side_dir(d, side, *, tol=1e-9):
    """Checks of one side's run directory on its own (no peer logs): complete files, the energy
    identity E = E_prev + dEy + Dmin_prev - dP - dEx - dEd with dP from the logged positions, the
    chain of E and ybar from (E0, x(0)), 0 <= E <= Ebar, dEy, dEx, dEd >= 0, and servo rows showing
    the latest event's E and ybar with the control (2).  Returns (summary, servo, events)."""
    s = summary(d)
    assert s["side"] == side
    cfg = s["config"]
    sc = cfg[("master", "slave")[side - 1]]
    K, B, E0, Ebar = float(sc["K"]), float(sc["B"]), float(sc["E0"]), float(sc["Ebar"])
    sv, ev = read_table(Path(d) / "servo.csv"), read_table(Path(d) / "events.csv")
    assert s["metrics"]["ticks"] == len(sv["t"]) and s["metrics"]["events"] == len(ev["t"])
    assert np.all(ev["side"] == side)
    x, yb, ybp = ev["x"], ev["ybar"], ev["ybar_prev"]
    dP = 0.5 * K * ((x - yb) ** 2 - (x - ybp) ** 2)
    scale = max(1e-3, float(np.abs(ev["E_prev"]).max(initial=0)) + float(np.abs(ev["dEy"]).sum()))
    tolE = tol + 1e-6 * scale
    assert np.allclose(ev["dP"], dP, rtol=0, atol=tolE)
    ident = ev["E_prev"] + ev["dEy"] + ev["Dmin_prev"] - ev["dP"] - ev["dEx"] - ev["dEd"]
    assert np.abs(ev["E"] - ident).max(initial=0) <= tolE, "energy identity"
    assert ev["E"].min(initial=0) >= -tol and ev["E"].max(initial=0) <= Ebar + tolE
    for c in ("dEy", "dEx", "dEd"):
        assert ev[c].min(initial=0) >= -tol, c
    if len(ev["t"]):
        assert abs(ev["E_prev"][0] - E0) <= tolE and abs(ev["ybar_prev"][0] - sv[f"x{side}"][0]) <= tol
        assert np.abs(ev["E_prev"][1:] - ev["E"][:-1]).max(initial=0) <= tolE
        assert np.abs(ev["ybar_prev"][1:] - ev["ybar"][:-1]).max(initial=0) <= tol
        assert np.all(np.diff(ev["t"]) > 0)
    # servo rows: the latest event's E and ybar (a row at an event tick shows it after the event)
    idx = np.searchsorted(ev["t"], sv["t"] + 0.25 / cfg["servo_rate"], side="right") - 1
    E_ref = np.concatenate([[E0], ev["E"]])[idx + 1]
    yb_ref = np.concatenate([[sv[f"x{side}"][0]], ev["ybar"]])[idx + 1]
    assert np.abs(sv[f"E{side}"] - E_ref).max() <= tolE
    assert np.abs(sv[f"ybar{side}"] - yb_ref).max() <= tol
    tau = -B * sv[f"v{side}"] - K * (sv[f"x{side}"] - sv[f"ybar{side}"])
    assert np.abs(sv[f"tau{side}"] - tau).max() <= 1e-6
    return s, sv, ev


def side_passivity_excess(sv, ev, side, K):
    """max_t V(t) - V(0) - [port work + dEy credited - dEx - dEd given away], V = ke + 1/2 K (x -
    ybar)^2 + E: one side with the network as energy ports (the trapezoid of f.v; a margin for
    the zero-order hold is the caller's)."""
    t, x, v, f = sv["t"], sv[f"x{side}"], sv[f"v{side}"], sv[f"f{side}"]
    V = sv[f"ke{side}"] + 0.5 * K * (x - sv[f"ybar{side}"]) ** 2 + sv[f"E{side}"]
    p = f * v
    W = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])
    net = np.concatenate([[0.0], np.cumsum(ev["dEy"] - ev["dEx"] - ev["dEd"])])
    last = np.searchsorted(ev["t"], t + 1e-4, side="right")
    return float(np.max(V - V[0] - W - net[last]))


def teleop(out, *args, timeout=HANG + 60):
    """``pspm teleop`` as a subprocess (the real command line); returns CompletedProcess."""
    r = subprocess.run([*PY, "teleop", *map(str, args), "--out", str(out)], check=False,
                       capture_output=True, text=True, timeout=timeout, env=insecure_env())
    assert r.returncode == 0, f"pspm teleop failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


# -- 1. end to end through the relay ------------------------------------------------------------
E2E = {
    # the scenario's own channel: uniform 50..250 ms, loss 0.1, duplicate 0.1
    "scenario-channel": ("duration=6",),
    "wide-delay-lossy": ("duration=5", 'network.delay.kind="uniform"', "network.delay.min=0.1",
                         "network.delay.max=0.3", "network.loss=0.2", "network.duplicate=0.3"),
}
#: extra pspm teleop options of a variant
E2E_ARGS = {"wide-delay-lossy": ("--realtime",)}


@pytest.mark.parametrize("variant", sorted(E2E))
def test_teleop_end_to_end_through_the_relay(variant, tmp_path, verify_run):
    sets = E2E[variant]
    out = tmp_path / "run"
    r = teleop(out, "teleop-demo", *[a for s in sets for a in ("--set", s)], *E2E_ARGS.get(variant, ()))
    assert "passivity margin" in r.stdout and "servo period p50/p99/max" in r.stdout
    assert all(f"loss {d}: " in r.stdout for d in ("1->2", "2->1")) and "the relay dropped" in r.stdout
    for p in ("master", "slave", "summary.json", "figure.png", "master/servo.csv", "slave/events.csv"):
        assert (out / p).exists(), p
    check_verify(verify_run, out)
    cfg = resolve("teleop-demo", sets)
    pair = summary(out)
    assert pair["layout"] == "per-side" and pair["config"] == cfg
    m = {name: summary(out / name)["metrics"] for name in ("master", "slave")}
    for name, s in m.items():
        assert summary(out / name)["config"] == cfg
        for k in ("servo_period_p50", "servo_period_p99", "servo_period_max"):
            assert math.isfinite(s[k]) and s[k] > 0, (name, k)
        assert s["servo_period_p50"] <= s["servo_period_p99"] <= s["servo_period_max"]
        assert isinstance(s["deadline_misses"], int) and s["deadline_misses"] >= 0
        for k in ("one_way_delay_mean", "one_way_delay_p50", "one_way_delay_p99", "one_way_delay_max"):
            assert s[k] is not None and math.isfinite(s[k]) and s[k] > 0, (name, k)
        assert s["one_way_delay_p50"] <= s["one_way_delay_p99"] <= s["one_way_delay_max"]
        dec, rec = s["decode"], s["receiver"]
        assert set(dec) == set(wire.OUTCOMES)
        # nobody else sends: no rejection but the relay's duplicates (the replay window's)
        assert dec["ok"] > 0 and all(dec[k] == 0 for k in wire.REASONS if k not in GENUINE_REJECTS), dec
        assert dec["duplicate"] > 0 and dec["handshake"] >= 1, dec
        # each decoded datagram is judged once (accepted or stale); the last few may still be
        # held for causality when the run ends
        judged = rec["accepted"] + rec["stale"] + rec["duplicates"]
        assert 0.9 * dec["ok"] <= judged <= dec["ok"], (judged, dec["ok"])
        assert rec["accepted"] > 0 and rec["duplicates"] == 0, rec
        assert rec["sessions_followed"] == 1 and rec["restarts"] == 0
        assert s["transport"]["sessions"] == 1 and s["ledger"]["violations"] == 0
        assert s["ledger"]["credited_J"] <= s["ledger"]["carried_J"] + 1e-12
        assert summary(out / name)["aborted"] is False
        assert s["energy_received"] <= rec["credited_J"] + 1e-12
        assert s["tick_lateness_p50"] <= s["tick_lateness_p99"] <= s["tick_lateness_max"]
        assert s["watchdog"] == pytest.approx(2e-3) and s["watchdog_cuts"] == 0    # simulated time: never cut
        g = s["realtime"]
        if "--realtime" not in E2E_ARGS.get(variant, ()):
            assert g is None
        else:          # asked for: the summary says what was granted, teleop printed it
            assert set(g) == {"sched_fifo", "priority", "mlockall", "cpu", "refused"}
            assert f"{name}: --realtime granted" in r.stdout
    if "--realtime" in E2E_ARGS.get(variant, ()):
        cpus = [m[n]["realtime"]["cpu"] for n in ("master", "slave")]
        if None not in cpus and len(os.sched_getaffinity(0)) >= 2:
            assert cpus[0] != cpus[1], cpus                 # a CPU each
    # energy credited by a side <= energy the other side sent
    for rcv, snd in (("slave", "master"), ("master", "slave")):
        assert m[rcv]["energy_received"] <= m[snd]["energy_sent"] + 1e-12, (rcv, snd)
        assert m[rcv]["receiver"]["credited_J"] <= m[snd]["energy_sent"] + 1e-12, (rcv, snd)
    # the relay saw and impaired both directions
    rel = pair["relay"]["stats"]
    for d in ("1->2", "2->1"):
        assert rel[d]["received"] > 0 and rel[d]["duplicated"] > 0 and rel[d]["lost"] > 0, rel
    check_packets_and_loss(out, cfg, pair, m)


def check_packets_and_loss(out, cfg, pair, m):
    """DIR/packets.csv against the sides' own counts, and the pair's loss figures (distinct
    sequence numbers) against the relay's drop count: the relay dropped no more than the sides
    lost, and every packet lost beyond it was one no running receiver could take (sent before
    the receiver's first tick or within the longest delay of its last, or refused by the kernel
    while the receiver was not bound yet: the relay's ``errors``)."""
    pk = read_table_nan(out / "packets.csv")
    assert list(pk) == ["side", "seq", "t_send", "dE", "arrivals", "t_arrival"]
    rel = pair["relay"]["stats"]
    for d, (snd, rcv) in (("1->2", ("master", "slave")), ("2->1", ("slave", "master"))):
        side = 1 if snd == "master" else 2
        sel = pk["side"] == side
        arr, t_send, t_arr = pk["arrivals"][sel], pk["t_send"][sel], pk["t_arrival"][sel]
        ms, mr = m[snd], m[rcv]
        # one row per packet the sender's loop emitted, in send order
        assert sel.sum() == ms["packets_sent"] + ms["packets_unsent"]
        assert np.all(pk["seq"][sel] == np.arange(sel.sum())) and np.all(np.diff(t_send) > 0)
        assert np.all(np.isnan(t_arr) == (arr == 0)) and np.all(t_arr[arr > 0] >= t_send[arr > 0])
        # the receiver opened each delivered packet once (one session), the rest were the relay's copies
        net = pair["metrics"]["network"][d]
        assert net["arrived"] == (arr > 0).sum() == mr["decode"]["ok"]
        # one row per packet received (issue 23: copies are counted, never logged)
        assert np.all(arr <= 1)
        assert net["duplicates"] == mr["decode"]["duplicate"] == mr["copies_received"]
        assert net["foreign"] == 0 and mr["duplicates_foreign"] == 0
        assert net["duplicates"] <= rel[d]["duplicated"]
        assert net["lost"] == ms["packets_sent"] - (arr > 0).sum()
        # against the relay's own count
        r = net["relay"]
        assert r["dropped"] == rel[d]["data_dropped"]
        assert ms["packets_sent"] - ms["send_errors"] <= r["data"] <= ms["packets_sent"]
        sv = read_table(out / rcv / "servo.csv")
        outside = (t_send < sv["t"][0]) | (t_send > sv["t"][-1] - cfg["network"]["delay"]["max"] - 0.05)
        sent = np.arange(sel.sum()) >= ms["packets_unsent"]        # the first packets had no session yet
        # (a copy the kernel refused, its receiver not bound yet, is an ``errors`` of either direction:
        # the refusal surfaces on the socket's next send or receive)
        refused = rel["1->2"]["errors"] + rel["2->1"]["errors"]
        assert r["dropped"] <= net["lost"] <= r["dropped"] + (outside & sent).sum() + refused, (d, net)



# -- 1'. loss figures against the relay's own count --------------------------------------------
def test_lost_packets_equal_the_relays_drops(tmp_path):
    """Relay, slave and master as ``pspm teleop`` starts them, but the slave outlives the master
    by more than the longest delay: every copy of the master's packets that the relay queued
    reaches a running slave, so the master's packets lost (distinct sequence numbers sent and
    never delivered, from the two sides' packet logs) are exactly the data datagrams the relay
    dropped (none of their copies queued), duplicates notwithstanding.  The other direction
    loses, beyond the relay's drops, only what it sent after the master stopped."""
    from pspm.runtime.teleop import network_figures

    sets = ("network.loss=0.2", "network.duplicate=0.3")
    p_master, p_slave, r_master, r_slave = free_ports(4)
    env, _ = key_env()
    args = [a for s in sets for a in ("--set", s)]
    relay = [*PY, "relay", "--config", "teleop-demo", *args, "--listen-master", f"{HOST}:{r_master}",
             "--listen-slave", f"{HOST}:{r_slave}", "--master", f"{HOST}:{p_master}", "--slave",
             f"{HOST}:{p_slave}", "--stats", str(tmp_path / "relay.json")]
    procs = []
    try:
        procs.append(start(relay, env, tmp_path / "relay.log"))
        slave = start(side_cmd("slave", p_slave, r_slave, tmp_path / "slave", *sets, duration=60, progress=True),
                      env, tmp_path / "slave.log")
        procs.append(slave)
        master = start(side_cmd("master", p_master, r_master, tmp_path / "master", *sets, duration=2.5), env,
                       tmp_path / "master.log")
        procs.append(master)
        assert finish(master) == 0, (tmp_path / "master.log").read_text()
        # the slave runs on for a whole second more than the longest one-way delay (0.25 s)
        t_end = progress(tmp_path / "slave")["elapsed"] + 1.25
        wait_for(lambda: (progress(tmp_path / "slave") or {}).get("elapsed", 0) >= t_end, "the slave", [slave])
        slave.send_signal(signal.SIGTERM)
        assert finish(slave) == 0, (tmp_path / "slave.log").read_text()
        procs[0].send_signal(signal.SIGTERM)
        assert finish(procs[0]) == 0, (tmp_path / "relay.log").read_text()
    finally:
        stop_all(procs)
    summ = [summary(tmp_path / n) for n in ("master", "slave")]
    net, pk = network_figures(tmp_path, summ)
    rel = json.loads((tmp_path / "relay.json").read_text())["stats"]
    d = net["1->2"]
    assert rel["1->2"]["duplicated"] > 0 and d["duplicates"] > 0
    # (a floor that packets flowed, not a rate: 2.5 s at 5 ms sends ~500, ~250 on a host at half speed)
    assert d["sent"] == summ[0]["metrics"]["packets_sent"] == rel["1->2"]["data"] > 100
    assert d["lost"] == d["sent"] - d["arrived"] == rel["1->2"]["data_dropped"] == d["relay"]["dropped"] > 0, (d, rel)
    # what decode-ok counting would say is the same here (the replay window drops every copy)
    assert d["lost"] == d["sent"] - summ[1]["metrics"]["decode"]["ok"]
    # 2->1: the slave's packets after the master stopped are lost on top of the relay's drops
    u = net["2->1"]
    t_stop = read_table(tmp_path / "master" / "servo.csv")["t"][-1]
    late = int(((pk["side"] == 2) & (pk["t_send"] > t_stop - 0.3)).sum())
    assert u["relay"]["dropped"] <= u["lost"] <= u["relay"]["dropped"] + late, (u, late)
    assert late > 100


# -- 2. peer absent at start --------------------------------------------------------------------
def test_peer_absent_robot_holds_still_and_passive(tmp_path, verify_run):
    """No peer ever answers: the slave (at rest, wall-free at x0 = -5 cm, the wall at 0) keeps
    ybar = x(0), x, v and tau still and E = E0; the master, moved by the operator script, keeps
    ybar = x(0) and E = E0 and creates no energy.  The slave runs insecure on loopback, the master
    with a key in PSPM_KEY."""
    p_s, p_m, nobody_s, nobody_m = free_ports(4)
    env_k, _ = key_env()
    procs = [start(side_cmd("slave", p_s, nobody_s, tmp_path / "slave", insecure=True, duration=2),
                   insecure_env(), tmp_path / "slave.log"),
             start(side_cmd("master", p_m, nobody_m, tmp_path / "master", duration=2.5), env_k,
                   tmp_path / "master.log")]
    try:
        codes = [finish(p) for p in procs]
    finally:
        stop_all(procs)
    assert codes == [0, 0], [(tmp_path / f).read_text() for f in ("slave.log", "master.log")]
    cfg = resolve("teleop-demo")
    for side, name in ((2, "slave"), (1, "master")):
        d = tmp_path / name
        s, sv, ev = check_side_dir(d, side)
        m = s["metrics"]
        assert m["decode"]["ok"] == 0 and m["receiver"]["accepted"] == 0
        # no handshake, no session: the master sends hellos, nobody sends data
        assert m["packets_sent"] == 0 and m["packets_unsent"] > 0 and m["transport"]["sessions"] == 0
        assert m["handshake_datagrams_sent"] > (0 if name == "master" else -1)
        assert m["energy_received"] == 0.0 and m["energy_sent"] == 0.0
        x0, E0 = float(cfg[name]["x0"]), float(cfg[name]["E0"])
        # no packet: no set-position event; only charge events (the held control's leak when
        # the robot starts to move, ~1e-17 J), at y = ybar(0) = x(0)
        assert np.all(ev["charge"] > 0) and np.all(ev["y"] == x0) and np.all(ev["ybar"] == x0)
        assert sv[f"x{side}"][0] == x0
        assert np.all(sv[f"ybar{side}"] == x0) and np.all(sv[f"y{side}"] == x0)      # ybar = x(0)
        # E = E0 less the charges paid
        assert np.all(sv[f"E{side}"] <= E0) and E0 - sv[f"E{side}"].min() <= ev["charge"].sum() + 1e-18
        K = float(cfg[name]["K"])
        V = sv[f"ke{side}"] + 0.5 * K * (sv[f"x{side}"] - x0) ** 2 + E0
        # no energy made (1 mJ: the zero-order hold's and the trapezoid's share, as verify_run.py)
        assert side_passivity_excess(sv, ev, side, K) <= 1e-3 + 0.02 * V.max()
    sv = read_table(tmp_path / "slave" / "servo.csv")
    for c in ("x2", "v2", "tau2", "f2"):
        assert np.all(sv[c] == sv[c][0]), c                # the wall-free slave at rest stays still
    assert np.all(sv["v2"] == 0.0) and np.all(sv["ke2"] == 0.0)
    sv = read_table(tmp_path / "master" / "servo.csv")
    assert np.ptp(sv["x1"]) > 1e-3                         # the operator did move the master
    # the two (unrelated) sides laid out per side: every per-side check of the checker applies
    check_verify(verify_run, tmp_path)


# -- 3. partition and recovery --------------------------------------------------------------------
#: the master moves 35 mm in free space (the slave's wall is at 0) from 0.5 s to 7 s of its own
#: clock, then the operator holds it at -15 mm until the end (10 s).  No IIR, so that the slave's
#: PSPM events (one per accepted packet) show the partition as a gap.
PARTITION_SETS = ("duration=10", "pspm.iir=false",
                  ('operator.phases=[{until=0.5, kind="release"}, {until=7.0, kind="move", target=-0.015}, '
                   '{until=10.0, kind="hold"}]'))
#: the relay's window [s after its first datagram: teleop passes --partition-from first].  The
#: master starts up to ~2 s after the slave (imports and warm-up on a loaded host); 4-6 s lands
#: mid-run, while the master moves, whatever that lag.
PARTITION = "4:6"


def test_partition_then_recovery(tmp_path, verify_run):
    out = tmp_path / "run"
    teleop(out, "teleop-demo", "--partition", PARTITION, *[a for s in PARTITION_SETS for a in ("--set", s)],
           "--no-plot")
    # both sides passive throughout (each with the energy it received and sent as ports)
    check_verify(verify_run, out)
    pair = summary(out)
    rel = pair["relay"]["stats"]
    # the relay dropped both directions for a good part of its window (200 datagrams/s each)
    for d in ("1->2", "2->1"):
        assert rel[d]["partitioned"] >= 100, rel
    _, sv1, _ = check_side_dir(out / "master", 1)
    _, sv2, ev2 = check_side_dir(out / "slave", 2)
    # the partition as the slave saw it: the longest pause of its events (one per accepted packet)
    gaps = np.diff(ev2["t"])
    i = int(np.argmax(gaps))
    ta, tb = ev2["t"][i], ev2["t"][i + 1]
    assert tb - ta >= 1.0, (f"no partition visible in the slave's events (longest gap {tb - ta:.3f} s at "
                            f"{ta - sv2['t'][0]:.3f} s): did the sides start more than 4 s after the relay?")
    assert tb < sv2["t"][-1] - 3.0, "the partition must end well before the run"
    # the master moved meanwhile (a partition that changes nothing proves nothing) ...
    x1a, x1b = np.interp([ta, tb], sv1["t"], sv1["x1"])
    assert abs(x1b - x1a) > 5e-3
    # ... and the slave's PSPM took the master's positions again after the partition
    assert len(ev2["t"][ev2["t"] > tb]) > 50
    # coordination recovered: at the end both sides are at the operator's hold position.  The
    # bound is physical: after the 3 s hold, in free space (no wall, viscous friction only) the
    # only equilibrium is x1 = x2 = hold; the master is held 3x stiffer by the operator (300 N/m)
    # than by its coupling (100 N/m), so each round trip (<= 0.5 s) shrinks |x1 - x2| by 4x and
    # the slave (m 0.6 kg, K 50 N/m, B 5.5 N s/m: decay time 0.22 s) settles within each; PSPM
    # would need only 1/2 K (5 mm)^2 <= 1.3 mJ (of Ebar = 30 mJ) to move a set-position by 5 mm.
    t_end = min(sv1["t"][-1], sv2["t"][-1])
    x1e, x2e = np.interp(t_end, sv1["t"], sv1["x1"]), np.interp(t_end, sv2["t"], sv2["x2"])
    assert abs(x1e - x2e) < 5e-3, (x1e, x2e)
    assert abs(x1e + 0.015) < 5e-3 and abs(x2e + 0.015) < 5e-3, (x1e, x2e)


# -- 4. peer killed and restarted -------------------------------------------------------------------
def test_master_killed_and_restarted_slave_follows_new_session(tmp_path, verify_run):
    """relay + slave + master by hand (as ``pspm teleop`` starts them); SIGKILL the master while
    it runs, start a new master (a new session id) on the same ports: the slave follows it, keeps
    running and writes complete logs that pass the one-side checks."""
    p_master, p_slave, r_master, r_slave = free_ports(4)
    env, _ = key_env()
    scenario_sets = ("network.delay.min=0.02", "network.delay.max=0.06")
    sets = [a for s in scenario_sets for a in ("--set", s)]
    relay = [*PY, "relay", "--config", "teleop-demo", *sets, "--listen-master", f"{HOST}:{r_master}",
             "--listen-slave", f"{HOST}:{r_slave}", "--master", f"{HOST}:{p_master}", "--slave",
             f"{HOST}:{p_slave}", "--stats", str(tmp_path / "relay.json")]
    procs = []
    try:
        procs.append(start(relay, env, tmp_path / "relay.log"))
        slave = start(side_cmd("slave", p_slave, r_slave, tmp_path / "slave", *scenario_sets, duration=120,
                               progress=True), env, tmp_path / "slave.log")
        procs.append(slave)
        m1 = start(side_cmd("master", p_master, r_master, tmp_path / "master1", *scenario_sets, duration=120,
                            progress=True), env, tmp_path / "master1.log")
        procs.append(m1)
        # the first master runs and the slave takes its packets
        wait_for(lambda: (progress(tmp_path / "master1") or {}).get("elapsed", 0) >= 1.5
                 and (progress(tmp_path / "slave") or {}).get("accepted", 0) > 20, "the first master", procs)
        m1.send_signal(signal.SIGKILL)
        assert finish(m1) == -signal.SIGKILL
        # it died without a last write: its summary is the one written at the start (issue 23)
        s1 = summary(tmp_path / "master1")
        assert s1["aborted"] is True and s1["reason"].startswith("not finished")
        accepted_before = progress(tmp_path / "slave")["accepted"]
        m2 = start(side_cmd("master", p_master, r_master, tmp_path / "master2", *scenario_sets, duration=3,
                            progress=True), env, tmp_path / "master2.log")
        procs.append(m2)
        assert finish(m2) == 0, (tmp_path / "master2.log").read_text()
        assert slave.poll() is None, "the slave must survive its peer's death"
        assert progress(tmp_path / "slave")["accepted"] > accepted_before + 20
        slave.send_signal(signal.SIGTERM)
        assert finish(slave) == 0, (tmp_path / "slave.log").read_text()
        procs[0].send_signal(signal.SIGTERM)
        assert finish(procs[0]) == 0, (tmp_path / "relay.log").read_text()
    finally:
        stop_all(procs)
    s, _, ev = check_side_dir(tmp_path / "slave", 2)
    m = s["metrics"]
    rec = m["receiver"]
    assert rec["sessions_followed"] >= 2 and rec["restarts"] >= 1, rec
    assert summary(tmp_path / "master2")["metrics"]["receiver"]["sessions_followed"] == 1
    assert m["session"] != summary(tmp_path / "master2")["metrics"]["session"]
    assert m["decode"]["ok"] > 0 and all(m["decode"][k] == 0 for k in wire.REASONS if k not in GENUINE_REJECTS)
    # the restart was a new handshake: the slave's second session is the second master's
    assert m["transport"]["sessions"] >= 2
    assert m["transport"]["session"] == summary(tmp_path / "master2")["metrics"]["transport"]["session"]
    # the slave ran through both masters' lives: its events span the kill
    m2_t0 = read_table(tmp_path / "master2" / "servo.csv")["t"][0]
    assert ev["t"][0] < m2_t0 - 1.0 and ev["t"][-1] > m2_t0 + 1.0
    # the slave and the second master as a per-side pair: every check but shuffle applies
    # (shuffle compares the slave's credit with what the logged master sent, but the slave also
    # credited what the killed master sent, which no log holds); their configs agree
    pair = tmp_path / "pair"
    pair.mkdir()
    (pair / "slave").symlink_to(tmp_path / "slave")
    (pair / "master").symlink_to(tmp_path / "master2")
    r = verify_run(pair, "--json")
    res = json.loads(r.stdout)
    bad = [c for c in res["checks"] if c["name"] != "shuffle" and c["status"] != "pass"]
    assert not bad, r.stdout
    # energy: the slave credited at most what the two masters sent (the first one's by its
    # packets: the slave's credit after the second master started is bounded by the latter)
    m2 = summary(tmp_path / "master2")["metrics"]
    credited_after = ev["dEy"][ev["t"] > m2_t0].sum()
    assert credited_after <= m2["energy_sent"] + 1e-12


# -- 5. SIGTERM / SIGINT ----------------------------------------------------------------------------
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_stops_a_running_side_cleanly(sig, tmp_path):
    """A side stopped by a signal mid-run: exit 0, complete logs and summary, socket released."""
    port, peer = free_ports(2)
    env, key = key_env()
    out = tmp_path / "side"
    p = start(side_cmd("master", port, peer, out, duration=120, progress=True), env, tmp_path / "side.log")
    # a peer (the slave's end of the handshake) so that the side both sends and receives while it
    # is stopped
    peer_ = Peer(peer, port, key, initiator=False)
    try:
        wait_for(lambda: (progress(out) or {}).get("elapsed", 0) >= 1.0, "the side to run", [p])
        peer_.handshake()                                # it does send to its peer
        peer_.send((-0.05,), 0.0)
        wait_for(lambda: (progress(out) or {}).get("arrived", 0) >= 1, "the side to take a packet", [p])
        p.send_signal(sig)
        code = finish(p)
    finally:
        stop_all([p])
        peer_.close()
    assert code == 0, (tmp_path / "side.log").read_text()
    summ, sv, _ = check_side_dir(out, 1)
    m = summ["metrics"]
    assert 1000 <= m["ticks"] < 120000                 # stopped mid-run, after >= 1 s of ticks
    assert np.all(np.diff(sv["t"]) > 0)
    assert m["decode"]["ok"] == 1 and m["receiver"]["accepted"] == 1
    assert summ["aborted"] is True and summ["reason"] == f"stopped by {sig.name}"
    # the socket is closed: the port can be bound again at once
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, port))


# -- 6. a second process on the same port -----------------------------------------------------------
def test_busy_port_is_a_clear_error(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind((HOST, 0))
        port = busy.getsockname()[1]
        peer = free_ports(1)[0]
        r = subprocess.run(side_cmd("slave", port, peer, tmp_path / "out", insecure=True, duration=1),
                           check=False, capture_output=True, text=True, timeout=HANG, env=insecure_env())
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("pspm: error:") and f"{HOST}:{port}" in lines[0], lines
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()             # nothing written


# -- 7. bad datagrams at a running side -------------------------------------------------------------
def test_bad_datagrams_are_counted_by_reason_and_credit_nothing(tmp_path):
    """An injector is the slave's only peer and a key holder (it plays the master): garbage,
    forgeries, replays, reflections and out-of-range packets (each reason of wire format 3) sent
    while the slave runs are dropped and counted by reason; the slave keeps running (it takes
    the good packets) and credits no energy but what the good ones carried (none)."""
    from pspm.runtime.session import Transport

    port, inj_port = free_ports(2)
    env, key = key_env()
    cfg = resolve("teleop-demo")
    x0 = float(cfg["slave"]["x0"])
    out = tmp_path / "slave"
    p = start(side_cmd("slave", port, inj_port, out, duration=4, progress=True), env, tmp_path / "slave.log")
    rng = np.random.default_rng(4)
    size = wire.data_size(1)
    sent = {r: 0 for r in wire.REASONS}
    inj = Peer(inj_port, port, key, initiator=True)
    try:
        inj.handshake("the slave to answer the hello")
        hello = inj.sent[0]
        good = inj.send((x0,), 0.0)                               # confirms the session: "ok"
        sid = inj.t.session

        def send(data, reason):
            inj.send_raw(data)
            sent[reason] += 1
            time.sleep(0.002)                                     # paced: never fill the queue

        for n in (0, 1, 7, 15):                                   # random bytes, too short
            send(rng.bytes(n), "short")
        for _ in range(5):                                        # random bytes of the right size
            send(rng.bytes(size), "magic")
        send(good[:-1], "short")                                  # truncated: tag cut
        send(good[:40], "short")
        send(good + b"\0", "long")
        send(b"PSPM" + bytes(rng.integers(0, 256, 4000, np.uint8)), "version")   # 4000: cut at 2048
        for at, value, reason in ((4, 1, "version"), (5, 9, "type"), (6, 3, "dof"), (7, 1, "reserved")):
            bad = bytearray(good)
            bad[at] = value
            send(bad, reason)
        send(good, "duplicate")                                   # a replay
        send(wire.header(wire.DATA, 1, sid ^ 1) + good[16:], "session")         # an unknown session
        send(wire.header(wire.REPLY, 1, sid) + rng.bytes(64), "role")           # a reply to the slave
        send(hello, "hello_replay")                               # the recorded hello
        other = Transport(os.urandom(32), initiator=True, prologue=wire.prologue(cfg), dof=1)
        send(other.poll(0.0)[0], "mac")                           # a hello under another key: its MAC
        other_cfg = wire.prologue(resolve("teleop-demo", ["slave.K=55"]))
        send(Transport(key, initiator=True, prologue=other_cfg, dof=1).poll(0.0)[0], "auth")   # another scenario
        bad = bytearray(inj.t.seal(time.monotonic(), (x0,), 0.01))
        bad[-20] ^= 0x01                                          # a bit of the ciphertext flipped
        send(bad, "auth")
        forged = wire.header(wire.DATA, 1, sid) + struct.pack("<Q", 10 ** 6) + rng.bytes(size - 24)
        send(forged, "auth")
        seal = lambda x, dE, t=None: inj.t.seal(time.monotonic() if t is None else t, x, dE)
        send(seal((x0,), 1e6), "dE_cap")                          # huge dE, right key
        send(seal((x0,), 10.0 * cfg["master"]["Ebar"] * 1.01), "dE_cap")
        send(seal((x0,), math.inf), "nonfinite")
        send(seal((x0,), math.nan), "nonfinite")
        send(seal((math.nan,), 0.0), "nonfinite")
        send(seal((x0,), -0.01), "negative_dE")
        send(seal((1e3,), 0.0), "range")                          # beyond runtime.x_limit
        send(seal((cfg["runtime"]["x_limit"] * 1.01,), 0.0), "range")
        send(seal((x0,), 0.0, t=1e12), "range")
        old = seal((x0,), 0.0)                                    # never sent until it is too old
        inj.t.live.next_seq += 5000
        # after all that the slave still takes a good packet (at its own position, no energy)
        last = inj.send((x0,), 0.0)
        send(old, "old")
        send(last, "duplicate")                                   # and its replay
        code = finish(p)
    finally:
        stop_all([p])
        inj.close()
    assert code == 0, (tmp_path / "slave.log").read_text()
    s, sv, ev = check_side_dir(out, 2)
    m = s["metrics"]
    dec = m["decode"]
    assert {r: dec[r] for r in wire.REASONS} == sent
    assert dec["ok"] == 2 and dec["handshake"] == 1
    rec = m["receiver"]
    assert rec["accepted"] == 2 and rec["sessions_followed"] == 1, rec
    # no energy from any of it
    assert m["energy_received"] == 0.0 and rec["credited_J"] == 0.0 and m["ledger"]["carried_J"] == 0.0
    assert np.all(ev["dEy"] == 0.0)
    assert sv["E2"].max() <= float(cfg["slave"]["E0"]) + 1e-12
    assert np.all(sv["x2"] == x0)


def session_pids(sid):
    """Live processes of session ``sid`` (from /proc: field 6 of /proc/PID/stat), zombies excluded."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()      # after "pid (comm) "
        if fields[0] != "Z" and int(fields[3]) == sid:
            pids.append(int(d.name))
    return pids


# -- 5'. SIGTERM / SIGINT to pspm teleop: the children stop cleanly, the pair is merged -----------
@pytest.mark.parametrize("how", ["SIGTERM-to-teleop", "SIGINT-to-group"])
def test_signal_to_teleop_stops_all_children_and_merges(how, tmp_path, verify_run):
    """``kill PID`` of a running ``pspm teleop`` (or Ctrl-C in its terminal: SIGINT to the whole
    process group): slave, master and relay all stop cleanly (none is left running), the run
    directory holds the shortened run and passes the checker, teleop exits 0."""
    out = tmp_path / "run"
    p = subprocess.Popen([*PY, "teleop", "teleop-demo", "--out", str(out), "--set", "duration=60", "--no-plot"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=insecure_env(),
                         start_new_session=True)
    try:
        wait_for(lambda: all((progress(out / r) or {}).get("elapsed", 0) >= 1.0 for r in ("master", "slave")),
                 "both sides to run", [p])
        if how == "SIGINT-to-group":
            os.killpg(p.pid, signal.SIGINT)
        else:
            p.send_signal(signal.SIGTERM)
        code = finish(p)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    # whatever happened, no child may be left behind (they are in teleop's session, each in a
    # process group of its own)
    leftovers = session_pids(p.pid)
    for pid in leftovers:
        os.kill(pid, signal.SIGKILL)
    assert not leftovers, f"processes left running: {leftovers}"
    assert code == 0
    for f in ("summary.json", "relay.json", "master/summary.json", "slave/summary.json"):
        assert (out / f).exists(), f
    for name, side in (("master", 1), ("slave", 2)):
        s, _, _ = check_side_dir(out / name, side)
        assert s["metrics"]["ticks"] < 60000               # stopped early
    check_verify(verify_run, out)
    rel = summary(out)["relay"]
    for addr in (rel["listen_master"], rel["listen_slave"]):   # the relay's sockets are closed
        host, _, port = addr.rpartition(":")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((host, int(port)))


# -- in-process: the side's socket handling -----------------------------------------------------------
def test_side_reads_a_bounded_burst_per_tick_and_resolves_its_peer_once():
    """A flood cannot hold the servo loop in receive (``BURST`` datagrams per tick at most, the
    rest on later ticks, none lost); a peer host name is resolved once, at start; the socket is
    connected to it, so datagrams from any other address never reach the side."""
    from pspm.runtime.side import BURST, Side

    cfg = resolve("teleop-demo")
    port = free_ports(1)[0]
    # a clock that stands still: the receive time budget never ends a burst here
    with Side(cfg, 2, bind=(HOST, 0), peer=("localhost", port), key=b"k" * 32, clock=lambda: 0.0) as side:
        assert side.peer == (HOST, port)
        addr = side.sock.getsockname()
        n = 3 * BURST + 5
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
            for i in range(n):
                stranger.sendto(b"stranger %d" % i, addr)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((HOST, port))
            for i in range(n):
                s.sendto(b"garbage %d" % i, addr)
        got = []
        t_end = time.monotonic() + HANG
        while sum(got) < n and time.monotonic() < t_end:
            before = side.decode_stats.received
            side._drain(0.0)
            got.append(side.decode_stats.received - before)
            if not got[-1]:
                time.sleep(0.01)
        assert sum(got) == n and max(got) == BURST
        assert side.decode_stats["short"] == n
        time.sleep(0.05)
        side._drain(0.0)
        assert side.decode_stats.received == n             # the stranger's never arrived


@pytest.mark.filterwarnings("ignore:loadtxt")          # read_csv of a header-only events.csv
def test_side_stopped_before_its_first_tick_still_logs_x0_and_the_pair_merges(tmp_path, verify_run):
    """A signal during start-up (warm-up) sets ``stop`` before the first tick: the side still runs
    tick 0, so its logs hold x(0) (the run contract), and ``pspm teleop`` can merge such a pair
    (it used to fail on empty servo logs when interrupted early)."""
    from pspm.analysis import compute_metrics
    from pspm.runtime.side import Side
    from pspm.runtime.teleop import merge

    cfg = resolve("teleop-demo")
    ports = free_ports(4)
    for side, name, (b, p) in ((1, "master", ports[:2]), (2, "slave", ports[2:])):
        with Side(cfg, side, bind=(HOST, b), peer=(HOST, p), key=b"k" * 32) as s:
            s.stop = True
            m = s.run()
            s.write(tmp_path / name, m)
        assert m["ticks"] == 1 and m["events"] == 0
        _, sv, _ = check_side_dir(tmp_path / name, side)
        assert sv[f"x{side}"][0] == float(cfg[name]["x0"])
    res, _ = merge(tmp_path, cfg)
    compute_metrics(res)
    check_verify(verify_run, tmp_path)
