"""The side's own accounting, in-process on the fake clock and network of ``test_side_loop``,
each checked from the side's logs against the physics written out here (no shared checker):

- the control (2) every tick, tau = -B v - K (x - ybar);
- each event's held dissipation: the sum over its interval of the work the robot did on the
  held force less the coupling spring's gain, from the logged positions and forces;
- with the IIR, events every network period on the filter of the newest packet;
- PSPM off: nothing credited, nothing stored, nothing owed;
- a debt (the held control gave more than the reservoir and the spring can pay) is carried to
  the next event's charge;
- overflow of several events between two sends leaves, summed, with the next packet;
- a peer over the ledger's caps stops the side with a fault;
- continuous sampling: the saturation's work beyond (2) charged (a debt, never a credit);
- the device hooks: the path dissipation read and reset, and a watchdog cut booked as the
  force up to the cut and none after.

These kill mutants of ``pspm.runtime.side`` that survived the earlier suite (see the README's
testing section).
"""
import numpy as np
import pytest
from test_side_loop import T0, FakeClock, cfg_of, make_side

from pspm.network import iir_alpha
from pspm.runtime.devices import SimDevice


def table(tab):
    d = tab.data()
    return {c: d[:, i] for i, c in enumerate(tab.cols)}


def script(peer, net, xs, *, period=0.005, delay=0.0305, dE=0.0, t_start=0.0):
    """The peer's packets: position xs[q] sent at T0 + t_start + q period, arriving ``delay``
    later (mid-tick: no arrival on a tick boundary)."""
    for q, xq in enumerate(xs):
        t_send = T0 + t_start + period * q
        net.deliver(t_send + delay, peer.seal(t_send, (float(xq),), dE))


def steps(n, period=0.005):
    """A set-position that jumps between -0.05 and -0.03 m every 0.1 s [m]."""
    t = period * np.arange(n)
    return np.where((t // 0.1) % 2 == 0, -0.05, -0.03)


def spring(x, ybar, K):
    return 0.5 * K * (x - ybar) ** 2


@pytest.mark.parametrize("enc, dmin", [(0.0, "range"), (55e-6, "range"), (0.0, "samples"), (55e-6, "samples")])
def test_control_law_and_held_dissipation_from_the_logs(enc, dmin):
    """With an encoder the booking uses the readings (xr, vr) and each change of force costs
    its worst reading error eps |d tau| (``force_change_bound``).  Each event harvests, per
    ``harvest``'s rule, min(estimate, held) (0 when held < 0) less the charge it paid, the
    estimate being (5) over the interval's range read (less 2 eps) or the samples bound."""
    cfg = cfg_of("slave.friction=0.0", "slave.force_limit=100.0", f"slave.encoder={enc}", f'pspm.dmin="{dmin}"')
    K, B = cfg["slave"]["K"], cfg["slave"]["B"]
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    script(peer, net, steps(190), dE=1e-4)
    with s:
        s.run(duration=1.0)
    sv, ev = table(s.servo), table(s.events)
    r = "r" if enc else ""
    x, v, tau, ybar = sv[f"x{r}2"], sv[f"v{r}2"], sv["tau2"], sv["ybar2"]
    # control (2) from the readings
    np.testing.assert_allclose(tau, -B * v - K * (x - ybar), rtol=0, atol=1e-12)
    assert np.ptp(x) > 0.01 and np.abs(tau).max() > 0.5            # the steps moved the device
    # tick j's booking: the force held since tick j-1, over x[j-1] -> x[j], against ybar[j-1]
    h = -tau[:-1] * np.diff(x) - (spring(x[1:], ybar[:-1], K) - spring(x[:-1], ybar[:-1], K))
    h[1:] -= enc * np.abs(np.diff(tau[:-1]))           # the change of force at tick j-1 >= 1
    booked = np.concatenate([[0.0], np.cumsum(h)])                     # up to and incl. tick j
    tick = np.searchsorted(sv["t"], ev["t"])
    assert np.all(sv["t"][tick] == ev["t"]) and len(tick) > 30
    want = np.diff(np.concatenate([[0.0], booked[tick]]))
    np.testing.assert_allclose(ev["Dmin_held"], want, rtol=1e-9, atol=1e-15)
    assert np.all(ev["Dmin_prev"] <= np.maximum(ev["Dmin_held"], 0.0) + 1e-15)   # harvested <= held
    assert np.all(ev["E"] >= 0.0)
    # (5) over each interval: B (max - min - 2 eps)_+^2 / dt of the positions read at its ticks
    start = np.concatenate([[0], tick[:-1]])
    for k in range(1, len(tick)):
        seg = x[start[k]:tick[k] + 1]
        d = max(np.ptp(seg) - 2 * enc, 0.0)
        assert ev["Dmin_range"][k] == pytest.approx(B * d * d / (sv["t"][tick[k]] - sv["t"][start[k]]), rel=1e-9,
                                                    abs=1e-18)
    # the samples bound over each interval: sum B (|dx| - 2 eps)_+^2 / dt of its ticks
    terms = B * np.maximum(np.abs(np.diff(x)) - 2 * enc, 0.0) ** 2 / np.diff(sv["t"])
    S = np.concatenate([[0.0], np.cumsum(terms)])
    np.testing.assert_allclose(ev["Dmin_samples"], np.diff(np.concatenate([[0.0], S[tick]])), rtol=1e-9,
                               atol=1e-15)
    est = ev["Dmin_samples"] if dmin == "samples" else ev["Dmin_range"]
    H = ev["Dmin_held"]
    D = np.where(H >= 0.0, np.minimum(est, H), 0.0)
    paid = ev["charge"] - ev["debt"]
    np.testing.assert_allclose(ev["Dmin_prev"], D - paid, rtol=0, atol=1e-15)
    # the summary's held dissipation, the events numbered from 1, truth beside the readings
    if not enc:
        assert s.held_sum == pytest.approx(H.sum(), rel=1e-12, abs=1e-18)
    else:
        assert np.all(np.abs(sv["x2"] - sv["xr2"]) <= enc) and np.any(sv["x2"] != sv["xr2"])
    np.testing.assert_array_equal(ev["k"], np.arange(1, len(ev["k"]) + 1))
    # the servo log's energies: E as the events left it, the kinetic energy of the true velocity,
    # and no port work on a free slave (no hand, no wall)
    after = sv["t"] >= ev["t"][0]
    np.testing.assert_allclose(sv["E2"][after], np.repeat(ev["E"], np.diff(np.append(tick, len(sv["t"])))),
                               rtol=0, atol=0)
    assert np.all(sv["E2"][~after] == cfg["slave"]["E0"])
    np.testing.assert_allclose(sv["ke2"], 0.5 * cfg["slave"]["mass"] * sv["v2"] ** 2, rtol=1e-12, atol=1e-18)
    assert np.all(sv["W2"] == 0.0)
    # what the side sent is what its events let overflow, no more
    rows = s.packets.sent_rows()
    assert rows["dE"].sum() == pytest.approx(ev["dEx"].sum(), abs=1e-18)


def test_iir_events_every_period_on_the_filter_of_the_newest_packet():
    cfg = cfg_of("pspm.iir=true", "slave.friction=0.0")
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    xs = -0.05 + 0.02 * np.sin(2 * np.pi * 2.0 * 0.005 * np.arange(190))
    delay = 0.0305
    script(peer, net, xs, delay=delay, t_start=0.1)
    with s:
        s.run(duration=1.0)
    sv, ev = table(s.servo), table(s.events)
    Ts, T = 1.0 / cfg["servo_rate"], cfg["network"]["period"]
    a = iir_alpha(cfg["pspm"]["iir_cutoff"], T)
    arrive = T0 + 0.1 + 0.005 * np.arange(len(xs)) + delay
    it = np.rint((ev["t"] - T0) / Ts).astype(int)
    pt = round(T / Ts)
    on = it % pt == 0                                  # the filter's events; the others pay a charge
    assert on.sum() > 100 and np.all(np.diff(it[on]) == pt)
    assert ev["t"][0] > arrive[0] and ev["t"][0] - arrive[0] < T + Ts     # from the first packet on
    z = sv["x2"][0]                                    # the filter starts at the side's first reading
    for k in range(len(it)):
        if not on[k]:
            assert ev["y"][k] == ev["y"][k - 1] and ev["charge"][k] > 0     # same y: a charge paid
            continue
        newest = np.searchsorted(arrive, ev["t"][k]) - 1
        z = z + a * (xs[newest] - z)
        assert ev["y"][k] == pytest.approx(z, abs=1e-12)
    assert np.ptp(ev["y"]) > 0.01


def test_pspm_off_credits_nothing_and_owes_nothing():
    cfg = cfg_of("pspm.enabled=false", "slave.friction=0.0", "master.Ebar=1.0")
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    script(peer, net, steps(190), dE=1e-3)
    with s:
        m = s.run(duration=1.0)
    ev = table(s.events)
    assert len(ev["t"]) > 30
    for c in ("E_prev", "dEy", "E", "dEx", "debt", "charge", "Dmin_prev"):
        assert np.all(ev[c] == 0.0), c
    np.testing.assert_array_equal(ev["ybar"], ev["y"])                 # plain coupling on y
    assert s.debt == 0.0 and s.debt_max == 0.0 and m is not None


def debt_run(*sets):
    """The master shaken by the hand, stiff and hardly damped at 250 Hz (B < K Ts / 2): the
    held control gives energy back each tick, and with reservoirs of 1 uJ and packets carrying
    nothing the events cannot always pay it (``test_sim_properties.LEAKY``, on the side)."""
    cfg = cfg_of("servo_rate=250", "network.period=0.004", "master.K=500.0", "master.B=0.5", "pspm.allow_active=true",
                 "master.friction=0.0", "master.Ebar=1e-6", "master.E0=1e-6", "master.force_limit=100.0",
                 'operator.phases=[{until=0.5, kind="shake", amp=0.01, freq=3.0}, {until=9.0, kind="release"}]',
                 *sets)
    fc = FakeClock()
    dev = SimDevice(cfg, 1, clock=fc.clock)
    s, peer, net = make_side(cfg, 1, fc, device=dev)
    orig_send, scripted = net.send, []

    def send(data):                  # once the peer's session is live, its packets every 4 ms
        n = orig_send(data)
        if peer.session is not None and not scripted:
            scripted.append(True)
            for q in range(250):
                ts = fc.now + 0.004 * q
                net.deliver(ts + 0.0101, peer.seal(ts, (-0.05,), 0.0))
        return n

    net.send = send
    with s:
        s.run(duration=1.0)
    return s, table(s.events)


def test_a_debt_is_carried_to_the_next_event_and_paid_before_anything_is_stored():
    s, ev = debt_run()
    debt, charge = ev["debt"], ev["charge"]
    assert debt.max() > 1e-6, "the run must run a debt"
    assert np.all(ev["E"] >= 0.0) and np.all(debt >= 0.0) and np.all(debt <= charge + 1e-18)
    # each event's charge: the debt the last one left plus what the held control gave since
    prev = np.concatenate([[0.0], debt[:-1]])
    np.testing.assert_allclose(charge, prev + np.maximum(-ev["Dmin_held"], 0.0), rtol=1e-12, atol=1e-18)
    assert np.all(ev["E"][debt > 0] <= 1e-18)                           # the reservoir gave all
    assert s.debt_max == pytest.approx(debt.max(), rel=1e-12)


def test_pspm_off_owes_nothing_even_when_the_held_control_gives():
    s, ev = debt_run("pspm.enabled=false")
    assert ev["charge"].max() > 0.0                     # the held control gave (logged, not charged)
    assert np.all(ev["debt"] == 0.0) and s.debt_max == 0.0 and np.all(ev["E_prev"] == 0.0)


def test_continuous_sampling_charges_saturation_work_as_a_debt():
    """A slave saturated at 0.5 N pulled 20 mm by its set-point: in continuous sampling the
    work the saturated actuator did beyond (2) is charged, never credited (debt >= 0)."""
    cfg = cfg_of('pspm.sampling="continuous"', "slave.force_limit=0.5", "slave.friction=0.0",
                 "slave.Ebar=1.0", "slave.E0=0.5")
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    script(peer, net, steps(190))
    with s:
        s.run(duration=1.0)
    ev, sv = table(s.events), table(s.servo)
    # by hand: max((tau applied - tau (2)) . dx, 0) per tick, summed between events
    tau = sv["tau2"]
    app = np.clip(tau, -0.5, 0.5)
    w = np.maximum((app[:-1] - tau[:-1]) * np.diff(sv["x2"]), 0.0)
    W = np.concatenate([[0.0], np.cumsum(w)])
    tick = np.searchsorted(sv["t"], ev["t"])
    new_w = np.diff(np.concatenate([[0.0], W[tick]]))
    prev = np.concatenate([[0.0], ev["debt"][:-1]])
    np.testing.assert_allclose(ev["charge"], prev + new_w, rtol=1e-9, atol=1e-15)
    assert ev["charge"].max() > 1e-6                    # saturation work was charged
    assert np.all(ev["debt"] >= 0.0) and np.all(ev["charge"] >= 0.0) and np.all(ev["E"] >= 0.0)
    # continuous: the estimate is harvested whole, less what was paid
    paid = ev["charge"] - ev["debt"]
    np.testing.assert_allclose(ev["Dmin_prev"], ev["Dmin_range"] - paid, rtol=0, atol=1e-15)


def test_a_held_future_packet_does_not_drop_the_others():
    """A packet stamped ahead waits; the ordinary packets taken in the same tick behind it are
    credited at once, each exactly once."""
    cfg = cfg_of()
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    net.deliver(T0 + 0.1, peer.seal(T0 + 0.4, (-0.04,), 3e-4))      # stamped 0.3 s ahead
    for q in range(5):
        net.deliver(T0 + 0.1, peer.seal(T0 + 0.05 + 0.001 * q, (-0.05,), 1e-5 * (q + 1)))
    net.deliver(T0 + 0.5, peer.seal(T0 + 0.45, (-0.05,), 1e-5))       # an event after the held one's turn
    with s:
        s.run(duration=0.6)
    ev = table(s.events)
    first = ev["dEy"][ev["t"] < T0 + 0.2]
    assert first.sum() == pytest.approx(1.5e-4, rel=1e-12)
    assert ev["dEy"].sum() == pytest.approx(1.5e-4 + 3e-4 + 1e-5, rel=1e-12)
    assert len(s.servo.data()) == int(round(0.6 / s.Ts)) + 1          # run(duration=...) is obeyed


def test_the_fake_clock_run_has_no_misses_and_exact_periods():
    cfg = cfg_of()
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    with s:
        m = s.run(duration=0.5)
    per = s.periods.kept()
    assert len(per) == 500 and m["deadline_misses"] == 0
    assert np.all(per >= s.Ts - 1e-5) and np.all(per <= s.Ts + 1e-4)
    late = s.lateness.kept()
    assert np.all(late >= 0.0) and np.all(late < 1e-4)


def test_overflow_of_several_events_leaves_summed_with_the_next_packet():
    cfg = cfg_of("slave.Ebar=0.01", "slave.E0=0.01", "pspm.echo=true")
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    for q in range(40):                                # two packets per period, a tick apart
        t_send = T0 + 0.02 * q
        net.deliver(t_send + 0.0105, peer.seal(t_send, (-0.05,), 2e-3))
        net.deliver(t_send + 0.0115, peer.seal(t_send + 0.001, (-0.05,), 2e-3))
    with s:
        s.run(duration=1.0)
    ev = table(s.events)
    got = np.array([p.dE for p in net.opened])
    t_got = np.array([p.t_send for p in net.opened])
    nxt = np.searchsorted(t_got, ev["t"] - 1e-9)
    dex = ev["dEx"] > 0
    assert np.any(np.diff(nxt[dex]) == 0), "two overflowing events must share a packet"
    want = np.zeros(len(got))
    np.add.at(want, nxt, ev["dEx"])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-18)


def test_a_peer_over_the_caps_stops_the_side_with_a_fault():
    cfg = cfg_of("slave.Ebar=1.0", "master.Ebar=1.0")
    cfg["runtime"].update(event_cap=1e-5, cap_violations=3)
    fc = FakeClock()
    s, peer, net = make_side(cfg, 2, fc)
    script(peer, net, np.full(190, -0.05), dE=1e-3)
    with s:
        s.run(duration=1.0)
    sv = table(s.servo)
    assert s.fault is not None and "event cap" in s.fault
    assert s.stop is True
    assert sv["t"][-1] < T0 + 0.1                           # stopped at the third violation
    assert table(s.events)["dEy"].max() <= 1e-5 + 1e-18


class Hooks:
    """A stand-in device exposing only the optional hooks under test."""


def bare_side(*sets):
    fc = FakeClock()
    s, _, _ = make_side(cfg_of(*sets), 2, fc)
    return s


def test_path_dissipation_read_and_reset():
    s = bare_side()
    dev = Hooks()
    dev.dissipation = 0.2
    s.dev = dev
    assert s._dissipation() == 0.2 and dev.dissipation == 0.0
    assert s._dissipation() == 0.0
    s.dev = Hooks()
    assert np.isnan(s._dissipation())
    s.sock.close()


@pytest.mark.parametrize("enc", [0.0, 1e-4])
def test_a_watchdog_cut_is_booked_as_the_force_up_to_the_cut_and_none_after(enc):
    s = bare_side(f"slave.encoder={enc}")
    K = s.K
    x_prev, xc, x, ybar = np.array([0.01]), np.array([0.013]), np.array([0.02]), np.array([-0.01])
    tau = np.array([-1.5])
    dev = Hooks()
    dev.take_cut = lambda: xc.copy()
    s.dev = dev
    from pspm.core import side as ctl

    def book(app):
        """The side's booking of one tick (``Side._book_tick``): (held dissipation, budget) [J]."""
        s.st = ctl.new_state(s.p, ybar, 2)
        s._book_tick(app, tau.copy(), x_prev, x, 1e-3)
        return s.st.sc[ctl.S_HELD], s.st.sc[ctl.S_BUDGET]

    app = tau.copy()
    h, b = book(app)
    # the force over x_prev -> xc, none over xc -> x; the spring's change over the whole path
    want = -tau[0] * (xc[0] - x_prev[0]) - (spring(x, ybar, K) - spring(x_prev, ybar, K))[0]
    assert h == pytest.approx(want, rel=1e-12)
    assert b == pytest.approx(enc * 1.5, rel=1e-12, abs=0.0)             # one change of force: tau -> 0
    assert np.all(app == 0.0) and s.cut_ticks == 1
    # no cut: the force held over the whole tick
    dev.take_cut = lambda: None
    app = tau.copy()
    h, b = book(app)
    want = -tau[0] * (x[0] - x_prev[0]) - (spring(x, ybar, K) - spring(x_prev, ybar, K))[0]
    assert h == pytest.approx(want, rel=1e-12) and b == 0.0
    assert np.all(app == tau) and s.cut_ticks == 1
    s.sock.close()
