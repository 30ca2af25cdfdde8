"""``--realtime`` (``pspm.runtime.realtime``): SCHED_FIFO, mlockall and a CPU of its own for the
servo loop, as far as the OS grants them; what it refuses is one line, and the loop goes on.

No time is asserted (the lateness figures are ``pspm bench --lateness``'s); the tests check what
was asked, granted, refused, reported and restored.  The refusal is real where the tests run as
root with ``setpriv`` (the side then runs without CAP_SYS_NICE and CAP_IPC_LOCK), and simulated
in-process everywhere.
"""
import errno
import json
import os
import shutil
import subprocess
import sys

import pytest
from conftest import run_cli

from pspm.runtime import realtime
from pspm.runtime.realtime import DEFAULT_PRIORITY, RealtimeScope
from pspm.runtime.teleop import free_ports

HOST = "127.0.0.1"
PY = [sys.executable, "-m", "pspm"]


def _state():
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0)


def test_scope_asks_reports_and_restores():
    """Whatever this host grants: the report matches the thread's state inside the scope, and
    leaving it restores the policy, the priority and the affinity."""
    before = _state()
    lines = []
    with RealtimeScope(priority=10, echo=lines.append) as g:
        policy, prio, cpus = _state()
        assert set(g) == {"sched_fifo", "priority", "mlockall", "cpu", "refused"}
        assert g["sched_fifo"] == (policy == os.SCHED_FIFO) and (g["priority"] == 10) == g["sched_fifo"]
        if g["sched_fifo"]:
            assert prio == 10
        assert (g["cpu"] is not None) == (cpus == {g["cpu"]})
        if g["cpu"] is not None:
            assert g["cpu"] == max(before[2])           # the last CPU allowed, by default
        assert all(k in ("sched_fifo", "mlockall", "cpu") for k in g["refused"])
        assert (len(lines) == 1) == bool(g["refused"])  # one line, only if something was refused
    assert _state() == before


def test_refusals_are_one_line_and_the_rest_is_granted(monkeypatch):
    def no(*a):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    class NoLock:
        def mlockall(self, flags):
            import ctypes
            ctypes.set_errno(errno.ENOMEM)
            return -1

        def munlockall(self):
            raise AssertionError("munlockall without a lock")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", no)
    monkeypatch.setattr(realtime, "_libc", NoLock)
    before = _state()
    lines = []
    scope = RealtimeScope(echo=lines.append)
    g = scope.enter()
    try:
        assert g["sched_fifo"] is False and g["priority"] is None and g["mlockall"] is False
        assert g["refused"] == {"sched_fifo": "Operation not permitted", "mlockall": "Cannot allocate memory"}
        assert g["cpu"] == max(before[2]) and os.sched_getaffinity(0) == {g["cpu"]}
        assert lines == [f"--realtime: refused SCHED_FIFO priority {DEFAULT_PRIORITY} (Operation not permitted); "
                         f"mlockall (Cannot allocate memory); granted CPU {g['cpu']}; going on without it"]
    finally:
        scope.restore()
    assert _state() == before
    monkeypatch.setattr(realtime.os, "sched_setaffinity", no)
    g = RealtimeScope(cpu=min(before[2])).enter()
    assert g["cpu"] is None and g["refused"]["cpu"] == "Operation not permitted"


@pytest.mark.parametrize("argv, msg", [
    (["--realtime", "--realtime-priority", "0"], "--realtime-priority: must be an integer in 1..99"),
    (["--realtime", "--realtime-priority", "100"], "--realtime-priority: must be an integer in 1..99"),
    (["--realtime", "--realtime-cpu", "4096"], "--realtime-cpu: must be a CPU this process may use"),
    (["--realtime-priority", "50"], "--realtime-priority, --realtime-cpu: only with --realtime"),
])
def test_bad_realtime_options_are_one_line_errors(argv, msg, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PSPM_KEY", "ab" * 32)
    out = tmp_path / "side"
    p1, p2 = free_ports(2)
    code = run_cli("side", "master", "teleop-demo", "--bind", f"{HOST}:{p1}", "--peer", f"{HOST}:{p2}",
                   "--out", out, "--duration", "1", *argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith(f"pspm: error: {msg}"), err
    assert not out.exists()
    if "--realtime-cpu" not in argv:
        code = run_cli("teleop", "teleop-demo", "--out", tmp_path / "pair", *argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and err[0].startswith("pspm: error: --realtime-priority"), err
        assert not (tmp_path / "pair").exists()


def _side(tmp_path, *pre):
    p1, p2 = free_ports(2)
    out = tmp_path / "side"
    env = dict(os.environ, PSPM_KEY="ab" * 32)
    r = subprocess.run([*pre, *PY, "side", "slave", "teleop-demo", "--bind", f"{HOST}:{p1}", "--peer", f"{HOST}:{p2}",
                        "--out", str(out), "--duration", "1", "--realtime"], capture_output=True, text=True, env=env,
                       timeout=120)
    return r, json.loads((out / "summary.json").read_text())["metrics"]


def test_side_reports_what_it_was_granted(tmp_path):
    r, m = _side(tmp_path)
    assert r.returncode == 0, r.stderr
    g = m["realtime"]
    lines = [q for q in r.stderr.splitlines() if "--realtime" in q]
    assert len(lines) == (1 if g["refused"] else 0), r.stderr
    if lines:
        assert lines[0].startswith("pspm side: --realtime: refused ") and lines[0].endswith("going on without it")
    assert m["ticks"] == 1001 and m["tick_lateness_p50"] is not None and m["tick_lateness_max"] >= 0


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None,
                    reason="needs root and setpriv to run a side without CAP_SYS_NICE and CAP_IPC_LOCK")
def test_side_refused_by_the_os_says_so_in_one_line_and_runs(tmp_path):
    """Without CAP_SYS_NICE (RLIMIT_RTPRIO 0) and CAP_IPC_LOCK (RLIMIT_MEMLOCK below the process):
    SCHED_FIFO and mlockall are refused, the CPU is granted, the side runs its whole duration."""
    r, m = _side(tmp_path, "setpriv", "--bounding-set", "-sys_nice,-ipc_lock", "--inh-caps", "-sys_nice,-ipc_lock")
    assert r.returncode == 0, r.stderr
    g = m["realtime"]
    assert g["sched_fifo"] is False and g["mlockall"] is False and g["cpu"] is not None
    assert set(g["refused"]) == {"sched_fifo", "mlockall"}
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pspm side: --realtime: refused SCHED_FIFO priority 80 ("), lines
    assert m["ticks"] == 1001 and summary_ok(tmp_path / "side")


def summary_ok(d):
    s = json.loads((d / "summary.json").read_text())
    return s["aborted"] is False
