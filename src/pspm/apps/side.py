"""``pspm side``: one side's process around ``pspm.runtime.side.Side`` (or the MuJoCo VE's
``MujocoVESide``): the config resolved, addresses, key and real-time options checked before any
socket opens, the live dashboard and its link, SIGINT/SIGTERM/SIGHUP a clean stop, and the run
directory written in a ``finally`` (an exception, a fault or a signal never loses the run)."""
import contextlib
import json
import os
import signal
import sys
import time
from pathlib import Path

from pspm.dashboard.launch import check_mouse, check_options, for_side
from pspm.parse import hostport
from pspm.runtime import wire
from pspm.runtime.realtime import DEFAULT_PRIORITY, RealtimeScope
from pspm.runtime.side import Side, SideFault


def _hostport(text, what, *, allow_zero=False):
    try:
        return hostport(text, allow_zero=allow_zero)
    except ValueError as exc:
        raise ValueError(f"{what}: {exc}") from None


def write_progress(path, side, elapsed):
    """Atomically write a one-line progress record of a running side (read by ``pspm teleop``)."""
    rec = side.receiver.stats()
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(json.dumps({"elapsed": elapsed, "sent": side.sent, "accepted": rec.get("accepted", 0),
                               "arrived": side.decode_stats.as_dict().get("ok", 0), "E": side.E,
                               "misses": side.misses}))
    os.replace(tmp, path)


#: signals that stop a side cleanly (the logs are written, marked aborted with the signal)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def side_main(args):
    """``pspm side master|slave ...``: returns the exit code: 0 (the run finished, or a signal
    stopped it), 1 after a fault stop (the reason is printed and in summary.json); bad input
    raises ``ConfigError`` (exit 2) before any socket opens."""
    from pspm.scenarios import ConfigError, resolve

    cfg = resolve(args.scenario, args.set, seed=args.seed)
    side = 1 if args.role == "master" else 2
    insecure = False
    try:      # bad addresses or keys: a one-line usage error (exit 2), like a bad config
        bind = _hostport(args.bind, "--bind", allow_zero=True)
        peer = _hostport(args.peer, "--peer")
        key = wire.load_key(args.key_file, os.environ)
        if key is None:
            if not args.insecure:
                raise ValueError("no key: give --key-file FILE or PSPM_KEY (or --insecure on loopback only)")
            wire.check_insecure_allowed(bind[0], peer[0])
            key, insecure = wire.INSECURE_KEY, True
        rt = None
        prio, cpu = getattr(args, "realtime_priority", None), getattr(args, "realtime_cpu", None)
        if getattr(args, "realtime", False):
            rt = RealtimeScope(priority=DEFAULT_PRIORITY if prio is None else prio, cpu=cpu,
                               echo=lambda line: print(f"pspm side: {line}", file=sys.stderr, flush=True))
        elif cpu is not None or prio is not None:
            raise ValueError("--realtime-priority, --realtime-cpu: only with --realtime")
        check_options(dashboard=getattr(args, "dashboard", False), port=getattr(args, "port", None),
                      host=getattr(args, "dashboard_host", None), open_browser=getattr(args, "open", False))
        check_mouse(cfg, role=args.role, device=args.device,
                    dashboard=getattr(args, "dashboard", False) or getattr(args, "dashboard_link", None) is not None)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    out = Path(args.out)
    cls = Side
    if side == 2 and cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":   # the slave is a MuJoCo VE
        from pspm.runtime.mujoco_side import MujocoVESide as cls
    with contextlib.ExitStack() as stack:
        # the live dashboard (--dashboard: its own process) and the side's link to it
        try:
            link, dash = for_side(args, cfg, args.role, echo=lambda line: print(line, flush=True))
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if dash is not None:
            stack.enter_context(dash)
        s = stack.enter_context(cls(cfg, side, bind=bind, peer=peer, key=key, device=args.device,
                                    insecure=insecure, realtime=rt, link=link))
        if insecure:      # once the sockets are open: a usage error stays one line
            print("pspm side: warning: --insecure: the key is public (any local user can be the peer); loopback "
                  "only, energy credited capped at 0.25 W and 0.025 J per event; use --key-file for anything real",
                  file=sys.stderr, flush=True)
        code = _side_run(s, args, out)
        if dash is not None:
            dash.notify({"message": f"run over: the run directory is {out}; the command has exited"})
            time.sleep(0.3)                # the page gets it before the server ends
    # the run is over and written: a stop signal from here on has nothing to stop.  Ignored, not
    # left to Python's handler, which the interpreter's finalization resets to the default (a
    # SIGTERM then killed the exiting process: 143)
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    return code


#: summary.json's reason while the run goes on: left there only by a run that was killed
KILLED = ("not finished: still running, or killed (SIGKILL, OOM, power loss) before summary.json was rewritten; "
          "the CSV files hold the run up to its last second")


def _side_run(s, args, out):
    """The run of ``side_main`` once everything is open: signals, the run, the logs written.

    Exit codes: 0 when the run finished or a stop signal (SIGINT, SIGTERM, SIGHUP) stopped it,
    however many arrive (the handlers stay until the run is written, then the signals are
    ignored to the exit: a second signal never kills it half way, never 143); 1 after a fault (the ledger, the device, a
    run directory the disk refuses), the reason on one line."""
    def stop(signum, frame):
        s.stop = True
        s.stop_reason = s.stop_reason or f"stopped by {signal.Signals(signum).name}"
    for sig in STOP_SIGNALS:
        signal.signal(sig, stop)      # kept: the process ends soon after this returns
    t0 = time.monotonic()
    m, failure = None, None
    s.say = lambda line: print(f"pspm side: {line}", file=sys.stderr, flush=True)
    try:
        try:
            s.write_summary(out, s.metrics(0.0), aborted=KILLED)   # first: a killed run still has one
            s.stream_to(out)
        except OSError as exc:
            print(f"pspm side: cannot write the run directory {out}: {exc.strerror or exc}", file=sys.stderr)
            return 1
        prog = (lambda side_, el: write_progress(out / "progress.json", side_, el)) if args.progress else None
        m = s.run(duration=args.duration, progress=prog)
    except SideFault:
        pass                          # s.fault says why
    except BaseException as exc:
        failure = f"{type(exc).__name__}: {exc}".splitlines()[0]
        raise
    finally:
        # whatever happened, the run so far is written, and says why it did not finish
        if m is None:
            m = s.metrics(time.monotonic() - t0)
        try:
            s.write(out, m, aborted=s.fault and f"fault: {s.fault}" or failure or s.stop_reason)
        except OSError as exc:
            s.fault = s.fault or f"run directory not writable: {exc.strerror or exc}"
    if s.fault is not None:
        print(f"pspm side: fault: {s.fault}", file=sys.stderr)
        return 1
    return 0
