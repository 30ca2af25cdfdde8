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

import numpy as np
import pytest
from conftest import IN_CI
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
from test_side_loop import T0

import pspm.runtime.side as rs
from pspm.core import side as ctl
from pspm.runtime.side import Side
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


class FastClock(DyadicClock):
    """``DyadicClock`` whose sleep also covers the side's final spin (``side.SPIN``): one reading
    ends a tick's wait, so a minute of ticks runs in seconds (the spin at 2^-30 s a reading
    would take 300,000 readings a tick)."""

    def sleep(self, dt):
        super().sleep(max(dt, 0.0) + rs.SPIN)


def read_rows(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


class Watch:
    """Called every tick (the device's or the world's hook): the largest controller log in
    memory and the most rows in it, over the run."""

    def __init__(self):
        self.side, self.cap, self.held = None, 0, 0

    def __call__(self, it):
        st = self.side.st
        self.cap = max(self.cap, len(st.evf), len(st.evx))
        self.held = max(self.held, int(st.fl[ctl.F_NEV]))


def device_run(cfg, n_ticks, seed, out=None):
    """The real-time slave on the fake clock for ``n_ticks`` (``test_side_controller``'s
    scripted readings and datagrams), streaming to ``out`` when given."""
    xs, vs, ds, ys, dEs, arrivals = script(n_ticks, seed)
    watch = Watch()
    fc = FastClock()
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
    fc = FastClock()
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
