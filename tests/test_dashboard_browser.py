"""The live dashboard in a real browser: the distribution's headless Chromium (``apt-get install
chromium``: /usr/bin/chromium) driven by playwright, never a browser of playwright's own.

One ``pspm teleop teleop-demo --dashboard`` run with the mouse operator, as a user runs it: the
page loads and connects, Start starts the sides, the plots receive data and their values
change, a mouse drag on the operator's pad moves the master's hand reference and the slave
follows (read from the run directory afterwards), switching PSPM off and on shows in both
sides' servo logs (``enabled1``, ``enabled2``), garbage sent over the page's WebSocket is
refused and counted while the servo goes on, a lost connection reconnects, Stop ends the run
and its directory is written, and a screenshot is saved (``PSPM_UPDATE_DOCS=1`` also copies it
to docs/dashboard.png for the README).  Skips without playwright or Chromium
(fails instead with CI=true).  No wall-clock time is asserted: waits only guard against hangs.
"""
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import IN_CI, read_csv

from pspm.dashboard.bench import CHROMIUM, CHROMIUM_FLAGS

HANG = 90.0          # [s] guard against a hang only
DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.fixture(scope="module")
def chromium():
    why = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        why = "playwright is not installed (pip install '.[dev]')"
    if why is None and not os.access(CHROMIUM, os.X_OK):
        why = f"{CHROMIUM} not found (apt-get install chromium; .ci/run installs it)"
    if why is not None:
        if IN_CI:
            pytest.fail(f"CI=true and {why}")
        pytest.skip(why)
    with sync_playwright() as p:
        try:
            b = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_FLAGS), headless=True)
        except Exception as exc:  # noqa: BLE001 - a browser that cannot start is a skip (a fail in CI)
            if IN_CI:
                pytest.fail(f"CI=true and Chromium does not start: {exc}")
            pytest.skip(f"Chromium does not start: {str(exc).splitlines()[0]}")
        yield b
        b.close()


def start_teleop(out, *sets):
    """``pspm teleop teleop-demo --dashboard --port 0`` as a user runs it; returns (Popen, URL)."""
    cmd = [sys.executable, "-m", "pspm", "teleop", "teleop-demo", "--out", str(out), "--dashboard", "--port", "0",
           "--no-plot"]
    for s in sets:
        cmd += ["--set", s]
    env = {k: v for k, v in os.environ.items() if k != "PSPM_KEY"}
    env["PYTHONUNBUFFERED"] = "1"
    log = open(Path(out).parent / "teleop.log", "w")
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
    t_end = time.monotonic() + HANG
    for line in p.stdout:
        m = re.search(r"dashboard: (http://\S+)", line)
        if m:
            return p, m.group(1)
        if time.monotonic() > t_end:
            break
    p.kill()
    raise AssertionError("pspm teleop --dashboard printed no URL")


def finish(p):
    out = p.stdout.read()
    try:
        rc = p.wait(timeout=HANG)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        raise AssertionError("pspm teleop did not finish") from None
    assert rc == 0, out[-3000:]
    return out


def wait_js(page, expr, what):
    try:
        page.wait_for_function(expr, timeout=HANG * 1000)
    except Exception as exc:  # noqa: BLE001 - the message says what did not come
        raise AssertionError(f"timed out waiting for {what}: {expr}") from exc


def test_dashboard_in_chromium(chromium, tmp_path):
    out = tmp_path / "run"
    # two drags and holds, garbage, a reconnection, PSPM off and on again, then Stop: the run's
    # 120 s are only a bound (a loaded machine makes the steps slow, never the run too short)
    p, url = start_teleop(out, "duration=120", "operator.mode=mouse")
    try:
        page = chromium.new_page(viewport={"width": 1300, "height": 1000})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(url)
        wait_js(page, "window.__pspm && window.__pspm.connected && window.__pspm.hello", "the page to connect")
        assert page.title().startswith("pspm")
        wait_js(page, "window.__pspm.panels && ['master', 'slave'].every(r => window.__pspm.panels.sides[r]"
                      ".state === 'waiting')", "both sides waiting for Start")
        page.click("#start")
        wait_js(page, "window.__pspm.last.x1 !== undefined && window.__pspm.last.x2 !== undefined",
                "plotted samples of both sides")
        f0 = page.evaluate("window.__pspm.frames")
        # the plots receive data and their values change
        n0 = page.evaluate("window.__pspm.tLast")
        wait_js(page, f"window.__pspm.tLast > {n0} + 1.0", "a second more of samples")
        assert page.evaluate("window.__pspm.frames") > f0
        # a drag on the pad: press at u = 0.15 (left of the master), drag to u = 0.45, hold
        box = page.locator("#pad").bounding_box()
        y = box["y"] + 0.38 * box["height"]
        X = lambda u: box["x"] + 10 + u * (box["width"] - 20)      # the pad's inner area spans the workspace
        page.mouse.move(X(0.15), y)
        page.mouse.down()
        for i in range(31):
            page.mouse.move(X(0.15 + 0.01 * i), y)
            page.wait_for_timeout(20)
        wait_js(page, "window.__pspm.last.grasp > 0.5", "the hand to grasp")
        page.wait_for_timeout(2000)
        # on into the slave's wall at 0 mm (u = 0.75: 20 mm past it): the contact force reflected
        for i in range(31):
            page.mouse.move(X(0.45 + 0.01 * i), y)
            page.wait_for_timeout(20)
        page.wait_for_timeout(2500)
        page.screenshot(path=str(tmp_path / "dashboard.png"), full_page=True)
        if os.environ.get("PSPM_UPDATE_DOCS") == "1":
            shutil.copy(tmp_path / "dashboard.png", DOCS / "dashboard.png")
        page.mouse.up()
        wait_js(page, "window.__pspm.last.grasp < 0.5", "the hand to let go")
        # untrusted input over the page's own WebSocket: refused, counted, the servo goes on
        page.evaluate("""() => { const ws = window.__pspm.ws;
            ws.send('not json'); ws.send('{"cmd": "launch"}'); ws.send('{"cmd": "hand", "u": [7], "grasp": true}');
            ws.send('{"cmd": "pspm", "enabled": "yes"}'); ws.send('{"cmd": "relay", "loss": -1}'); }""")
        wait_js(page, "window.__pspm.server && Object.values(window.__pspm.server.refused)"
                      ".reduce((a, b) => a + b, 0) >= 5", "the refusals counted")
        refused = page.evaluate("window.__pspm.server.refused")
        assert refused["garbage"] >= 1 and refused["unknown_command"] >= 1 and refused["out_of_range"] >= 1
        assert refused["bad_value"] >= 1 and refused["relay"] >= 1
        t1 = page.evaluate("window.__pspm.tLast")
        wait_js(page, f"window.__pspm.tLast > {t1} + 0.5", "samples after the garbage")
        # a lost connection reconnects, and the stream goes on
        page.evaluate("window.__pspm.ws.close()")
        wait_js(page, "window.__pspm.connects >= 2 && window.__pspm.connected", "the page to reconnect")
        t2 = page.evaluate("window.__pspm.tLast")
        wait_js(page, f"window.__pspm.tLast > {t2} + 0.3", "samples after reconnecting")
        # PSPM off on both sides, then on again
        page.uncheck("#pspm")
        wait_js(page, "window.__pspm.panels && ['master', 'slave'].every(r => "
                      "window.__pspm.panels.sides[r].enabled === false)", "PSPM off on both sides")
        page.wait_for_timeout(500)
        page.check("#pspm")
        wait_js(page, "window.__pspm.panels && ['master', 'slave'].every(r => "
                      "window.__pspm.panels.sides[r].enabled === true)", "PSPM on again")
        t3 = page.evaluate("window.__pspm.tLast")
        wait_js(page, f"window.__pspm.tLast > {t3} + 0.5", "samples with PSPM on again")
        # Stop ends both sides; the run directory is written as usual
        page.click("#stop")
        wait_js(page, "window.__pspm.finished || (window.__pspm.panels && ['master', 'slave'].every(r => "
                      "window.__pspm.panels.sides[r].state === 'done'))", "both sides stopped")
        assert not errors, errors
        page.close()
    except BaseException:
        p.kill()
        p.wait()
        raise
    text = finish(p)
    assert "teleop-demo" in text
    # read back from the run directory
    h, a = read_csv(out / "master" / "servo.csv")
    m = {c: a[:, i] for i, c in enumerate(h)}
    h, a = read_csv(out / "slave" / "servo.csv")
    s = {c: a[:, i] for i, c in enumerate(h)}
    cfg = json.loads((out / "summary.json").read_text())["config"]
    from pspm.runtime.mouse import workspace

    lo, hi = workspace(cfg)
    target = lo[0] + 0.45 * (hi[0] - lo[0])            # where the first drag ended [m], before the wall
    held = m["grasp1"] > 0.5
    assert held.any() and not held.all()
    # the hand's reference went to the pointer, the master followed it, the slave followed the master
    at = np.flatnonzero(held & (np.abs(m["xh1"] - target) < 0.5e-3))
    assert len(at) > 500, "the hand did not hold at the first drag's end"
    t_hold = m["t"][at[-1]]                                # the end of the first hold
    x1_end = np.interp(t_hold, m["t"], m["x1"])
    x2_end = np.interp(t_hold, s["t"], s["x2"])
    assert abs(x1_end - target) < 0.01 and abs(x2_end - x1_end) < 0.01, (target, x1_end, x2_end)
    # then into the wall: the slave stopped at it, the hand's reference beyond
    assert m["xh1"][held].max() > 0.015 and s["x2"].max() < 0.003 and s["x2"].max() > -0.003
    # PSPM switched off and on again shows in both servo logs
    for e in (m["enabled1"], s["enabled2"]):
        assert e[0] == 1 and e[-1] == 1 and (e == 0).any()
    summ = json.loads((out / "master" / "summary.json").read_text())["metrics"]
    assert summ["dashboard"]["applied"]["pspm"] == 2 and summ["dashboard"]["applied"]["hand"] > 10
    assert summ["ticks"] == len(m["t"]) and m["t"][-1] - m["t"][0] < 100.0       # ended by Stop
    assert "stopped from the dashboard" in (out / "master" / "summary.json").read_text()
    assert (tmp_path / "dashboard.png").stat().st_size > 10000
