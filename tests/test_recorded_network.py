"""Networks as people record them: Gilbert-Elliott burst loss, ``ping -D`` and ``t, rtt`` traces.

- the measured burst lengths of the chain follow its geometric law (a chi-square test with a
  fixed seed), its loss rate and good runs too; its chain goes on across calls, as in the relay;
- the default loss model draws exactly what it always drew, and the resolved config of a run
  without the new keys is what it always was (``test_pspm_identical`` checks whole runs);
- the relay's losses under the chain are exactly the model's, replayed offline;
- ``ping -D`` output and a CSV are read to their samples and losses; a packet's one-way delay is
  the sample last measured before its send time times the fraction, looped or stretched;
- ``pspm trace stats`` prints what it read; the shipped trace and ``teleop-wan`` run.
"""
import math

import numpy as np
import pytest
from conftest import run_cli
from test_relay import drain, net_cfg, running_relay, send_paced

from pspm.network.channel import GilbertElliott, draw_copies, load_delay_spec, make_schedule
from pspm.network.recorded import bursts, fit_gilbert, read_recorded, recorded_delay, trace_stats
from pspm.scenarios import ConfigError, resolve

CONST = {"kind": "constant", "min": 0.01, "max": 0.01}
#: chi-square critical value at significance 0.001 by degrees of freedom
CHI2_999 = {5: 20.52, 6: 22.46, 7: 24.32, 8: 26.12, 9: 27.88, 10: 29.59}


def chi_square(lengths, q, kmax):
    """Chi-square of run lengths against the geometric law P(k) = q (1 - q)^(k-1), k = 1..kmax-1
    and the tail k >= kmax; returns (statistic, degrees of freedom)."""
    n = len(lengths)
    obs = [np.sum(lengths == k) for k in range(1, kmax)] + [np.sum(lengths >= kmax)]
    exp = [n * q * (1 - q) ** (k - 1) for k in range(1, kmax)] + [n * (1 - q) ** (kmax - 1)]
    assert min(exp) >= 5            # the test's own validity
    return sum((o - e) ** 2 / e for o, e in zip(obs, exp, strict=True)), kmax - 1


@pytest.mark.parametrize("p, r, seed", [(0.05, 0.25, 1), (0.01, 0.5, 2), (0.1, 0.1, 3)])
def test_burst_lengths_are_geometric(p, r, seed):
    n = 200_000
    ge = GilbertElliott(p=p, r=r)              # loss_good 0, loss_bad 1: bursts = bad sojourns
    _, _, lost = draw_copies(np.random.default_rng(seed), np.arange(n), delay_spec=CONST, loss=0.0,
                             duplicate=0.0, loss_model=ge)
    b = bursts(~lost)
    kmax = max(k for k in range(2, 12) if len(b) * (1 - r) ** (k - 1) >= 5)
    stat, dof = chi_square(b, r, kmax)
    assert stat < CHI2_999[dof] if dof in CHI2_999 else stat < dof + 4 * math.sqrt(2 * dof)
    # the mean burst 1/r, the good runs geometric with p, the loss rate p/(p+r): within 4 sigma
    sd_mean = math.sqrt(1 - r) / r / math.sqrt(len(b))
    assert abs(b.mean() - 1 / r) < 4 * sd_mean
    good = bursts(lost)                          # runs of received packets
    assert abs(good.mean() - 1 / p) < 4 * math.sqrt(1 - p) / p / math.sqrt(len(good))
    assert ge.loss_rate == pytest.approx(p / (p + r))
    assert abs(lost.mean() - p / (p + r)) < 0.02 * p / (p + r) + 4 * math.sqrt(p / (p + r) / n * (2 / r))
    # the fitted chain of stats is the model's
    fp, fr = fit_gilbert(~lost)
    assert fp == pytest.approx(p, rel=0.1) and fr == pytest.approx(r, rel=0.1)


def test_loss_in_both_states_gives_the_mixture_rate():
    ge = GilbertElliott(p=0.02, r=0.08, loss_good=0.01, loss_bad=0.6)
    n = 200_000
    _, _, lost = draw_copies(np.random.default_rng(5), np.arange(n), delay_spec=CONST, loss=0.0, duplicate=0.0,
                             loss_model=ge)
    want = 0.8 * 0.01 + 0.2 * 0.6
    assert ge.loss_rate == pytest.approx(want)
    assert abs(lost.mean() - want) < 0.01


def test_the_chain_goes_on_across_calls_as_in_the_relay():
    a, b = GilbertElliott(p=0.1, r=0.3), GilbertElliott(p=0.1, r=0.3)
    ra, rb = np.random.default_rng(9), np.random.default_rng(9)
    whole = a.states(ra, 500)
    one_by_one = np.concatenate([b.states(rb, 1) for _ in range(500)])
    assert np.array_equal(whole, one_by_one) and whole.any() and not whole.all()


def test_default_loss_model_draws_what_it_always_drew():
    spec = {"kind": "uniform", "min": 0.1, "max": 0.7}
    seqs = np.arange(2000)
    got = draw_copies(np.random.default_rng(4), seqs, delay_spec=spec, loss=0.2, duplicate=0.3,
                      t_send=seqs * 0.005)
    rng = np.random.default_rng(4)           # the model as it was: duplication, delays, loss
    dup = rng.random(2000) < 0.3
    cs = np.concatenate([seqs, seqs[dup]])
    delays = rng.uniform(0.1, 0.7, len(cs))
    lost = rng.random(len(cs)) < 0.2
    for g, w in zip(got, (cs, delays, lost), strict=True):
        assert np.array_equal(g, w)
    base = resolve("contact")["network"]
    assert set(base) == {"period", "loss", "duplicate", "delay"}            # no new keys unless used
    assert set(base["delay"]) == {"kind", "min", "max", "file"}


def test_config_of_the_new_models():
    net = resolve("contact", ['network.loss_model="gilbert"', "network.gilbert.p=0.02"])["network"]
    assert net["loss_model"] == "gilbert" and net["gilbert"] == {"p": 0.02, "r": 0.3, "loss_good": 0.0,
                                                                 "loss_bad": 1.0}
    with pytest.raises(ConfigError, match=r"^network.loss: must be 0 with network.loss_model = 'gilbert'"):
        resolve("teleop-demo", ['network.loss_model="gilbert"'])
    with pytest.raises(ConfigError, match=r"^network.gilbert.r: p \+ r must be > 0"):
        resolve("contact", ['network.loss_model="gilbert"', "network.gilbert.p=0", "network.gilbert.r=0"])
    with pytest.raises(ConfigError, match=r"^network.gilbert.p: must be <= 1"):
        resolve("contact", ["network.gilbert.p=1.5"])
    with pytest.raises(ConfigError, match=r"^network.delay.file: required when network.delay.kind = 'recorded'"):
        resolve("contact", ['network.delay.kind="recorded"'])
    with pytest.raises(ConfigError, match=r"^network.recorded.fit: must be one of"):
        resolve("teleop-wan", ['network.recorded.fit="squash"'])


def test_relay_losses_are_the_models_exactly():
    n = 400
    cfg = resolve("contact", ["network.delay.kind=\"constant\"", "network.delay.min=0.0", "network.delay.max=0.0",
                              'network.loss_model="gilbert"', "network.gilbert.p=0.08", "network.gilbert.r=0.3"],
                  seed=11)
    with running_relay(cfg) as (relay, master, slave):
        assert relay.channel()["loss_model"] == "gilbert"
        send_paced(master, relay.listen_master_addr, n)
        rows = drain(relay, slave, "1->2", n)
    got = np.zeros(n, bool)
    got[[r[0] for r in rows]] = True
    # offline: the relay's stream of its direction (its rng spawned from the seed), one datagram a call
    rng = np.random.default_rng(11).spawn(2)[0]
    ge = GilbertElliott.from_config(cfg["network"])
    want = np.array([not draw_copies(rng, [i], delay_spec=CONST, loss=0.0, duplicate=0.0, loss_model=ge,
                                     t_send=[0.0])[2][0] for i in range(n)])
    assert np.array_equal(got, want)
    assert 10 < (~got).sum() < 120 and len(bursts(got)) < (~got).sum()      # losses, some in bursts


def test_a_live_loss_switches_the_relay_to_bernoulli():
    cfg = resolve("contact", ['network.loss_model="gilbert"'])
    with running_relay(cfg) as (relay, _, _):
        ch = relay.set_channel(loss=0.25)
        assert "loss_model" not in ch and ch["loss"] == 0.25
    with running_relay(net_cfg(loss=0.1)) as (relay, _, _):
        assert "loss_model" not in relay.channel()


PING = """\
PING host.example (192.0.2.1) 56(84) bytes of data.
[1734600000.100000] 64 bytes from host.example (192.0.2.1): icmp_seq=1 ttl=57 time=100.0 ms
[1734600000.300000] 64 bytes from host.example (192.0.2.1): icmp_seq=2 ttl=57 time=120.4 ms
[1734600000.700000] no answer yet for icmp_seq=3
[1734600000.900000] 64 bytes from host.example (192.0.2.1): icmp_seq=5 ttl=57 time=90 ms
[1734600001.100000] 64 bytes from host.example (192.0.2.1): icmp_seq=6 ttl=57 time=0.5 ms

--- host.example ping statistics ---
6 packets transmitted, 4 received, 33.3333% packet loss, time 1000ms
rtt min/avg/max/mdev = 0.5/77.7/120.4/45.1 ms
"""


def test_ping_output_read_to_samples_and_losses(tmp_path):
    f = tmp_path / "ping.txt"
    f.write_text(PING)
    r = read_recorded(f)
    assert r.format == "ping"
    assert r.t.tolist() == pytest.approx([0.0, 0.2, 0.8, 1.0], abs=1e-9)
    assert r.rtt.tolist() == pytest.approx([0.1, 0.1204, 0.09, 0.0005], rel=1e-12)
    assert r.received.tolist() == [True, True, False, False, True, True]     # 3 (no answer) and 4 missing
    assert r.period == pytest.approx(0.2) and r.span == pytest.approx(1.2)
    s = trace_stats(f)
    assert (s["probes"], s["samples"], s["lost"], s["bursts"], s["burst_max"]) == (6, 4, 2, 1, 2)
    assert s["rtt"]["max"] == pytest.approx(0.1204) and s["delay"]["min"] == pytest.approx(0.00025)
    assert s["rtt"]["p50"] == pytest.approx(np.percentile([0.1, 0.1204, 0.09, 0.0005], 50))


def test_csv_read_and_errors(tmp_path):
    f = tmp_path / "rtt.csv"
    f.write_text("t,rtt\n10.0,0.2\n10.5,0.3\n11.0,\n11.5,nan\n12.0,0.25  # after the outage\n")
    r = read_recorded(f)
    assert r.format == "csv" and r.t.tolist() == [0.0, 0.5, 2.0] and r.rtt.tolist() == [0.2, 0.3, 0.25]
    assert r.received.tolist() == [True, True, False, False, True]
    for text, msg in (("t,rtt\n1,2,3\n", "line 2: expected two columns t, rtt"),
                      ("1,0.1\nx,0.2\n", "line 2: expected a time"),
                      ("1,0.1\n2,slow\n", "line 2: expected a round trip"),
                      ("2,0.1\n1,0.2\n", "times must not decrease"),
                      ("1,-0.1\n", "line 1: times must be finite and round trips >= 0 s"),
                      ("t,rtt\n", "no samples")):
        f.write_text(text)
        with pytest.raises(ValueError, match=msg):
            read_recorded(f)


def test_delay_is_the_last_sample_scaled_looped_or_stretched(tmp_path):
    f = tmp_path / "rtt.csv"
    f.write_text("0,0.2\n1,0.4\n2,0.6\n")           # span 3 s (one period after the last sample)
    r = read_recorded(f)
    t = np.array([0.0, 0.99, 1.0, 2.5, 3.0, 4.2, 8.9])
    assert recorded_delay(r, t).tolist() == pytest.approx([0.1, 0.1, 0.2, 0.3, 0.1, 0.2, 0.3])
    assert recorded_delay(r, t, one_way=0.25).tolist() == pytest.approx([0.05, 0.05, 0.1, 0.15, 0.05, 0.1, 0.15])
    # stretched over a 6 s run: each sample holds 2 s
    assert recorded_delay(r, [0.0, 1.9, 2.0, 5.9], fit="stretch", duration=6.0).tolist() == \
        pytest.approx([0.1, 0.1, 0.2, 0.3])
    # the simulator's schedule: each arriving copy's delay is its send time's sample
    spec = load_delay_spec({"kind": "recorded", "min": 0.0, "max": 0.0, "file": str(f)},
                           recorded={"one_way": 0.5, "fit": "loop"}, duration=6.0)
    sch = make_schedule(np.random.default_rng(0), n_sent=1200, period=0.005, Ts=0.001, n_ticks=10 ** 6,
                        delay_spec=spec, loss=0.0, duplicate=0.0)
    assert np.array_equal(sch.delay, recorded_delay(r, sch.seq * 0.005))
    assert set(np.round(sch.delay, 12)) == {0.1, 0.2, 0.3}


def test_pspm_trace_stats_and_the_shipped_scenario(tmp_path, capsys):
    cfg = resolve("teleop-wan")
    assert run_cli("trace", "stats", cfg["network"]["delay"]["file"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("wan-ping.txt: ping, 1194 samples of 1200 probes over 60.00 s (every 50.00 ms, 20.00 /s)")
    assert out[3].strip().startswith("loss            6 of 1200 (0.50 %) in 4 bursts")
    assert "network.gilbert.p =" in out[4]
    assert run_cli("trace", "stats", tmp_path / "none.txt") == 2
    assert "cannot read" in capsys.readouterr().err
    run = tmp_path / "wan"
    assert run_cli("run", "teleop-wan", "--out", run, "--no-plot", "--set", "duration=2.0") == 0
    import json
    m = json.loads((run / "summary.json").read_text())
    assert m["config"]["network"]["loss_model"] == "gilbert"
    net = m["metrics"]["network"]["1->2"]
    assert net["lost"] > 0 and net["sent"] == 400


def test_relay_delays_from_a_recording(tmp_path):
    f = tmp_path / "rtt.csv"
    f.write_text("t,rtt\n0,0.06\n0.5,0.06\n")           # one-way 30 ms throughout
    cfg = resolve("contact", ['network.delay.kind="recorded"', f'network.delay.file="{f}"'], seed=2)
    with running_relay(cfg) as (relay, master, slave):
        send_paced(master, relay.listen_master_addr, 40)
        rows = drain(relay, slave, "1->2", 40)
    assert len(rows) == 40                               # no loss in this config
    lat = np.array([t_rx - t_tx for _, t_tx, t_rx, _ in rows])
    assert lat.min() >= 0.03 - 1e-3                      # the lower bound only: no timed tests
