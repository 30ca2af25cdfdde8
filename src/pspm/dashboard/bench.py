"""``pspm bench --dashboard``: what the open dashboard costs the servo loops.

Runs of ``pspm teleop teleop-demo`` (a real relay and two real sides on loopback) alternate
without the dashboard and with it: ``--dashboard --port 0`` and the page open in the
distribution's headless Chromium (through playwright, when both are installed: the browser's
rendering shares this machine's cores with the loops, as a user's would), or else a WebSocket
client that takes every frame.  From each run's summary: each side's servo period p99 and its
deadline misses.  The host's load drifts, hence the alternation and the medians.
"""
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
#: the flags the tests launch Chromium with (no sandbox: root in a container; nothing fetched)
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync")
URL_LINE = re.compile(r"dashboard: (http://\S+)")


def _browser_page(url, stop, report):
    """Open ``url`` in headless Chromium, press Start, keep the page open until ``stop``."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_FLAGS), headless=True)
        try:
            pg = b.new_page(viewport={"width": 1300, "height": 1000})
            pg.goto(url)
            pg.wait_for_function("window.__pspm && window.__pspm.connected", timeout=60000)
            pg.wait_for_function("window.__pspm.panels && Object.values(window.__pspm.panels.sides)"
                                 ".every(q => q.state === 'waiting')", timeout=120000)
            pg.click("#start")
            while not stop.is_set():
                time.sleep(0.2)
            report["frames"] = pg.evaluate("window.__pspm.frames")
        finally:
            b.close()


def _ws_page(url, stop, report):
    """The page as a WebSocket client: Start once both sides wait, then take every frame."""
    import asyncio

    import websockets

    ws_url = url.replace("http://", "ws://").split("?")[0].rstrip("/") + "/ws" + (
        "?" + url.split("?", 1)[1] if "?" in url else "")

    async def run():
        async with websockets.connect(ws_url, max_size=None) as ws:
            started, frames = False, 0
            while not stop.is_set():
                try:
                    m = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    break
                frames += m.get("type") == "frame"
                p = m.get("panels") or {}
                if not started and p.get("sides") and all(q.get("state") == "waiting" for q in p["sides"].values()):
                    await ws.send(json.dumps({"cmd": "start"}))
                    started = True
            report["frames"] = frames

    asyncio.run(run())


def browser_available():
    """Whether the page can be opened in headless Chromium (playwright and /usr/bin/chromium)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return False
    return os.access(CHROMIUM, os.X_OK)


def teleop_run(seconds, *, dashboard, browser, scratch, realtime=False):
    """One ``pspm teleop teleop-demo`` run of ``seconds`` (``realtime``: the sides with
    ``--realtime``); returns {side: {servo_period_p50, servo_period_p99, deadline_misses}, "frames"}."""
    out = Path(tempfile.mkdtemp(prefix="run-", dir=scratch))
    cmd = [sys.executable, "-m", "pspm", "teleop", "teleop-demo", "--out", str(out), "--no-plot",
           "--set", f"duration={seconds}", *(["--realtime"] if realtime else [])]
    if dashboard:
        cmd += ["--dashboard", "--port", "0"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    report, stop, th = {}, threading.Event(), None
    try:
        if dashboard:
            url = None
            for line in proc.stdout:
                m = URL_LINE.search(line)
                if m:
                    url = m.group(1)
                    break
            if url is None:
                raise RuntimeError("bench: pspm teleop --dashboard printed no URL")
            page = _browser_page if browser else _ws_page
            th = threading.Thread(target=page, args=(url, stop, report), daemon=True)
            th.start()
        proc.stdout.read()
        if proc.wait(timeout=seconds + 300) != 0:
            raise RuntimeError(f"bench: pspm teleop exited with {proc.returncode}")
    finally:
        stop.set()
        if th is not None:
            th.join(30)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    pair = json.loads((out / "summary.json").read_text())
    shutil.rmtree(out, ignore_errors=True)
    res = {name: {"servo_period_p99": m["servo_period_p99"], "deadline_misses": m["deadline_misses"],
                  "servo_period_p50": m["servo_period_p50"]} for name, m in pair["sides"].items()}
    res["frames"] = report.get("frames")
    return res


def dashboard_bench(seconds=10.0, pairs=3, browser=None, echo=None, realtime=False):
    """Alternating runs without and with the dashboard open, ``pairs`` of each (``realtime``:
    the sides with ``--realtime``).

    Returns
    -------
    dict
        ``seconds``, ``page`` ("chromium" or "websocket"), ``without`` and ``with``: the runs,
        and ``summary``: per mode and side the median servo period p99 [s] and the median
        deadline misses per run (with their range)."""
    echo = echo or (lambda line: print(line, file=sys.stderr, flush=True))
    browser = browser_available() if browser is None else browser
    scratch = tempfile.mkdtemp(prefix="pspm-bench-dash-")
    runs = {"without": [], "with": []}
    try:
        for i in range(max(1, pairs)):
            for mode in ("without", "with"):
                r = teleop_run(seconds, dashboard=mode == "with", browser=browser, scratch=scratch, realtime=realtime)
                runs[mode].append(r)
                echo(f"  run {i + 1} {mode:<7} " + ", ".join(
                    f"{s}: p99 {1e3 * r[s]['servo_period_p99']:.3f} ms, misses {r[s]['deadline_misses']}"
                    for s in ("master", "slave")) + (f", frames {r['frames']}" if r.get("frames") else ""))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    summary = {mode: {s: {"servo_period_p99": statistics.median(r[s]["servo_period_p99"] for r in rs),
                          "deadline_misses": statistics.median(r[s]["deadline_misses"] for r in rs),
                          "misses_range": [min(r[s]["deadline_misses"] for r in rs),
                                           max(r[s]["deadline_misses"] for r in rs)]}
                      for s in ("master", "slave")} for mode, rs in runs.items()}
    return {"seconds": seconds, "page": "chromium" if browser else "websocket", "realtime": realtime, **runs,
            "summary": summary}
