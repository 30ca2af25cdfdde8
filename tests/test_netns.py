"""The two sides in two network namespaces joined by a veth pair, impaired in the kernel path.

``pspm side master`` runs in namespace A (10.200.0.1), ``pspm side slave`` in namespace B
(10.200.0.2), peer to peer over the veth pair (no relay), with a pre-shared key file.  The
network between them is impaired by the kernel, not by pspm:

- random drop: an nftables rule ``numgen random mod 100 < 20 drop`` (or, without ``nft``, an
  iptables ``-m statistic --mode random --probability 0.2 -j DROP`` rule) in namespace B, both
  directions;
- delay: an NFQUEUE rule in namespace A queues both directions to a small verdict-delaying
  daemon (this file run as a script, speaking nfnetlink_queue over a raw netlink socket: no
  library needed), which accepts each packet after a random delay.  This kernel has no netem.

Both sides exit 0 and ``verify_run.py`` passes on the per-side run directory.  The addresses
exist only inside the namespaces; the namespaces (and with them the veth pair and every rule) are
removed by the fixture's finalizer.  Skips, with the reason, where namespaces cannot be made:
not root, no ``ip``, no ``nft``/``iptables``, or a kernel that refuses.  In CI the tools come
from Debian: ``apt-get install -y iproute2 nftables iptables``.
"""
import heapq
import json
import math
import os
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import IN_CI

HANG = 90.0                  # [s] guard against a hung process only; never a timing assertion
ADDR_A, ADDR_B = "10.200.0.1", "10.200.0.2"
PORT_A, PORT_B = 9001, 9002  # inside the namespaces: nothing else is bound there
QUEUE = 7                    # NFQUEUE number (per namespace)
DROP_PERCENT = 20
DELAY = (0.02, 0.06)         # [s] uniform verdict delay of the NFQUEUE daemon
DURATION = 4.0               # [s] of each side's run
DEBIAN = "apt-get install -y iproute2 nftables iptables"


# -- the verdict-delaying NFQUEUE daemon (run as: python test_netns.py nfqueue QUEUE DMIN DMAX STATS)
NFNL_SUBSYS_QUEUE = 3
NFQNL_MSG_PACKET, NFQNL_MSG_VERDICT, NFQNL_MSG_CONFIG = 0, 1, 2
NFQA_PACKET_HDR, NFQA_VERDICT_HDR = 1, 2
NFQA_CFG_CMD, NFQA_CFG_PARAMS = 1, 2
NFQNL_CFG_CMD_BIND = 1
NFQNL_COPY_PACKET = 2
NLM_F_REQUEST, NLM_F_ACK = 1, 4
NLMSG_ERROR = 2
NF_ACCEPT = 1
NETLINK_NETFILTER = 12


def _nlattr(kind, payload):
    n = 4 + len(payload)
    return struct.pack("=HH", n, kind) + payload + b"\0" * (-n % 4)


def _nlmsg(msg_type, flags, seq, queue, attrs):
    body = struct.pack("=BBH", socket.AF_UNSPEC, 0, socket.htons(queue)) + attrs   # nfgenmsg
    return struct.pack("=IHHII", 16 + len(body), (NFNL_SUBSYS_QUEUE << 8) | msg_type, flags, seq, 0) + body


def _messages(buf):
    """(type, flags, payload after the nlmsghdr) of each netlink message in buf."""
    off = 0
    while off + 16 <= len(buf):
        n, kind, flags, _, _ = struct.unpack_from("=IHHII", buf, off)
        if n < 16:
            return
        yield kind, flags, buf[off + 16:off + n]
        off += (n + 3) & ~3


def _attrs(payload):
    off = 0
    while off + 4 <= len(payload):
        n, kind = struct.unpack_from("=HH", payload, off)
        if n < 4:
            return
        yield kind & 0x3FFF, payload[off + 4:off + n]
        off += (n + 3) & ~3


def nfqueue_delay_daemon(queue, dmin, dmax, stats_path, seed=0):
    """Bind NFQUEUE ``queue`` of this network namespace; accept every queued packet after a
    uniform random delay in [dmin, dmax] s; print "ready" once bound; on SIGTERM write the
    counts to ``stats_path`` (JSON) and exit 0."""
    rng = np.random.default_rng(seed)
    sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_NETFILTER)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind((0, 0))
    cmd = _nlattr(NFQA_CFG_CMD, struct.pack("!BxH", NFQNL_CFG_CMD_BIND, 0))
    params = _nlattr(NFQA_CFG_PARAMS, struct.pack("!IB", 64, NFQNL_COPY_PACKET))
    sock.send(_nlmsg(NFQNL_MSG_CONFIG, NLM_F_REQUEST | NLM_F_ACK, 1, queue, cmd + params))
    for kind, _, payload in _messages(sock.recv(65536)):
        if kind == NLMSG_ERROR and struct.unpack_from("=i", payload)[0] != 0:
            err = -struct.unpack_from("=i", payload)[0]
            raise OSError(err, f"NFQUEUE {queue} bind: {os.strerror(err)}")
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    stats = {"queued": 0, "accepted": 0, "overruns": 0, "delay_min": None, "delay_max": None}
    due = []                                     # heap of (time due, packet id)
    print("ready", flush=True)
    seq = 2
    while not stop:
        now = time.monotonic()
        while due and due[0][0] <= now:
            _, pid = heapq.heappop(due)
            seq += 1
            sock.send(_nlmsg(NFQNL_MSG_VERDICT, NLM_F_REQUEST, seq, queue,
                             _nlattr(NFQA_VERDICT_HDR, struct.pack("!II", NF_ACCEPT, pid))))
            stats["accepted"] += 1
        timeout = 0.05 if not due else max(0.0, due[0][0] - now)
        try:
            ready, _, _ = select.select([sock], [], [], timeout)
        except InterruptedError:
            continue
        if not ready:
            continue
        try:
            buf = sock.recv(1 << 16)
        except OSError:                          # ENOBUFS: the kernel dropped queue messages
            stats["overruns"] += 1
            continue
        now = time.monotonic()
        for kind, _, payload in _messages(buf):
            if kind != (NFNL_SUBSYS_QUEUE << 8) | NFQNL_MSG_PACKET:
                continue
            for akind, value in _attrs(payload[4:]):
                if akind == NFQA_PACKET_HDR:
                    d = float(rng.uniform(dmin, dmax))
                    heapq.heappush(due, (now + d, struct.unpack_from("!I", value)[0]))
                    stats["queued"] += 1
                    stats["delay_min"] = d if stats["delay_min"] is None else min(stats["delay_min"], d)
                    stats["delay_max"] = d if stats["delay_max"] is None else max(stats["delay_max"], d)
    for _, pid in due:                           # release what is still held
        sock.send(_nlmsg(NFQNL_MSG_VERDICT, NLM_F_REQUEST, 0, queue,
                         _nlattr(NFQA_VERDICT_HDR, struct.pack("!II", NF_ACCEPT, pid))))
    sock.close()
    Path(stats_path).write_text(json.dumps(stats))
    return 0


# -- namespaces ---------------------------------------------------------------------------------
def _run(*cmd, check=True):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=30, check=False)
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))}: exit {r.returncode}: {r.stderr.strip()}")
    return r


class Netns:
    """Two namespaces A, B joined by a veth pair; ``exec(ns, *cmd)`` runs a command in one."""

    def __init__(self):
        tag = f"{os.getpid() % 100000}"
        self.a, self.b = f"pspmA{tag}", f"pspmB{tag}"
        self.created = []
        self.nft_tables = set()

    def setup(self):
        for ns in (self.a, self.b):
            _run("ip", "netns", "add", ns)
            self.created.append(ns)
        va, vb = f"pva{self.a[5:]}", f"pvb{self.b[5:]}"        # <= 15 characters
        _run("ip", "link", "add", va, "netns", self.a, "type", "veth", "peer", "name", vb, "netns", self.b)
        for ns, dev, addr in ((self.a, va, ADDR_A), (self.b, vb, ADDR_B)):
            _run("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _run("ip", "-n", ns, "link", "set", dev, "up")
            _run("ip", "-n", ns, "link", "set", "lo", "up")

    def cleanup(self):
        for ns in self.created:
            for pid in _run("ip", "netns", "pids", ns, check=False).stdout.split():
                try:
                    os.kill(int(pid), signal.SIGKILL)      # only our processes live in our namespaces
                except (OSError, ValueError):
                    pass
            _run("ip", "netns", "del", ns, check=False)
        self.created = []

    def exec_cmd(self, ns, *cmd):
        return ["ip", "netns", "exec", ns, *map(str, cmd)]

    def rules(self, ns, rules):
        """Filter rules in namespace ns; each rule (hook 'input'|'output', match, action) with
        match ('dport'|'sport', port) and action ('drop', percent) or ('queue', number).  Random
        drop with nftables' numgen where ``nft`` exists, else iptables' statistic match; NFQUEUE
        with iptables where it exists (its NFQUEUE target works where nft's own ``queue``
        statement needs a module this kernel may lack), else nft."""
        for hook, (which, port), (action, arg) in rules:
            tool = ("nft" if shutil.which("nft") else "iptables") if action == "drop" else \
                ("iptables" if shutil.which("iptables") else "nft")
            if tool == "nft":
                base = ["ip", "netns", "exec", ns, "nft"]
                if ns not in self.nft_tables:
                    _run(*base, "add", "table", "inet", "pspmtest")
                    for h in ("input", "output"):
                        _run(*base, "add", "chain", "inet", "pspmtest", h,
                             f"{{ type filter hook {h} priority 0 ; policy accept ; }}")
                    self.nft_tables.add(ns)
                act = (["numgen", "random", "mod", "100", "<", str(arg), "counter", "drop"] if action == "drop"
                       else ["counter", "queue", "num", str(arg)])
                _run(*base, "add", "rule", "inet", "pspmtest", hook, "udp", which, str(port), *act)
            else:
                act = (["-m", "statistic", "--mode", "random", "--probability", f"{arg / 100:g}", "-j", "DROP"]
                       if action == "drop" else ["-j", "NFQUEUE", "--queue-num", str(arg)])
                _run("ip", "netns", "exec", ns, "iptables", "-A", hook.upper(), "-p", "udp", f"--{which}", str(port),
                     *act)


def _missing(why):
    """Skip, or with CI=true fail: CI installs the tools (.ci/run), so their absence is an error."""
    if IN_CI:
        pytest.fail(f"CI=true and {why}")
    pytest.skip(why)


@pytest.fixture
def netns():
    if sys.platform != "linux":
        pytest.skip("network namespaces are Linux only")
    if os.geteuid() != 0:
        _missing("network namespaces need root (ip netns add)")
    if not shutil.which("ip"):
        _missing(f"no `ip` (iproute2) on PATH; in CI: {DEBIAN}")
    if not (shutil.which("nft") or shutil.which("iptables")):
        _missing(f"neither `nft` nor `iptables` on PATH for the kernel-path impairment; in CI: {DEBIAN}")
    ns = Netns()
    try:
        ns.setup()
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        ns.cleanup()
        pytest.skip(f"cannot make network namespaces here: {exc}")
    try:
        yield ns
    finally:
        ns.cleanup()


def _side(ns, name, role, bind, peer, out, key_file):
    return ns.exec_cmd(name, sys.executable, "-m", "pspm", "side", role, "teleop-demo", "--bind", bind,
                       "--peer", peer, "--out", out, "--key-file", key_file, "--duration", DURATION)


def _finish(p, log):
    try:
        return p.wait(timeout=HANG)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        raise AssertionError(f"{p.args[:8]} hung; log:\n{Path(log).read_text()}") from None


def _run_pair(ns, tmp_path, verify_run):
    key_file = tmp_path / "key"
    key_file.write_text(os.urandom(32).hex() + "\n")
    os.chmod(key_file, 0o600)
    out = tmp_path / "run"
    cmds = {"slave": _side(ns, ns.b, "slave", f"{ADDR_B}:{PORT_B}", f"{ADDR_A}:{PORT_A}", out / "slave", key_file),
            "master": _side(ns, ns.a, "master", f"{ADDR_A}:{PORT_A}", f"{ADDR_B}:{PORT_B}", out / "master",
                            key_file)}
    procs, codes = {}, {}
    try:
        for role, cmd in cmds.items():
            with open(tmp_path / f"{role}.log", "wb") as fh:
                procs[role] = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
        for role, p in procs.items():
            codes[role] = _finish(p, tmp_path / f"{role}.log")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    assert codes == {"slave": 0, "master": 0}, {r: (tmp_path / f"{r}.log").read_text() for r in codes}
    r = verify_run(out)
    assert r.returncode == 0, f"verify_run.py failed:\n{r.stdout}\n{r.stderr}"
    m = {r_: json.loads((out / r_ / "summary.json").read_text())["metrics"] for r_ in ("master", "slave")}
    for rcv, snd in (("slave", "master"), ("master", "slave")):
        assert m[rcv]["receiver"]["accepted"] > 0, m[rcv]           # they did talk over the veth
        assert m[rcv]["energy_received"] <= m[snd]["energy_sent"] + 1e-12
        # no rejection but a reply to a hello retried (the kernel dropped one) after another completed
        assert all(v == 0 for k, v in m[rcv]["decode"].items() if k not in ("ok", "handshake", "session"))
        assert m[rcv]["decode"]["handshake"] >= 1 and m[rcv]["transport"]["sessions"] == 1
    return m


def _check_drop(m):
    """Each direction lost at least the kernel's DROP_PERCENT % of its datagrams (the lower end
    of a 5-sigma binomial band); more may be missing at the ends, sent while the other side was
    not yet or no longer bound (the two processes start and stop at slightly different times)."""
    for rcv, snd in (("slave", "master"), ("master", "slave")):
        n, got = m[snd]["packets_sent"], m[rcv]["decode"]["ok"]
        p = DROP_PERCENT / 100
        assert n - got >= n * p - 5 * math.sqrt(n * p * (1 - p)), (snd, rcv, n, got)


def test_sides_in_two_namespaces_with_kernel_random_drop(netns, tmp_path, verify_run):
    drop = ("drop", DROP_PERCENT)
    netns.rules(netns.b, [("output", ("dport", PORT_A), drop), ("input", ("sport", PORT_A), drop)])
    m = _run_pair(netns, tmp_path, verify_run)
    _check_drop(m)


def test_sides_in_two_namespaces_with_kernel_drop_and_nfqueue_delay(netns, tmp_path, verify_run):
    drop = ("drop", DROP_PERCENT)
    netns.rules(netns.b, [("output", ("dport", PORT_A), drop), ("input", ("sport", PORT_A), drop)])
    stats = tmp_path / "nfqueue.json"
    daemon = subprocess.Popen(netns.exec_cmd(netns.a, sys.executable, __file__, "nfqueue", QUEUE, *DELAY, stats),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([daemon.stdout], [], [], HANG)
        line = daemon.stdout.readline() if ready else ""
        if line.strip() != "ready":
            daemon.kill()
            _, err = daemon.communicate(timeout=HANG)
            pytest.skip(f"NFQUEUE unavailable in this kernel/namespace: {err.strip()[-300:] or line!r}")
        queue = ("queue", QUEUE)
        try:
            netns.rules(netns.a, [("output", ("dport", PORT_B), queue), ("input", ("sport", PORT_B), queue)])
        except RuntimeError as exc:
            pytest.skip(f"cannot add an NFQUEUE rule here: {exc}")
        m = _run_pair(netns, tmp_path, verify_run)
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(timeout=HANG) == 0, daemon.stderr.read()
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
    st = json.loads(stats.read_text())
    assert st["queued"] > 0 and st["accepted"] == st["queued"] and st["overruns"] == 0, st
    assert DELAY[0] <= st["delay_min"] <= st["delay_max"] <= DELAY[1]
    _check_drop(m)
    # the daemon held every datagram at least DELAY[0] between the two sides (a lower bound:
    # a host stall only adds to it), so the one-way delay the sides measured is above it
    for r_ in ("master", "slave"):
        assert m[r_]["one_way_delay_p50"] >= DELAY[0], m[r_]


if __name__ == "__main__":
    if sys.argv[1:2] == ["nfqueue"]:
        q, dmin, dmax, path = sys.argv[2:6]
        sys.exit(nfqueue_delay_daemon(int(q), float(dmin), float(dmax), path))
    sys.exit(f"usage: {sys.argv[0]} nfqueue QUEUE DMIN DMAX STATS")
