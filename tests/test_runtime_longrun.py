"""Issue 23 (the rest): a run of hours holds bounded memory, and its logs stay complete.

In process, on the dyadic fake clock of ``test_side_controller`` (the same readings, packets and
tick lengths fed twice): a side that streams its run directory (``Side.stream_to``, as ``pspm
side`` does) keeps at most ``EVENT_ROWS`` rows of the controller's event log in memory, however
long it runs, and its events.csv holds every event, row for row the text of the same run kept
whole in memory; the summary's counts and sums are the whole run's.  The same for the MuJoCo VE
side (its world scripted), whose servo.csv, events.csv and ve.csv are streamed too.

Sizes and counters are asserted, never a wall-clock time.
"""
import csv
import json
import signal

import numpy as np
import pytest
from conftest import IN_CI
from test_runtime import HANG, key_env, progress, side_cmd, start, stop_all, wait_for
from test_runtime_resilience import parse_csv
from test_side_controller import (
    TS,
    DyadicClock,
    ScriptedDevice,
    ScriptedWorld,
    _mj_cfg,
    cfg_of,
    connect,
    script,
    ve_script,
)
from test_side_loop import T0, FakeNet

import pspm.runtime.side as rs
from pspm.core import side as ctl
from pspm.runtime import wire
from pspm.runtime.session import Transport
from pspm.runtime.side import NO_SESSION_AFTER, Side
from pspm.runtime.teleop import free_ports
from pspm.sim.output import FMT, side_events_table

#: rows of the controller's log kept by the streamed runs below (small: the log starts over
#: thousands of times)
ROWS = 8


def events_text(side, e, n):
    """events.csv's rows as the stream formats them (``Side._open_logs``), from an event log."""
    cols, tab = side_events_table(side, e, n)
    fmts = ["%d" if c in ("side", "k") else "%.17g" if c == "t" else FMT for c in cols]
    fmt = ",".join(fmts)
    return cols, [(fmt % tuple(r)).split(",") for r in tab]


def read_rows(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


class Watch:
    """Called every tick (the device's or the world's hook): the largest controller log in
    memory and the most rows in it, over the run."""

    def __init__(self):
        self.side, self.cap, self.held, self.ve = None, 0, 0, 0

    def __call__(self, it):
        st = self.side.st
        self.cap = max(self.cap, len(st.evf), len(st.evx))
        self.held = max(self.held, int(st.fl[ctl.F_NEV]))
        self.ve = max(self.ve, len(getattr(self.side, "ve_rows", ())))


def device_run(cfg, n_ticks, seed, out=None):
    """The real-time slave on the fake clock for ``n_ticks`` (``test_side_controller``'s
    scripted readings and datagrams), streaming to ``out`` when given."""
    xs, vs, ds, ys, dEs, arrivals = script(n_ticks, seed)
    watch = Watch()
    fc = DyadicClock()
    s = Side(cfg, 2, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=bytes(range(32)), clock=fc.clock,
             sleep=fc.sleep, device=ScriptedDevice(xs, vs, ds, watch))
    peer, net = connect(s, cfg, fc)
    period = 5 * TS
    sealed = [peer.seal(T0 - 1.0 + q * period, tuple(float(v) for v in ys[q]), float(dEs[q])) for q in range(len(ys))]
    t_start = fc.now + 2.0 ** -30 * 4
    net.inbox += [(t_start + (tick - 0.5) * TS, sealed[q]) for tick, q in arrivals]    # one sort, not one each
    net.inbox.sort(key=lambda e: e[0])
    watch.side = s
    if out is not None:
        s.stream_to(out)
    with s:
        m = s.run(duration=(n_ticks - 1) * TS)
        if out is not None:
            s.write(out, m)
    return s, m, watch


def test_a_long_streamed_run_keeps_its_event_log_bounded_and_events_csv_complete(tmp_path, monkeypatch):
    """60 s of a 1024 Hz side (61,440 ticks, ~15,000 events): with the log streamed, the
    controller's arrays never hold more than ROWS + 1 rows (before: one row per event of the
    run, ~150 B each, grown by doubling); events.csv has every event, numbered 1..N, the text
    of the whole-in-memory run's rows; the summary's counts and energy sums are the run's."""
    monkeypatch.setattr(rs, "EVENT_ROWS", ROWS)
    cfg = cfg_of("pspm.iir=true", "duration=60", "slave.Ebar=2e-5", "slave.E0=1e-5")   # it overflows: dEx
    n_ticks = 60 * 1024
    s_mem, m_mem, w_mem = device_run(cfg, n_ticks, seed=3)
    s, m, w = device_run(cfg, n_ticks, seed=3, out=tmp_path / "slave")
    # the run kept whole in memory: one row per event, its arrays as long as the run's events
    ev = ctl.event_log(s_mem.st)
    n_ev = len(ev["t"])
    assert n_ev > 10_000 and w_mem.cap >= n_ev
    # streamed: bounded, every event counted
    assert w.cap <= ROWS + 1 and w.held <= ROWS, (w.cap, w.held)
    assert len(s.st.evf) <= ROWS + 1 and s.st.fl[ctl.F_NOLOG] == 0
    assert s.events.n == m["events"] == n_ev == m_mem["events"]
    assert len(s.servo.a) < 10_000 and m["ticks"] == m_mem["ticks"] == n_ticks
    cols, want = events_text(2, ev, cfg["dof"])
    head, rows = read_rows(tmp_path / "slave" / "events.csv")
    assert head == cols and len(rows) == n_ev
    assert [int(r[1]) for r in rows] == list(range(1, n_ev + 1))
    assert rows == want                          # every row, as the whole-in-memory run has it
    tot = s.event_totals()
    assert tot["events"] == n_ev
    for key, col in (("energy_sent", "dEx"), ("energy_received", "dEy"), ("energy_discarded", "dEd")):
        assert m[key] == pytest.approx(float(ev[col].sum()), rel=1e-12, abs=1e-18), key
        assert m[key] == pytest.approx(m_mem[key], rel=1e-12, abs=1e-18), key
        assert m[key] == pytest.approx(tot[col], rel=0, abs=0), key
    assert m["energy_sent"] > 0.0 and m["energy_received"] > 0.0


# -- the MuJoCo VE side --------------------------------------------------------------------------
def _need_mujoco():
    try:
        import mujoco  # noqa: F401
    except ImportError as exc:
        if IN_CI:
            pytest.fail(f"CI=true and mujoco is not importable: {exc}")
        pytest.skip(f"mujoco not importable: {exc}")


def ve_run(cfg, monkeypatch, seed, out=None, say=None):
    """The real-time MuJoCo VE side on the fake clock, its world scripted (``ScriptedWorld``),
    the device's datagrams arriving just before the update they are taken at; streaming to
    ``out`` when given."""
    from pspm.runtime import mujoco_side
    from pspm.sim.model import ve_intervals

    n_up = len(ve_intervals(cfg)[0])
    xs, vs, ds, ys, dEs, arrivals = ve_script(cfg, n_up, seed)
    watch = Watch()
    world = ScriptedWorld(xs, vs, ds, watch)
    monkeypatch.setattr(mujoco_side, "world_step", world)
    fc = DyadicClock()
    s = mujoco_side.MujocoVESide(cfg, 2, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=bytes(range(32)),
                                 clock=fc.clock, sleep=fc.sleep)
    s.say = say
    peer, net = connect(s, cfg, fc)
    _, T = ve_intervals(cfg)
    t_up = fc.now + np.concatenate([[0.0], np.cumsum(T)])
    sealed = [peer.seal(T0 - 1.0 + q * 0.005, tuple(float(v) for v in ys[q]), float(dEs[q])) for q in range(len(ys))]
    for k, q in arrivals:
        net.deliver(t_up[k] - 1e-3, sealed[q])
    watch.side = s
    if out is not None:
        s.stream_to(out)
    with s:
        m = s.run()
        if out is not None:
            s.write(out, m)
    return s, m, watch


def test_a_long_streamed_mujoco_ve_run_is_bounded_and_its_files_are_the_whole_runs(tmp_path, monkeypatch):
    """30 s of the MuJoCo VE side (~1,000 updates, its world scripted): streamed, the controller's
    log holds at most ROWS + 1 rows and ve.csv's rows are not kept (before: every row of ve.csv
    in a list, and every event row, until the end); servo.csv, events.csv and ve.csv are, byte
    for byte, those of the same run written whole at its end; the audit's sums the same."""
    _need_mujoco()
    monkeypatch.setattr(rs, "EVENT_ROWS", ROWS)
    cfg = _mj_cfg("duration=30")
    s_mem, m_mem, w_mem = ve_run(cfg, monkeypatch, seed=4, out=None)
    s_mem.write(tmp_path / "whole", m_mem)
    s, m, w = ve_run(cfg, monkeypatch, seed=4, out=tmp_path / "slave")
    n_up = m_mem["ve_steps"]
    assert n_up > 500 and w_mem.ve >= n_up - 1 and w_mem.cap >= m_mem["events"]
    assert w.cap <= ROWS + 1 and w.held <= ROWS and w.ve <= 1, (w.cap, w.held, w.ve)
    assert m["ve_steps"] == n_up and m["events"] == m_mem["events"] > 500 and m["ticks"] == m_mem["ticks"]
    for name in ("servo.csv", "events.csv", "ve.csv"):
        assert (tmp_path / "slave" / name).read_text() == (tmp_path / "whole" / name).read_text(), name
    _, ve = read_rows(tmp_path / "slave" / "ve.csv")
    assert len(ve) == n_up
    for key in ("ve_generated_energy", "ve_generated_net", "ve_audit_charged", "ve_T_mean", "energy_sent",
                "energy_received", "energy_discarded"):
        assert m[key] == pytest.approx(m_mem[key], rel=1e-12, abs=1e-18), key
    assert m["ve_generated_steps"] == m_mem["ve_generated_steps"]
    assert json.loads((tmp_path / "slave" / "summary.json").read_text())["aborted"] is False


@pytest.mark.parametrize("peer_key", [None, bytes(range(1, 33))], ids=["no-peer", "another-key"])
def test_a_mujoco_ve_without_a_session_says_why(peer_key, monkeypatch):
    """A MuJoCo VE that has no session after NO_SESSION_AFTER s says why, once, as the device side
    does: nothing arrived at all (no peer), or hellos that failed their MAC (another key)."""
    _need_mujoco()
    from pspm.runtime import mujoco_side

    cfg = _mj_cfg(f"duration={NO_SESSION_AFTER + 1.5}")
    monkeypatch.setattr(mujoco_side, "world_step", lambda mujoco, sc, ybar, K, B, T, x, v: (0.0, 0.0, 0.0, 0 * x))
    fc = DyadicClock()
    lines = []
    s = mujoco_side.MujocoVESide(cfg, 2, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=bytes(range(32)),
                                 clock=fc.clock, sleep=fc.sleep)
    s.say = lines.append
    if peer_key is not None:             # a master with another key: its hellos every second
        s.sock.close()
        other = Transport(peer_key, initiator=True, prologue=wire.prologue(cfg), dof=cfg["dof"])
        s.sock = net = FakeNet(fc, other)
        net.inbox += [(fc.now + 0.5 + j, other.poll(fc.now + j)[0]) for j in range(int(NO_SESSION_AFTER) + 1)]
    with s:
        s.run()
    assert s.transport.live is None
    assert len(lines) == 1 and lines[0].startswith("no session after"), lines
    if peer_key is None:
        assert "nothing at all arrived" in lines[0] and "waited for hellos" in lines[0], lines[0]
    else:
        assert "failed authentication" in lines[0] and "another key" in lines[0], lines[0]


def test_sigkill_leaves_the_mujoco_ve_files_parseable_up_to_its_last_second(tmp_path):
    """``pspm side slave mj-wall`` (the MuJoCo VE) killed with SIGKILL at ~2.5 s of a 10 s run:
    summary.json says it did not finish, and servo.csv, events.csv, ve.csv and the packet logs
    hold whole rows up to within a second of its last progress record (on its own clock).
    Before: ve.csv absent, the others header-only or absent."""
    _need_mujoco()
    pm, ps = free_ports(2)
    env, _ = key_env()
    out = tmp_path / "slave"
    procs = [start(side_cmd("slave", ps, pm, out, scenario="mj-wall", duration=10, progress=True), env,
                   tmp_path / "slave.log"),
             start(side_cmd("master", pm, ps, tmp_path / "master", scenario="mj-wall", duration=10), env,
                   tmp_path / "master.log")]
    try:
        wait_for(lambda: (progress(out) or {}).get("elapsed", 0) >= 2.5, "2.5 s of the VE", procs)
        elapsed = progress(out)["elapsed"]
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(timeout=HANG)
    finally:
        stop_all(procs)
    s = json.loads((out / "summary.json").read_text())
    assert s["aborted"] is True and s["reason"].startswith("not finished"), s["reason"]
    h, rows = parse_csv(out / "servo.csv")
    t = [float(r[0]) for r in rows]
    assert t and t[-1] - t[0] >= elapsed - 1.0 - 0.06, (t[-1] - t[0], elapsed)     # 0.06: one VE update (T_max 50 ms)
    hv, ve = parse_csv(out / "ve.csv")
    assert [int(r[0]) for r in ve] == list(range(len(ve))) and len(ve) >= len(rows) - 1
    he, ev = parse_csv(out / "events.csv")
    assert [int(r[he.index("k")]) for r in ev] == list(range(1, len(ev) + 1)) and len(ev) > 10
    for name in ("packets_sent.csv", "packets_received.csv"):
        assert len(parse_csv(out / name)[1]) > 10, name
