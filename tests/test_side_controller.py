"""One side controller (``pspm.core.side``), every driver: the same readings, packets and tick
lengths fed to the simulator's PSPM coupling (its hooks, called one tick at a time), to the
real-time ``Side`` (fake clock and network, in process) and, for the VE of Sec. IV, to the
simulator's proxy and to the real-time MuJoCo VE side (its world scripted), give identical
event rows, bit for bit.  And the disagreements the copies had, each resolved on purpose:

- PSPM off then on keeps the reservoir a side had, on every driver (the MuJoCo VE side emptied it);
- with PSPM off nothing is owed: the event row's debt is 0 (the simulator logged the charge);
- the saturation's work (continuous sampling) is booked at the same point by every driver, from
  the readings of the tick it happened in;
- one event-row schema: the haptic device's log has the same columns as every other driver's;
- one ``side_params``: every driver's parameters are the config's, the D_min mode included.

The ticks are dyadic (servo_rate = 1024 Hz, a fake clock that moves by 2^-30 s) and the
energies carried by the packets small multiples of 2^-24 J, so the drivers' times and sums are
exact and the rows can be compared bit for bit.
"""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit
from test_side_loop import KEY, T0, FakeNet

from pspm.core import side as ctl
from pspm.core.pspm import DMIN_RANGE, DMIN_SAMPLES
from pspm.core.sampled import force_change_bound
from pspm.coupling import pspm as m_pspm
from pspm.coupling.pspm import side_params
from pspm.network.channel import ACCEPT, DUPLICATE, classify
from pspm.runtime import wire
from pspm.runtime.session import Transport
from pspm.runtime.side import SPIN, Side
from pspm.scenarios import resolve
from pspm.sim.model import build

# The coupling's hooks are compiled for compiled callers only (``core.inlining.INTERNAL``: no Python
# wrapper, their code inlined into the loop's), so the test calls them as the loop does, from here.


@njit
def _init(md, P, S, s, r):
    m_pspm.init(md, P, S, s, r)


@njit
def _on_packet(md, P, S, s, q, accepted):
    m_pspm.on_packet(md, P, S, s, q, accepted)


@njit
def _on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
    m_pspm.on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log)


@njit
def _send(md, P, S, s, q, xpos):
    m_pspm.send(md, P, S, s, q, xpos)


@njit
def _after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb):
    m_pspm.after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb)


@njit
def _ve_event(md, P, S, tk, got, q, x, log):
    m_pspm.ve_event(md, P, S, tk, got, q, x, log)


@njit
def _ve_dissipate(md, P, S, d):
    m_pspm.ve_dissipate(md, P, S, d)

TS = 2.0 ** -10                    # servo period [s] (1024 Hz)
PERIOD = 5 * TS                    # network period [s]


class DyadicClock:
    """A fake monotonic clock whose readings are multiples of 2^-30 s (exact tick arithmetic).

    Its sleep also covers the side's final spin (``side.SPIN``): one reading ends a tick's wait
    (the spin at 2^-30 s a reading would take 300,000 readings a tick, 20 s a 400-tick run)."""

    def __init__(self):
        self.now = T0

    def clock(self):
        self.now += 2.0 ** -30
        return self.now

    def sleep(self, dt):
        self.now += np.ceil((max(dt, 0.0) + SPIN) * 2.0 ** 30) * 2.0 ** -30


class ScriptedDevice:
    """Readings x[it], v[it] tick by tick, a true dissipation d[it] over each tick (read and
    reset by the side at its events); records the commands; ``hook(it)`` runs at each advance."""

    simulated = True

    def __init__(self, xs, vs, ds, hook=None):
        self.xs, self.vs, self.ds, self.hook = xs, vs, ds, hook
        self.it, self.dissipation, self.commands = 0, 0.0, []

    def start(self):
        pass

    def read(self):
        return self.xs[self.it].copy(), self.vs[self.it].copy(), np.zeros(self.xs.shape[1])

    def command(self, u):
        self.commands.append(np.array(u, float))

    def advance(self):
        self.dissipation += self.ds[self.it]
        if self.hook is not None:
            self.hook(self.it)
        self.it += 1

    def close(self):
        pass


def cfg_of(*sets, scenario="teleop-demo"):
    return resolve(scenario, ["duration=0.5", f"servo_rate={1 / TS}", f"network.period={PERIOD}",
                              "runtime.power_cap=1e6", "runtime.event_cap=1e6", *sets])


def script(n_ticks, seed, n=1):
    """A random walk of the slave's readings, velocities and per-tick dissipations, and the
    master's packets: (arrival tick, seq, y, dE) with reordering and duplicates, at most one
    copy arriving per tick (the drivers then add the same numbers in the same order)."""
    rng = np.random.default_rng(seed)
    xs = -0.05 + np.cumsum(rng.normal(0.0, 2e-4, (n_ticks + 1, n)), axis=0)
    vs = rng.normal(0.0, 0.05, (n_ticks + 1, n))
    ds = rng.uniform(0.0, 1e-6, n_ticks + 1)
    n_pk = n_ticks // 5
    ys = -0.05 + 0.02 * np.sin(np.arange(n_pk) * 0.2)[:, None] + rng.normal(0.0, 3e-3, (n_pk, n))
    dEs = rng.integers(0, 64, n_pk) * 2.0 ** -24                     # exact sums
    arrivals = []
    used = set()
    for q in range(n_pk):
        for _ in range(1 + (rng.random() < 0.2)):                    # some duplicated
            tick = int(q * 5 + 3 + rng.integers(0, 60))              # reordered by the delays
            while tick in used:
                tick += 1
            if tick < n_ticks:
                used.add(tick)
                arrivals.append((tick, q))
    arrivals.sort()
    return xs, vs, ds, ys, dEs, arrivals


def connect(s, cfg, fc):
    """The slave ``s`` on the fake network, its master's transport handshaken with it."""
    s.sock.close()
    peer = Transport(KEY, initiator=True, prologue=wire.prologue(cfg), dof=cfg["dof"], dE_cap=1e9, x_limit=1e9)
    net = FakeNet(fc, peer)
    s.sock = net
    (hello,) = peer.poll(T0)
    reason, _, reply = s.transport.receive(hello, T0)
    assert reason == "handshake" and reply is not None
    assert peer.receive(reply, T0)[0] == "handshake" and peer.session is not None
    return peer, net


def runtime_side(cfg, xs, vs, ds, ys, dEs, arrivals, hook=None):
    """The real-time slave on the dyadic clock, its master's datagrams scripted; returns the
    side after its run."""
    fc = DyadicClock()
    dev = ScriptedDevice(xs, vs, ds, hook)
    s = Side(cfg, 2, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=KEY, clock=fc.clock, sleep=fc.sleep,
             device=dev)
    peer, net = connect(s, cfg, fc)
    # the slave's run starts at the clock's next reading: its ticks are T0 + k 2^-30 + it TS
    sealed = [peer.seal(T0 - 1.0 + q * PERIOD, tuple(float(v) for v in ys[q]), float(dEs[q]))
              for q in range(len(ys))]
    t_start = fc.now + 2.0 ** -30 * 4
    for tick, q in arrivals:
        net.deliver(t_start + (tick - 0.5) * TS, sealed[q])
    if hook is not None:
        hook.side = s
    with s:
        s.run(duration=(len(xs) - 2) * TS)
    return s


def sim_side(cfg, t, xs, vs, ds, ys, dEs, arrivals, n_ticks, truth=None):
    """The simulator's PSPM coupling of side 2 (``coupling.pspm``'s hooks, as ``engine`` calls
    them) fed the same readings, packets and tick times ``t``; returns its event log.  ``truth``:
    the plant's true positions (the readings' by default), which the simulator's loop hands to
    ``after_tick`` and no booking may use (a real side has only its readings)."""
    truth = xs if truth is None else truth
    md, _, _ = build(cfg)
    P = m_pspm.params(cfg, md)
    n = cfg["dof"]
    S = m_pspm.make_state(md, P, np.array([len(ys) + 1, n_ticks // 5 + 2], np.int64), True)
    S.sent_x[0, :len(ys)] = ys
    S.sent_dE[0, :len(ys)] = dEs
    p = m_pspm.side_of(P, 1)
    flim = cfg["slave"]["force_limit"]
    seen = np.zeros(len(ys) + 1, bool)
    newest = -1
    at = {}
    for tick, q in arrivals:
        at.setdefault(tick, []).append(q)
    r_prev, tau_app, tau = xs[0].copy(), np.zeros(n), np.zeros(n)
    for it in range(n_ticks):
        r, vr = xs[it].copy(), vs[it].copy()
        if it == 0:
            _init(md, P, S, 1, r)
        got = False
        for q in at.get(it, []):
            c = classify(q, newest, seen[q])
            if c == DUPLICATE:
                continue
            seen[q] = True
            _on_packet(md, P, S, 1, q, c == ACCEPT)
            if c == ACCEPT:
                newest, got = q, True
        _on_tick(md, P, S, 1, it, float(t[it]), got, newest, r, vr, r_prev, tau_app, tau, True)
        r_prev = r
        if it % p.period_ticks == 0:
            _send(md, P, S, 1, it // p.period_ticks, r)
        u = np.clip(tau, -flim, flim)
        fcb = force_change_bound(u, tau_app, p.enc) if (it > 0 and p.has_enc) else 0.0
        tau_app = u
        _after_tick(md, P, S, 1, float(ds[it]), truth[it], truth[it + 1], tau, tau_app, fcb)
    return m_pspm.results(P, S, True)[1], S


def assert_rows_equal(a, b):
    assert set(a) == set(b) == {"k", *ctl.EVENT_COLUMNS, *ctl.EVENT_AXES}
    assert len(a["t"]) == len(b["t"]) > 10
    for c in a:
        np.testing.assert_array_equal(np.asarray(a[c]), np.asarray(b[c]), err_msg=c)


CASES = {
    "held-range": [],
    "held-samples": ['pspm.dmin="samples"'],
    "encoder": ["slave.encoder=5e-5", 'pspm.dmin="samples"'],
    "iir": ["pspm.iir=true"],
    "no-echo-small-reservoir": ["pspm.echo=false", "slave.Ebar=2e-4", "slave.E0=1e-4"],
    "continuous-saturated": ['pspm.sampling="continuous"', "slave.force_limit=0.4"],
    "continuous-saturated-encoder": ['pspm.sampling="continuous"', "slave.force_limit=0.4", "slave.encoder=5e-5"],
    "held-saturated-debt": ["slave.force_limit=0.4", "slave.Ebar=1e-6", "slave.E0=0.0", "slave.B=0.2",
                            "slave.K=600.0", "pspm.allow_active=true"],     # B < K T / 2: a debt on purpose
    "pd": ["pspm.enabled=false"],
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_simulator_and_runtime_sides_give_the_same_event_rows_bit_for_bit(case):
    cfg = cfg_of(*CASES[case])
    n_ticks = 400
    xs, vs, ds, ys, dEs, arrivals = script(n_ticks, seed=sorted(CASES).index(case))
    s = runtime_side(cfg, xs, vs, ds, ys, dEs, arrivals)
    t = s.servo.data()[:, 0]
    assert len(t) >= n_ticks - 1
    n_run = len(t)
    assert np.all(np.diff(t) == TS)                          # dyadic ticks, exactly one period apart
    rt = ctl.event_log(s.st)
    # the simulator's time starts at 0, the side's at its clock's t0 (exact: dyadic)
    # the plant's truth off the readings by up to an encoder count: every booking is the readings'
    truth = xs + np.random.default_rng(1).uniform(-5e-5, 5e-5, xs.shape)
    sim, S = sim_side(cfg, t - t[0], xs, vs, ds, ys, dEs, arrivals, n_run, truth=truth)
    rt["t"] = rt["t"] - t[0]
    assert_rows_equal(rt, sim)
    s.st.sc[ctl.S_TPREV] -= t[0]
    # the reservoir, the debt, the sums: the same state (but the true dissipation since the last
    # event, which the side reads from its device at the events only: a log column)
    keep = np.arange(ctl.N_S) != ctl.S_DTRUE
    np.testing.assert_array_equal(s.st.sc[keep], S.sc[1][keep])
    if case.startswith("continuous-saturated"):
        assert np.any(rt["charge"] > 0.0)                    # the saturation's work was charged
    if case == "pd":
        assert np.all(rt["debt"] == 0.0) and np.any(rt["charge"] > 0.0)   # logged, never owed
        assert np.all(rt["E"] == 0.0)


def test_runtime_pspm_off_then_on_keeps_the_reservoir():
    cfg = cfg_of("slave.Ebar=0.05", "slave.E0=0.02")
    n_ticks = 400
    xs, vs, ds, ys, dEs, arrivals = script(n_ticks, seed=11)
    seen = {}

    def hook(it):
        if it == 150:
            hook.side.enabled = False
            seen["off"] = hook.side.E
        elif it == 300:
            seen["before_on"] = hook.side.E
            hook.side.enabled = True
    s = runtime_side(cfg, xs, vs, ds, ys, dEs, arrivals, hook=hook)
    ev = ctl.event_log(s.st)
    t = s.servo.data()[:, 0]
    off = (ev["t"] > t[150]) & (ev["t"] <= t[300])
    assert off.sum() > 3
    assert np.all(ev["E"][off] == seen["off"]) and np.all(ev["E_prev"][off] == seen["off"])
    assert seen["before_on"] == seen["off"] > 0.0
    first_on = np.argmax(ev["t"] > t[300])
    assert ev["E_prev"][first_on] == seen["off"]
    assert np.all(ev["debt"][off] == 0.0)


@given(E=st.floats(0.0, 1.0), pend=st.floats(0.0, 1e-2), held=st.floats(-1e-2, 1e-2), debt=st.floats(0.0, 1e-2),
       x=st.floats(-0.1, 0.1), y=st.floats(-0.1, 0.1))
@settings(max_examples=60, deadline=None)
def test_an_event_with_pspm_off_books_no_energy_and_keeps_the_reservoir(E, pend, held, debt, x, y):
    cfg = cfg_of("pspm.enabled=false")
    p = side_params(cfg, 1)
    stt = ctl.new_state(p, np.array([x]), 4)
    stt.sc[ctl.S_E], stt.sc[ctl.S_PEND_IN], stt.sc[ctl.S_HELD], stt.sc[ctl.S_DEBT] = E, pend, held, debt
    stt.vec[ctl.V_YNEW, 0] = y
    ctl.run_event(p, stt, 0.01, np.array([x]), True)
    ev = ctl.event_log(stt)
    assert stt.sc[ctl.S_E] == E and ev["E"][0] == E and ev["E_prev"][0] == E
    assert stt.sc[ctl.S_DEBT] == 0.0 and ev["debt"][0] == 0.0
    assert ev["dEy"][0] == 0.0 and ev["dEx"][0] == 0.0 and stt.sc[ctl.S_PEND_IN] == 0.0
    assert stt.vec[ctl.V_YBAR, 0] == y                          # plain coupling: ybar = y


def test_every_driver_takes_its_parameters_from_side_params():
    for sets in ([], ['pspm.dmin="samples"'], ['pspm.dmin="range"', "pspm.iir=true"], ["pspm.enabled=false"]):
        cfg = cfg_of(*sets)
        md, _, _ = build(cfg)
        P = m_pspm.params(cfg, md)
        xs, vs, ds, *_ = script(10, seed=0)
        for s in (1, 2):
            side = Side(cfg, s, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=KEY,
                        device=ScriptedDevice(xs, vs, ds))
            side.close()
            want = side_params(cfg, s - 1)
            for got in (side.p, m_pspm.side_of(P, s - 1)):
                for f in ctl.SideParams._fields:
                    np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
        assert m_pspm.side_of(P, 0).dmin_mode == (DMIN_SAMPLES if cfg["pspm"]["dmin"] == "samples" else DMIN_RANGE)


def test_the_haptic_device_and_the_ve_log_the_one_event_schema():
    from pspm.scenarios import resolve as res
    from pspm.sim.run import simulate

    r = simulate(res("haptic-contact", ["duration=1.0"]))
    for s in range(2):
        assert set(r.events[s]) == {"k", *ctl.EVENT_COLUMNS, *ctl.EVENT_AXES}
        assert len(r.events[s]["t"]) > 5
    # the VE of (7) books its exact dissipation as its held one (as a MuJoCo VE does)
    e = r.events[1]
    np.testing.assert_array_equal(e["Dmin_held"], e["D"])
    assert r.accounting[1, 0] == pytest.approx(e["Dmin_held"].sum(), rel=1e-12)


# -- the VE of Sec. IV: the simulator's proxy and the real-time MuJoCo VE side -----------------
def _mj_cfg(*sets):
    pytest.importorskip("mujoco")
    return resolve("mj-wall", ["duration=0.6", "runtime.power_cap=1e6", "runtime.event_cap=1e6", *sets])


class ScriptedWorld:
    """Stands in for ``mujoco_ve.world_step``: the proxy moves to the next scripted position and
    velocity, the coupling's held dissipation over the step is d[k] (the world's energy is not
    touched: no audit charge); ``hook(k)`` runs at each step."""

    def __init__(self, xs, vs, ds, hook=None):
        self.xs, self.vs, self.ds, self.hook, self.k = xs, vs, ds, hook, 0

    def __call__(self, mujoco, scene, ybar, K, B, T, x, v):
        if T == 1e-6:                       # the side's warm-up step, off the clock
            return 0.0, 0.0, 0.0, np.zeros(len(x))
        k = self.k
        if self.hook is not None:
            self.hook(k)
        self.k += 1
        x[:] = self.xs[k + 1]
        v[:] = self.vs[k + 1]
        return 0.0, float(self.ds[k]), float(self.ds[k]), np.zeros(len(x))


def runtime_ve(cfg, monkeypatch, xs, vs, ds, ys, dEs, arrivals, hook=None):
    """The real-time MuJoCo VE side (slave) on the dyadic clock, the device's datagrams scripted
    to arrive just before the update they are taken at."""
    from pspm.runtime import mujoco_side
    from pspm.sim.model import ve_intervals

    world = ScriptedWorld(xs, vs, ds, hook)
    monkeypatch.setattr(mujoco_side, "world_step", world)
    fc = DyadicClock()
    s = mujoco_side.MujocoVESide(cfg, 2, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=KEY, clock=fc.clock,
                                 sleep=fc.sleep)
    peer, net = connect(s, cfg, fc)
    _, T = ve_intervals(cfg)
    t_up = fc.now + np.concatenate([[0.0], np.cumsum(T)])
    sealed = [peer.seal(T0 - 1.0 + q * 0.005, tuple(float(v) for v in ys[q]), float(dEs[q])) for q in range(len(ys))]
    for k, q in arrivals:
        net.deliver(t_up[k] - 1e-3, sealed[q])
    if hook is not None:
        hook.side = s
    with s:
        s.run()
    return s


def ve_script(cfg, n_up, seed):
    rng = np.random.default_rng(seed)
    x0 = float(np.broadcast_to(cfg["slave"]["x0"], (1,))[0])
    xs = x0 + np.cumsum(rng.normal(0.0, 5e-4, (n_up + 2, 1)), axis=0)
    xs[0] = x0
    vs = rng.normal(0.0, 0.05, (n_up + 2, 1))
    ds = rng.uniform(0.0, 2e-5, n_up + 2)
    n_pk = 3 * n_up
    ys = x0 + 0.01 * np.sin(np.arange(n_pk) * 0.1)[:, None]
    dEs = rng.integers(0, 64, n_pk) * 2.0 ** -24
    arrivals = sorted((k, q) for k, q in enumerate(sorted(rng.choice(n_pk, n_up, replace=False))) if k >= 2)
    return xs, vs, ds, ys, dEs, [(k, int(q)) for k, q in arrivals]


def sim_ve(cfg, t, xs, ds, ys, dEs, arrivals):
    """The simulator's VE proxy (``coupling.pspm``'s ``ve_event``, ``ve_dissipate``) fed the
    same positions, packets and dissipations at the update times ``t``."""
    md, _, _ = build(cfg)
    P = m_pspm.params(cfg, md)
    S = m_pspm.make_state(md, P, np.array([len(ys) + 1, len(t) + 1], np.int64), True)
    S.sent_x[0, :len(ys)] = ys
    S.sent_dE[0, :len(ys)] = dEs
    seen = np.zeros(len(ys) + 1, bool)
    newest = -1
    at = dict(arrivals)
    for k in range(len(t)):
        got = False
        if k in at:
            q = at[k]
            c = classify(q, newest, seen[q])
            if c != DUPLICATE:
                seen[q] = True
                _on_packet(md, P, S, 1, q, c == ACCEPT)
                if c == ACCEPT:
                    newest, got = q, True
        _ve_event(md, P, S, float(t[k]), got, newest, xs[k].copy(), True)
        _send(md, P, S, 1, k, xs[k].copy())
        _ve_dissipate(md, P, S, float(ds[k]))
    return m_pspm.results(P, S, True)[1]


@pytest.mark.parametrize("sets", [[], ["pspm.echo=false", "slave.Ebar=1e-4", "slave.E0=5e-5"],
                                  ["pspm.enabled=false"]])
def test_the_simulators_ve_and_the_realtime_mujoco_ve_give_the_same_event_rows(sets, monkeypatch):
    cfg = _mj_cfg(*sets)
    from pspm.sim.model import ve_intervals

    n_up = len(ve_intervals(cfg)[0])
    xs, vs, ds, ys, dEs, arrivals = ve_script(cfg, n_up, seed=len(sets))
    s = runtime_ve(cfg, monkeypatch, xs, vs, ds, ys, dEs, arrivals)
    t = s.servo.data()[:, 0]
    rt = ctl.event_log(s.st)
    sim = sim_ve(cfg, t, xs, ds, ys, dEs, [(k, q) for k, q in arrivals if k < len(t)])
    assert_rows_equal(rt, sim)
    np.testing.assert_array_equal(rt["Dmin_held"], rt["D"])
    want = side_params({**cfg, "slave": {**cfg["slave"], "mass": s.cfg["slave"]["mass"]}}, 1)
    for f in ctl.SideParams._fields:                          # the VE's parameters: side_params'
        np.testing.assert_array_equal(getattr(s.p, f), getattr(want, f), err_msg=f)


def test_the_realtime_mujoco_ve_keeps_its_reservoir_through_pspm_off_and_on(monkeypatch):
    cfg = _mj_cfg("slave.Ebar=0.05", "slave.E0=0.02")
    from pspm.sim.model import ve_intervals

    n_up = len(ve_intervals(cfg)[0])
    xs, vs, ds, ys, dEs, arrivals = ve_script(cfg, n_up, seed=5)
    seen = {}

    def hook(k):
        if k == 8:
            hook.side.enabled = False
            seen["off"] = hook.side.E
        elif k == 16:
            seen["before_on"] = hook.side.E
            hook.side.enabled = True
    s = runtime_ve(cfg, monkeypatch, xs, vs, ds, ys, dEs, arrivals, hook=hook)
    ev = ctl.event_log(s.st)
    assert seen["off"] > 0.0 and seen["before_on"] == seen["off"]          # the bug: it read 0
    t = s.servo.data()[:, 0]
    off = (ev["t"] > t[8]) & (ev["t"] <= t[16])
    assert off.sum() >= 4 and np.all(ev["E_prev"][off] == seen["off"])
    assert ev["E_prev"][np.argmax(ev["t"] > t[16])] == seen["off"]


def test_a_full_event_log_is_counted_by_the_core_and_grown_by_the_side():
    cfg = cfg_of()
    p = side_params(cfg, 1)
    stt = ctl.new_state(p, np.array([0.0]), 2)
    for k in range(3):
        stt.vec[ctl.V_YNEW, 0] = 0.001 * k
        ctl.run_event(p, stt, 0.01 * (k + 1), np.array([0.0]), True)
    assert stt.fl[ctl.F_NEV] == 2 and stt.fl[ctl.F_NOLOG] == 1           # no row lost silently
    assert stt.vec[ctl.V_YBAR, 0] == pytest.approx(0.002)                 # the event still ran
    # the real-time side grows its log before it is full: every event has its row
    n_ticks = 300
    xs, vs, ds, ys, dEs, arrivals = script(n_ticks, seed=2)
    import pspm.runtime.side as rs

    orig = ctl.new_state
    small = lambda p_, x0, m: orig(p_, x0, min(m, 4))
    try:
        rs.ctl.new_state = small
        s = runtime_side(cfg_of("pspm.iir=true"), xs, vs, ds, ys, dEs, arrivals)
    finally:
        rs.ctl.new_state = orig
    ev = ctl.event_log(s.st)
    assert len(ev["t"]) > 40 and s.st.fl[ctl.F_NOLOG] == 0
    np.testing.assert_array_equal(ev["k"], np.arange(1, len(ev["t"]) + 1))
    assert np.all(np.diff(ev["t"]) > 0)
