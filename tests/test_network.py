"""The channel model and the receiver rule: schedules on known cases, a hand-computed delay
trace, duplicates credited once, determinism from the seed."""
import numba
import numpy as np
import pytest
from conftest import simulate_scenario

from pspm.network import ACCEPT, DUPLICATE, STALE, classify, make_schedule, read_trace

#: the simulator's runs: its loop selects the method's hooks at compile time (numba's overloads), so
#: they need the compiler (the core's mutation runs set NUMBA_DISABLE_JIT=1: tools/mutation/core.toml)
needs_jit = pytest.mark.skipif(numba.config.DISABLE_JIT, reason="needs numba's compiler (NUMBA_DISABLE_JIT=1)")

PERIOD, TS = 0.005, 0.001


def schedule(seed=0, *, n_sent=200, n_ticks=10 ** 6, loss=0.0, duplicate=0.0, direction=0, **delay):
    delay.setdefault("kind", "uniform")
    delay.setdefault("min", 0.1)
    delay.setdefault("max", 0.7)
    return make_schedule(np.random.default_rng(seed), n_sent=n_sent, period=PERIOD, Ts=TS, n_ticks=n_ticks,
                         delay_spec=delay, loss=loss, duplicate=duplicate, direction=direction)


def receive(seq):
    """The receiver rule applied to copies in arrival order: list of classify() results."""
    newest, seen, out = -1, set(), []
    for q in seq:
        c = classify(int(q), newest, q in seen)
        out.append(c)
        if c != DUPLICATE:
            seen.add(q)
        if c == ACCEPT:
            newest = int(q)
    return out


def test_classify_rule():
    assert classify(5, -1, False) == ACCEPT
    assert classify(5, 4, False) == ACCEPT
    assert classify(3, 4, False) == STALE
    assert classify(4, 4, False) == STALE       # only strictly newer packets carry a position
    assert classify(7, 4, True) == DUPLICATE
    assert classify(2, 4, True) == DUPLICATE


def test_constant_delay_in_order():
    d = 0.0123
    s = schedule(kind="constant", min=d, max=d)
    assert s.n_sent == 200 and s.n_lost == 0
    assert np.array_equal(s.seq, np.arange(200))
    assert np.all(s.delay == d)
    # first servo tick at or after the arrival seq * period + delay
    assert np.array_equal(s.tick, np.ceil((np.arange(200) * PERIOD + d) / TS - 1e-9).astype(int))
    assert np.all(np.diff(s.tick) > 0)
    assert receive(s.seq) == [ACCEPT] * 200


@needs_jit
def test_constant_delay_sim_all_accepted_in_order():
    res = simulate_scenario("contact", "duration=2.0", 'network.delay.kind="constant"', "network.delay.min=0.05",
                            "network.delay.max=0.05")
    for net in res.network.values():
        # sent at 0, 5, ..., 2000 ms; those arriving by t = 2 s (tick 2000) are received
        n_in = sum(1 for q in range(net["sent"]) if q * 5 + 50 <= 2000)
        assert (net["arrived"], net["accepted"], net["stale"], net["duplicates"], net["lost"]) == (n_in, n_in, 0, 0, 0)
        assert net["mean_accepted_interval"] == pytest.approx(PERIOD, rel=1e-9)
    for s in range(2):
        e = res.events[s]
        assert len(e["t"]) == n_in
        # one event per packet, PERIOD apart, first at the delay
        assert np.allclose(e["t"], 0.05 + PERIOD * np.arange(n_in), atol=1e-12)


@pytest.mark.parametrize("duplicate", [0.0, 1.0])
def test_total_loss(duplicate):
    s = schedule(loss=1.0, duplicate=duplicate)
    assert len(s.tick) == len(s.seq) == len(s.delay) == 0
    assert s.n_lost == (2 if duplicate else 1) * 200


@needs_jit
def test_total_loss_sim():
    res = simulate_scenario("contact", "duration=1.0", "network.loss=1.0")
    for net in res.network.values():
        assert (net["arrived"], net["accepted"], net["lost"]) == (0, 0, net["sent"])
        assert net["mean_accepted_interval"] is None
    assert all(len(e["t"]) == 0 for e in res.events)


def test_duplicate_every_packet_twice():
    s = schedule(duplicate=1.0)
    assert len(s.seq) == 400 and s.n_lost == 0
    assert np.array_equal(np.bincount(s.seq), np.full(200, 2))
    c = receive(s.seq)
    assert c.count(DUPLICATE) == 200
    assert c.count(ACCEPT) + c.count(STALE) == 200


def test_partial_loss_rate():
    s = schedule(n_sent=20000, loss=0.3)
    assert s.n_lost + len(s.seq) == 20000
    # binomial: 5 standard deviations
    assert abs(s.n_lost - 6000) <= 5 * np.sqrt(20000 * 0.3 * 0.7)


def test_uniform_delays_in_range_and_arrival_order():
    s = schedule(n_sent=2000, duplicate=0.3)
    assert np.all((s.delay >= 0.1) & (s.delay <= 0.7))
    assert np.all(np.diff(s.tick) >= 0)                              # arrival order
    arrive = s.seq * PERIOD + s.delay
    assert np.all(s.tick >= np.ceil(arrive / TS - 1e-9))
    assert np.all(s.tick - 1 < arrive / TS + 1e-9)


def test_late_copies_never_received():
    s = schedule(kind="constant", min=0.1, max=0.1, n_ticks=500)
    assert np.all(s.tick < 500)
    assert np.array_equal(s.seq, np.arange(len(s.seq)))
    assert len(s.seq) == sum(1 for q in range(200) if q * 5 + 100 < 500)


def test_same_seed_same_schedule_different_seed_different():
    kw = {"n_sent": 500, "loss": 0.2, "duplicate": 0.3}
    a, b, c = schedule(7, **kw), schedule(7, **kw), schedule(8, **kw)
    for f in ("tick", "seq", "delay"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert a.n_lost == b.n_lost
    assert not (len(a.seq) == len(c.seq) and np.array_equal(a.seq, c.seq) and np.array_equal(a.delay, c.delay))


# --- a delay trace with a known swap pattern ----------------------------------------------------
#
# 1->2 delays cycle (12, 3, 3, 3) ms; packets leave every 5 ms, so packet 4m + j arrives at
#   j = 0: 20m + 12,  j = 1: 20m + 8,  j = 2: 20m + 13,  j = 3: 20m + 18   [ms]
# i.e. in the order 4m+1, 4m, 4m+2, 4m+3: packet 4m arrives after 4m+1 was accepted and is
# stale; the other three are accepted.  No two copies arrive in the same millisecond.
# 2->1 delays are a constant 4 ms: everything accepted in order.
TRACE = """# one-way delays [s]: master->slave, slave->master
0.012, 0.004
0.003, 0.004
0.003, 0.004   # trailing comment
0.003, 0.004
"""


@pytest.fixture
def trace_file(tmp_path):
    p = tmp_path / "delays.csv"
    p.write_text(TRACE)
    return p


def test_trace_schedule_by_hand(trace_file):
    spec = {"kind": "trace", "min": 0.0, "max": 0.0, "_trace": read_trace(trace_file)}
    s = make_schedule(np.random.default_rng(0), n_sent=8, period=PERIOD, Ts=TS, n_ticks=1000, delay_spec=spec,
                      loss=0.0, duplicate=0.0, direction=0)
    assert s.seq.tolist() == [1, 0, 2, 3, 5, 4, 6, 7]
    assert s.tick.tolist() == [8, 12, 13, 18, 28, 32, 33, 38]
    assert receive(s.seq) == [ACCEPT, STALE, ACCEPT, ACCEPT, ACCEPT, STALE, ACCEPT, ACCEPT]
    s = make_schedule(np.random.default_rng(0), n_sent=8, period=PERIOD, Ts=TS, n_ticks=1000, delay_spec=spec,
                      loss=0.0, duplicate=0.0, direction=1)
    assert s.seq.tolist() == list(range(8))
    assert s.tick.tolist() == [5 * q + 4 for q in range(8)]


@needs_jit
def test_trace_sim_counts_by_hand(trace_file):
    # 1 s: packets 0..199 (sent 0 .. 995 ms), the last arrives at 980 + 18 = 998 ms <= 1000 ms
    res = simulate_scenario("contact", "duration=1.0", 'network.delay.kind="trace"',
                            f'network.delay.file="{trace_file}"')
    n12, n21 = res.network["1->2"], res.network["2->1"]
    assert (n12["sent"], n12["arrived"], n12["accepted"], n12["stale"], n12["duplicates"], n12["lost"]) == \
        (200, 200, 150, 50, 0, 0)
    assert (n21["sent"], n21["arrived"], n21["accepted"], n21["stale"], n21["duplicates"]) == (200, 200, 200, 0, 0)
    # slave events at the arrivals of the accepted packets (4m+1, 4m+2, 4m+3)
    want = sorted(20 * m + j for m in range(50) for j in (8, 13, 18))
    assert np.allclose(res.events[1]["t"], np.array(want) * 1e-3, atol=1e-12)


@needs_jit
def test_trace_same_tick_superseded_counts_as_stale(tmp_path):
    # delays (6, 1) ms: packet 2m arrives at 10m + 6 ms, packet 2m + 1 at 10m + 5 + 1 -- the same
    # tick.  Both are newer than anything accepted before, but only the newer one's position can
    # be used: one accepted (one event) and one dropped (stale) per pair, all 200 counted.
    p = tmp_path / "same_tick.csv"
    p.write_text("0.006\n0.001\n")
    res = simulate_scenario("contact", "duration=1.0", 'network.delay.kind="trace"', f'network.delay.file="{p}"')
    n = res.network["1->2"]
    assert (n["arrived"], n["accepted"], n["stale"], n["duplicates"]) == (200, 100, 100, 0)
    assert n["arrived"] == n["accepted"] + n["stale"] + n["duplicates"]
    e = res.events[1]
    assert np.allclose(e["t"], (10 * np.arange(100) + 6) * 1e-3, atol=1e-12)


@needs_jit
def test_counts_partition_arrivals_no_same_tick(trace_file):
    res = simulate_scenario("contact", "duration=1.0", 'network.delay.kind="trace"',
                            f'network.delay.file="{trace_file}"', "network.duplicate=0.5", "network.loss=0.2")
    for n in res.network.values():
        assert n["arrived"] == n["accepted"] + n["stale"] + n["duplicates"]


# --- duplicates: counted, and their energy credited once ---------------------------------------

def _shuffling_run(dup, *extra):
    # stabilize: the shaking fills both reservoirs, overflow is shuffled across (dEx > 0)
    return simulate_scenario("stabilize", "duration=6.0", f"network.duplicate={dup}", *extra)


CONST = ('network.delay.kind="constant"', "network.delay.min=0.2", "network.delay.max=0.2")


@needs_jit
def test_duplicates_counted_and_energy_credited_once():
    r0, r1 = _shuffling_run(0.0, *CONST), _shuffling_run(1.0, *CONST)
    for d in ("1->2", "2->1"):
        a, b = r0.network[d], r1.network[d]
        assert b["duplicates"] == a["arrived"]               # every arrived packet arrives twice
        assert b["arrived"] == 2 * a["arrived"]
        assert (b["accepted"], b["stale"]) == (a["accepted"], a["stale"])
        assert a["stale"] == 0
    for s in range(2):
        for k in ("t", "dEy", "dEx", "E", "ybar"):
            assert np.array_equal(r0.events[s][k], r1.events[s][k])
    sent = [float(np.sum(r1.events[s]["dEx"])) for s in range(2)]
    recv = [float(np.sum(r1.events[s]["dEy"])) for s in range(2)]
    assert sent[0] > 0.01 and sent[1] > 0.0                  # the check is not vacuous
    for s, o in ((1, 0), (0, 1)):
        # received by s = carried by the packets of o that arrived (in time), each counted once
        n_in = r1.network[f"{o + 1}->{s + 1}"]["accepted"]
        carried = float(np.sum(r1.sent_dE[o][:n_in]))
        assert recv[s] == pytest.approx(carried, rel=1e-12, abs=1e-15)
        assert recv[s] <= sent[o] * (1 + 1e-12)


@pytest.mark.parametrize("seed", [1, 2])
@needs_jit
def test_duplicates_random_delays_never_credit_more_than_sent(seed):
    res = _shuffling_run(1.0, f"seed={seed}")
    assert res.events[0]["dEx"].sum() > 0.01                  # the master's overflow is shuffled
    for s, o in ((1, 0), (0, 1)):
        e_r, e_o = res.events[s], res.events[o]
        # up to every reception time, credited <= sent by the other side before then
        sent_cum = np.concatenate([[0.0], np.cumsum(e_o["dEx"])])
        before = sent_cum[np.searchsorted(e_o["t"], e_r["t"], side="left")]
        assert np.all(np.cumsum(e_r["dEy"]) <= before * (1 + 1e-12) + 1e-15)
        assert res.network[f"{o + 1}->{s + 1}"]["duplicates"] > 0


# --- the IIR interpolation (Sec. III) ----------------------------------------------------------

@pytest.mark.parametrize("fc,T", [(2.0, 0.005), (0.5, 0.001), (20.0, 0.02)])
def test_iir_step_response_is_first_order(fc, T):
    """z <- z + alpha (y - z), alpha = 1 - exp(-2 pi fc T): after n periods of a unit step
    z = 1 - (1 - alpha)^n = 1 - exp(-2 pi fc n T), the first-order low-pass sampled exactly;
    63 % of the step after one time constant 1 / (2 pi fc)."""
    from pspm.network import iir_alpha, iir_step

    a = iir_alpha(fc, T)
    assert 0.0 < a <= 1.0
    z, y = np.zeros(2), np.array([1.0, -2.0])
    for n in range(1, 200):
        iir_step(z, y, a)
        np.testing.assert_allclose(z, y * (1.0 - np.exp(-2 * np.pi * fc * n * T)), rtol=1e-12, atol=1e-15)
    assert np.all(np.abs(z) <= np.abs(y))           # never overshoots


@needs_jit
def test_iir_events_follow_the_filter_of_the_latest_packet():
    """With pspm.iir the slave's events are every network period and each y is the filter
    recursion on the newest master packet received by then (its position: the master's reading
    at its send tick), from the run's own logs."""
    from pspm.network import iir_alpha

    res = simulate_scenario("contact", "pspm.iir=true", "duration=20.0", "network.loss=0.2", "network.duplicate=0.2")
    cfg = res.config
    Ts, T = 1.0 / cfg["servo_rate"], cfg["network"]["period"]
    a = iir_alpha(cfg["pspm"]["iir_cutoff"], T)
    e, pk = res.events[1], res.packets
    m = (pk["side"] == 1) & (pk["arrivals"] > 0)
    seq = pk["seq"][m].astype(int)
    tick = np.maximum(np.ceil(pk["t_arrival"][m] / Ts - 1e-9), np.ceil(pk["t_send"][m] / Ts - 1e-9) + 1)
    x_sent = res.servo["xr"][0][np.rint(pk["t_send"][m] / Ts).astype(int), 0]
    ev_tick = np.rint(e["t"] / Ts)
    pt = round(T / Ts)
    on_period = ev_tick % pt == 0
    # an event every period once started (and charge events in between, at the same y)
    assert np.all(np.diff(ev_tick[on_period]) == pt)
    z = res.servo["xr"][1][0, 0]                         # the filter starts at the first reading
    newest, y_prev = -1, None
    for k, te in enumerate(ev_tick):
        if not on_period[k]:
            assert e["y"][k, 0] == y_prev                # a charge event: same y
            continue
        got = (tick <= te) & (seq > newest)
        if got.any():
            newest = seq[got].max()
        y_latest = x_sent[seq == newest][0]
        z = z + a * (y_latest - z)
        assert e["y"][k, 0] == pytest.approx(z, abs=1e-12)
        y_prev = e["y"][k, 0]
    assert on_period.sum() > 1000 and np.ptp(e["y"][:, 0]) > 0.01     # the master moved


@pytest.mark.parametrize("text,msg", [
    ("", "1 or 2 numeric columns"),                      # nothing
    ("# only a comment\n", "1 or 2 numeric columns"),
    ("0.1\n0.2, 0.3\n", "1 or 2 numeric columns"),       # rows of different widths
    ("0.1, 0.2, 0.3\n", "1 or 2 numeric columns"),       # three columns
    ("0.1\nabc\n", "line 2"),
    ("0.1\n-0.2\n", ">= 0"),
    ("0.1\nnan\n", "finite"),
])
def test_read_trace_rejects_bad_files(tmp_path, text, msg):
    f = tmp_path / "trace.txt"
    f.write_text(text)
    with pytest.raises(ValueError, match=msg):
        read_trace(f)


def test_read_trace_reads_one_or_two_columns(tmp_path):
    f = tmp_path / "t.txt"
    f.write_text("# delays\n0.1\n0.25  # late\n")
    np.testing.assert_array_equal(read_trace(f), [[0.1], [0.25]])
    f.write_text("0.1, 0.2\n0.3 0.4\n")
    np.testing.assert_array_equal(read_trace(f), [[0.1, 0.2], [0.3, 0.4]])


def test_schedule_follows_the_given_send_times():
    """A VE's packets leave at its own update times: each copy arrives at the first tick at or
    after send time + delay, and never on or before its send tick."""
    from pspm.network.channel import make_schedule

    rng = np.random.default_rng(5)
    Ts = 1e-3
    send = np.cumsum(rng.uniform(0.010, 0.050, 200))           # varying T_k [s]
    spec = {"kind": "uniform", "min": 0.05, "max": 0.2}
    sch = make_schedule(np.random.default_rng(1), n_sent=200, period=0.005, Ts=Ts, n_ticks=20000, delay_spec=spec,
                        loss=0.0, duplicate=0.3, send_times=send)
    assert len(sch.seq) > 200                                   # duplicates too
    want = np.maximum(np.ceil((send[sch.seq] + sch.delay) / Ts - 1e-9), np.ceil(send[sch.seq] / Ts - 1e-9) + 1)
    np.testing.assert_array_equal(sch.tick, want.astype(np.int64))
    assert np.all(sch.tick * Ts > send[sch.seq] + 0.05 - Ts)


def test_a_copy_never_arrives_on_its_send_tick():
    """Delays shorter than a servo period (down to 0): every copy is received one tick after
    it was sent at the earliest, whether the send times are the period's or a VE's own."""
    from pspm.network.channel import make_schedule

    Ts = 1e-3
    spec = {"kind": "uniform", "min": 0.0, "max": 0.0008}
    for send in (None, np.cumsum(np.random.default_rng(2).uniform(0.010, 0.050, 100))):
        sch = make_schedule(np.random.default_rng(3), n_sent=100, period=0.005, Ts=Ts, n_ticks=10 ** 6,
                            delay_spec=spec, loss=0.0, duplicate=0.0, send_times=send)
        sent_at = sch.seq * 0.005 if send is None else send[sch.seq]
        np.testing.assert_array_equal(sch.tick, np.ceil(sent_at / Ts - 1e-9).astype(np.int64) + 1)


def test_copies_arriving_after_the_run_are_the_late_ones():
    from pspm.network.channel import make_schedule

    spec = {"kind": "uniform", "min": 0.1, "max": 0.7}
    sch = make_schedule(np.random.default_rng(4), n_sent=400, period=0.005, Ts=1e-3, n_ticks=2000, delay_spec=spec,
                        loss=0.2, duplicate=0.3)
    assert len(sch.late_seq) > 20 and np.all(sch.tick < 2000)
    # a late copy: sent, not lost, after the end (its send time plus its delay beyond the last tick)
    assert np.all(sch.late_seq * 0.005 + sch.late_delay > 1.999 - 1e-9)
    assert len(sch.seq) + len(sch.late_seq) + sch.n_lost >= 400
