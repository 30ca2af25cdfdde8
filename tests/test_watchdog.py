"""The device watchdog (``device.watchdog``) and the booking of a cut force, on a fake clock.

Both sides run in-process, each in a thread, on one virtual clock (``virtual_time``: one loop
runs at a time, a stall is time that passes while its loop does not run), with hardware-like
simulated devices (``SimDevice`` with that clock: their physics go on through a stall under
the last force, until the watchdog cuts it) and real loopback UDP between them.  The scenario:
friction 0 (so that nothing but the controller can absorb what a stale force did), the operator
presses the master forward with 2 N (the slave on its wall, the coupling force -2 N on the
master) and pulls back with 2 N from 1.6 s; the stall starts then, when the stale coupling
force and the operator pull the same way.  With the watchdog every run passes the shared
checker and the project's exact controller check (the force applied over each part of each
tick, from the device's record of its cuts); without it the 100 ms stall of the master leaves a
debt that the reservoir and the coupling spring cannot pay.  No wall-clock time is asserted.
"""
import os
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import read_csv
from virtual_time import VirtualTime

from pspm.runtime.devices import SimDevice
from pspm.runtime.side import Side
from pspm.runtime.teleop import free_ports
from pspm.scenarios import ConfigError, resolve

HOST = "127.0.0.1"
HANG = 120.0              # [s] join timeout of a loop thread: a guard against a hang only
STALL_AT = 1.60           # [s] after the start of the virtual clock
#: no friction; echo off (so that the reservoirs do not shuffle the overflow back and forth); the
#: operator presses forward, then pulls back from 1.6 s
STALL_SETS = ("duration=2.2", "pspm.echo=false", "master.friction=0", "slave.friction=0",
              'operator.phases=[{until=0.2, kind="release"}, {until=1.6, kind="push", force=2.0}, '
              '{until=10.0, kind="push", force=-2.0}]')
PLACES = {"master": ("master",), "slave": ("slave",), "both": ("master", "slave")}


def run_pair(out, sets=STALL_SETS, stalls=None):
    """Slave and master over loopback UDP on one virtual clock, with hardware-like devices;
    ``stalls`` {name: [(offset [s], duration [s]), ...]}.  Writes ``out/master``, ``out/slave``;
    returns (cfg, {name: (metrics, device)})."""
    cfg = resolve("teleop-demo", list(sets))
    vt = VirtualTime()
    key = os.urandom(32)
    p1, p2 = free_ports(2)
    parts = {n: vt.participant(n, (stalls or {}).get(n, ())) for n in ("slave", "master")}
    res = {}

    def go(side, name, bind, peer):
        part = parts[name]
        try:
            dev = SimDevice(cfg, side, clock=part.clock)
            with Side(cfg, side, bind=(HOST, bind), peer=(HOST, peer), key=key, device=dev, clock=part.clock,
                      sleep=part.sleep) as s:
                m = s.run()
                s.write(Path(out) / name, m)
                res[name] = (m, dev)
        except BaseException as exc:  # noqa: BLE001 - surfaced by the test, not lost in a thread
            res[name] = exc
        finally:
            part.done()

    threads = [threading.Thread(target=go, args=(2, "slave", p2, p1), daemon=True),
               threading.Thread(target=go, args=(1, "master", p1, p2), daemon=True)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(HANG)
        assert not th.is_alive(), "a side's loop hung"
    for name, r in res.items():
        if isinstance(r, BaseException):
            raise AssertionError(f"{name} failed: {r!r}") from r
    return cfg, res


def exact_controller_excess(d, side, cfg, cuts):
    """The project's exact check of one side's controller (control (2), PSPM, its network ports)
    seen from its robot, from the logs and the device's cuts: G(t) = sum_j a_j . dx_j + E +
    1/2 |x - ybar|_K^2 - (dEy - dEx - dEd so far), with a_j the force really applied over tick j
    (the logged control saturated at force_limit, and from a cut at x_c on, none: dx_j then ends
    at x_c), may grow over no window [t1, t2] by more than what the force held since the side's
    last event dissipated at t1 (harvested later).  Returns the largest such growth [J] and the
    number of ticks with a cut."""
    name = ("master", "slave")[side - 1]
    sc = cfg[name]
    h, a = read_csv(Path(d) / "servo.csv")
    sv = {c: a[:, i] for i, c in enumerate(h)}
    h, a = read_csv(Path(d) / "events.csv")
    ev = {c: a[:, i] for i, c in enumerate(h)}
    t, x, yb = sv["t"], sv[f"x{side}"], sv[f"ybar{side}"]
    K, lim = float(sc["K"]), float(sc["force_limit"])
    tau = np.clip(sv[f"tau{side}"], -lim, lim)
    x_end = x[1:].copy()                 # where the force of tick j stopped acting
    n_cut = 0
    for tc, xc in cuts:                  # a cut inside tick j: the force acted up to x_c only
        j = int(np.searchsorted(t, tc, side="left")) - 1
        if 0 <= j < len(t) - 1 and t[j] < tc <= t[j + 1]:
            x_end[j] = xc[0]
            n_cut += 1
    deliv = tau[:-1] * (x_end - x[:-1])
    spring = 0.5 * K * (x - yb) ** 2
    hj = -deliv - 0.5 * K * ((x[1:] - yb[:-1]) ** 2 - (x[:-1] - yb[:-1]) ** 2)
    net = np.concatenate([[0.0], np.cumsum(ev["dEy"] - ev["dEx"] - ev["dEd"])])
    eps = 0.25 / cfg["servo_rate"]
    k = np.searchsorted(ev["t"], t + eps, side="right")             # events done by each row
    G = np.concatenate([[0.0], np.cumsum(deliv)]) + sv[f"E{side}"] + spring - net[k]
    H = np.concatenate([[0.0], np.cumsum(hj)])
    last = np.searchsorted(t, np.concatenate([[t[0]], ev["t"]])[k] - eps)     # row of the latest event
    credit = np.maximum(H - H[last], 0.0)
    return float(np.max(G - np.minimum.accumulate(G + credit))), n_cut


def stall_margin(d, side, cfg, t_end):
    """The energy [J] the side could still have paid at its first event after a stall ending at
    ``t_end`` [s]: what that event had (E_prev + dEy + D_min + 1/2 |x - ybar_prev|_K^2) less the
    charge the stall left; negative: the debt it could not pay."""
    h, a = read_csv(Path(d) / "events.csv")
    ev = {c: a[:, i] for i, c in enumerate(h)}
    K = float(cfg[("master", "slave")[side - 1]]["K"])
    i = int(np.searchsorted(ev["t"], t_end - 1e-4))
    if ev["debt"][i] > 0:
        return -float(ev["debt"][i])
    return float(ev["E_prev"][i] + ev["dEy"][i] + ev["Dmin_prev"][i]
                 + 0.5 * K * (ev["x"][i] - ev["ybar_prev"][i]) ** 2)


def check_pair(checker, out, cfg, res, *, strict):
    """The shared checker on the per-side pair (``strict``: with --strict-controller), and the
    exact controller check of each side; returns ({check: result}, {name: exact excess})."""
    results, _ = checker(out, *(["--strict-controller"] if strict else []))
    by_name = {r["name"]: r for r in results}
    exact = {}
    for side, name in ((1, "master"), (2, "slave")):
        m, dev = res[name]
        exact[name], n_cut = exact_controller_excess(out / name, side, cfg, dev.cut_log)
        assert n_cut == dev.cuts == m["watchdog_cuts"], (name, n_cut, dev.cuts, m["watchdog_cuts"])
    return by_name, exact


# -- the config key ------------------------------------------------------------------------------
def test_watchdog_key_default_two_servo_periods_validated(tmp_path, capsys):
    from conftest import run_scenario_cli

    assert resolve("teleop-demo")["device"]["watchdog"] == pytest.approx(2e-3)
    assert resolve("teleop-demo", ["servo_rate=2000"])["device"]["watchdog"] == pytest.approx(1e-3)
    assert resolve("teleop-demo", ["device.watchdog=0"])["device"]["watchdog"] == 0.0
    assert resolve("teleop-demo", ["device.watchdog=0.01"])["device"]["watchdog"] == 0.01
    for bad, msg in (("-0.001", "device.watchdog: must be >= 0, got -0.001"),
                     ('"soon"', "device.watchdog: expected a number, got 'soon'"),
                     ("61", "device.watchdog: must be <= 60, got 61")):
        with pytest.raises(ConfigError) as e:
            resolve("teleop-demo", [f"device.watchdog={bad}"])
        assert str(e.value) == msg
        out = tmp_path / "run"
        assert run_scenario_cli("contact", out, f"device.watchdog={bad}") == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"pspm: error: {msg}"] and not out.exists()


# -- the device ---------------------------------------------------------------------------------
class Clock:
    def __init__(self):
        self.now = 50.0

    def __call__(self):
        return self.now


@pytest.mark.parametrize("encoder", [0.0, 1e-4])
def test_sim_device_cuts_a_force_not_renewed_and_says_where(encoder):
    """A hardware-like device: a force commanded once acts over the watchdog time (two ticks),
    then none (the robot coasts: its velocity stays, friction 0); the cut is reported once, at
    the position its encoder read at the cut; a new command renders again.  Watchdog 0: the force
    stays; the simulated-time device (advanced a tick per command) never cuts."""
    sets = ["master.friction=0", 'operator.phases=[{until=100.0, kind="release"}]', f"master.encoder={encoder}"]
    cfg = resolve("teleop-demo", sets)
    Ts, m = 1e-3, 0.6
    clk = Clock()
    dev = SimDevice(cfg, 1, clock=clk)
    dev.start()
    dev.read()
    dev.command(np.array([1.2]))
    clk.now += 10 * Ts                                  # the loop stalls for 10 ticks
    x, _, _ = dev.read()
    xt, vt = dev.truth()
    assert dev.cuts == 1 and dev.applied[0] == 0.0
    assert vt[0] == pytest.approx(1.2 / m * 2 * Ts, rel=1e-9)          # two ticks of 1.2 N, then none
    x_cut = -0.05 + 0.5 * 1.2 / m * (2 * Ts) ** 2
    assert xt[0] == pytest.approx(x_cut + vt[0] * 8 * Ts, rel=1e-9)
    xc = dev.take_cut()
    assert xc is not None and dev.take_cut() is None                  # reported once
    if encoder:
        assert xc[0] == pytest.approx(encoder * np.floor(x_cut / encoder + 0.5), abs=1e-15)
    else:
        assert xc[0] == pytest.approx(x_cut, rel=1e-12)
    (t_cut, x_true), = dev.cut_log
    assert t_cut == pytest.approx(50.0 + 2 * Ts) and x_true[0] == pytest.approx(x_cut, rel=1e-12)
    dev.command(np.array([-0.6]))                      # renewed: rendered again
    assert dev.applied[0] == -0.6
    clk.now += Ts
    dev.read()
    assert dev.cuts == 1 and dev.truth()[1][0] < vt[0]
    # watchdog 0: the stale force stays for the whole stall
    dev = SimDevice(resolve("teleop-demo", [*sets, "device.watchdog=0"]), 1, clock=clk)
    dev.start()
    dev.read()
    dev.command(np.array([1.2]))
    clk.now += 10 * Ts
    dev.read()
    assert dev.cuts == 0 and dev.take_cut() is None and dev.truth()[1][0] == pytest.approx(1.2 / m * 10 * Ts)
    # simulated time: commanded before each tick, never cut
    dev = SimDevice(cfg, 1)
    dev.start()
    for _ in range(20):
        dev.read()
        dev.command(np.array([1.2]))
        dev.advance()
    assert dev.cuts == 0 and dev.take_cut() is None


# -- stalls on a fake clock -----------------------------------------------------------------------
def test_no_stall_passes_the_strict_checker(tmp_path, checker):
    cfg, res = run_pair(tmp_path)
    by_name, exact = check_pair(checker, tmp_path, cfg, res, strict=True)
    bad = {k: (v["worst"], v["tol"], v["where"]) for k, v in by_name.items() if v["status"] != "pass"}
    assert not bad, bad
    assert by_name["controller"]["status"] == "pass" and by_name["controller-w"]["status"] == "pass"
    for name in ("master", "slave"):
        m = res[name][0]
        assert m["watchdog_cuts"] == 0 and m["deadline_misses"] == 0 and m["watchdog"] == pytest.approx(2e-3)
        assert exact[name] <= 1e-9


@pytest.mark.parametrize("stall", [0.025, 0.05, 0.1], ids=["25ms", "50ms", "100ms"])
@pytest.mark.parametrize("place", sorted(PLACES))
def test_stall_with_watchdog_passes(place, stall, tmp_path, checker):
    """The stalled side's force is cut once, the stall is booked as it was (the force up to the
    cut, none after): the shared checker passes (its --strict-controller checks assume the
    logged force held over each whole tick, which a cut is not, so they are left to the exact
    check here), and so does the exact controller check of both sides."""
    stalls = {n: [(STALL_AT, stall)] for n in PLACES[place]}
    cfg, res = run_pair(tmp_path, stalls=stalls)
    by_name, exact = check_pair(checker, tmp_path, cfg, res, strict=False)
    bad = {k: (v["worst"], v["tol"], v["where"]) for k, v in by_name.items() if v["status"] != "pass"}
    assert not bad, bad
    for name in ("master", "slave"):
        m, dev = res[name]
        stalled = name in PLACES[place]
        assert (m["watchdog_cuts"] == 1) if stalled else (m["watchdog_cuts"] == 0), (name, m["watchdog_cuts"])
        assert m["deadline_misses"] >= (1 if stalled else 0)
        assert exact[name] <= 1e-9, (name, exact[name])
        assert m["debt_final"] <= 1e-12


def reading_allowance(d, side, cfg):
    """What reading errors within one encoder count can show at a single row of the exact check
    (which uses the true positions) before they are booked [J]: eps (|tau_n - tau_(n-1)| +
    |tau_n + K (xr_n - ybar_n)|) + 1/2 K eps^2 at the worst row (as ``energy_checks``)."""
    sc = cfg[("master", "slave")[side - 1]]
    h, a = read_csv(Path(d) / "servo.csv")
    sv = {c: a[:, i] for i, c in enumerate(h)}
    eps, K = float(sc["encoder"]), float(sc["K"])
    tau = np.clip(sv[f"tau{side}"], -sc["force_limit"], sc["force_limit"])
    dtau = np.abs(np.diff(tau, prepend=tau[:1]))
    return float(eps * (dtau + np.abs(tau + K * (sv[f"xr{side}"] - sv[f"ybar{side}"]))).max() + 0.5 * K * eps * eps)


def test_stall_with_watchdog_and_encoders_passes(tmp_path, checker):
    """Encoders of 55 um (a Touch's count) on both sides, both stalled 100 ms: the cut is booked
    from the position read at the cut, with the reading-error bound of the extra change of
    force; the exact check on the true positions stays within what one count can show."""
    sets = (*STALL_SETS, "master.encoder=5.5e-5", "slave.encoder=5.5e-5")
    cfg, res = run_pair(tmp_path, sets=sets, stalls={n: [(STALL_AT, 0.1)] for n in ("master", "slave")})
    by_name, exact = check_pair(checker, tmp_path, cfg, res, strict=False)
    bad = {k: (v["worst"], v["tol"], v["where"]) for k, v in by_name.items() if v["status"] != "pass"}
    assert not bad, bad
    for side, name in ((1, "master"), (2, "slave")):
        assert res[name][0]["watchdog_cuts"] == 1
        allow = reading_allowance(tmp_path / name, side, cfg)
        assert exact[name] <= allow < 1e-3, (name, exact[name], allow)


def test_stall_without_watchdog_runs_a_debt_nobody_can_pay(tmp_path, checker):
    """The contrast: the same 100 ms stall of the master without the watchdog.  The stale force
    and the operator's pull drive the master 40 mm: the held force did more work than the
    reservoir and the coupling spring held.  The shared checker's strict controller check (its
    model of a held force is exact here) and the exact check both see it; the default checks,
    whose windows credit the trapezoid of B v^2 over the stall, do not."""
    cfg, res = run_pair(tmp_path, sets=(*STALL_SETS, "device.watchdog=0"), stalls={"master": [(STALL_AT, 0.1)]})
    by_name, exact = check_pair(checker, tmp_path, cfg, res, strict=True)
    m = res["master"][0]
    assert m["watchdog_cuts"] == 0 and m["watchdog"] == 0.0
    assert m["debt_max"] > 1e-3                                     # an event could not pay its charge
    assert exact["master"] > 1e-3 and exact["slave"] <= 1e-9
    assert by_name["controller-w"]["status"] == "FAIL" and "side 1" in by_name["controller-w"]["where"]
    assert by_name["controller-w"]["worst"] == pytest.approx(exact["master"], rel=1e-3)
    t_end = 1000.0 + STALL_AT + 0.1
    assert stall_margin(tmp_path / "master", 1, cfg, t_end) == pytest.approx(-m["debt_max"], rel=1e-9)
    # with the watchdog, the same stall leaves a reserve
    cfg, res = run_pair(tmp_path / "wd", stalls={"master": [(STALL_AT, 0.1)]})
    assert stall_margin(tmp_path / "wd" / "master", 1, cfg, t_end) > 0.01


def stall_table(workdir):
    """The README's table: every stall, with and without the watchdog (``python
    tests/test_watchdog.py DIR``)."""
    import importlib.util

    from conftest import VERIFY_RUN

    spec = importlib.util.spec_from_file_location("verify_run", VERIFY_RUN)
    vr = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(vr)

    def checker(d, *flags):
        return vr.verify(str(d), vr.parser().parse_args([str(d), *map(str, flags)]))

    print("| stall | side | watchdog | cuts | shared checker | exact controller excess [J] | margin [mJ] |")
    print("|---|---|---|---|---|---|---|")
    for place in ("master", "slave", "both"):
        for stall in (0.025, 0.05, 0.1):
            for wd in (True, False):
                out = Path(workdir) / f"{place}-{int(stall * 1e3)}-{'on' if wd else 'off'}"
                sets = STALL_SETS if wd else (*STALL_SETS, "device.watchdog=0")
                cfg, res = run_pair(out, sets=sets, stalls={n: [(STALL_AT, stall)] for n in PLACES[place]})
                by_name, exact = check_pair(checker, out, cfg, res, strict=not wd)
                failed = [k for k, v in by_name.items() if v["status"] == "FAIL"]
                verdict = ("FAIL (" + ", ".join(failed) + ")") if failed else \
                    ("pass" + ("" if wd else " (--strict-controller)"))
                t_end = 1000.0 + STALL_AT + stall
                names = PLACES[place]
                cuts = "/".join(str(res[n][0]["watchdog_cuts"]) for n in names)
                excess = " / ".join(f"{exact[n]:.2g}" for n in names)
                margin = " / ".join(f"{1e3 * stall_margin(out / n, 1 + (n == 'slave'), cfg, t_end):.1f}" for n in names)
                print(f"| {int(stall * 1e3)} ms | {place} | {'on' if wd else 'off'} | {cuts} | {verdict} | {excess} | "
                      f"{margin} |")


if __name__ == "__main__":
    import sys

    stall_table(sys.argv[1])
