"""``pspm relay``: the relay's process around ``pspm.runtime.relay.Relay``: the config resolved,
the sockets bound, SIGINT/SIGTERM a clean stop, the counts written as JSON (``--stats``)."""
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from pspm.runtime.relay import Relay, format_addr


def _write_stats(path, doc):
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, path)


def _err(msg):
    print(f"pspm relay: error: {msg}", file=sys.stderr)


def relay_main(a):
    """``pspm relay ...`` (``a``: its parsed arguments, ``pspm.cli``): run the relay until
    ``--duration`` or SIGINT/SIGTERM.

    Returns
    -------
    int
        0 after a clean stop (sockets closed, ``--stats`` written), 2 on bad input (config,
        delay trace, stats directory), 1 if an address cannot be bound or the stats file cannot
        be written.
    """
    stop = threading.Event()
    relays = []

    def on_signal(signum, frame):
        stop.set()
        for r in relays:
            r.stop()

    old = {}
    # installed before anything slow, so that an early SIGTERM still ends in a clean exit 0
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    try:
        return _relay_main(a, stop, relays)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _relay_main(a, stop, relays):
    from pspm.scenarios import ConfigError, resolve

    if a.stats is not None and not Path(a.stats).resolve().parent.is_dir():
        _err(f"--stats {a.stats!r}: directory {str(Path(a.stats).resolve().parent)!r} does not exist")
        return 2
    try:
        cfg = resolve(a.config, a.overrides, seed=a.seed)
        relay = Relay(cfg=cfg, listen_master=a.listen_master, listen_slave=a.listen_slave,
                      master_addr=a.master, slave_addr=a.slave, partitions=a.partition,
                      partition_from=a.partition_from, control=a.control)
    except (ConfigError, ValueError) as exc:        # ValueError: a delay trace that does not parse
        _err(exc)
        return 2
    except OSError as exc:
        _err(exc.strerror or exc)
        return 1
    with relay:
        relays.append(relay)
        net, d = cfg["network"], cfg["network"]["delay"]
        doc = {"scenario": cfg["name"], "seed": cfg["seed"],
               "listen_master": format_addr(relay.listen_master_addr),
               "listen_slave": format_addr(relay.listen_slave_addr),
               "master": format_addr(a.master), "slave": format_addr(a.slave),
               "partitions": [list(w) for w in relay.partitions]}
        delay = (f"{d['kind']} {d['file']}" if d["kind"] in ("trace", "recorded")
                 else f"{d['kind']} {1e3 * d['min']:g}..{1e3 * d['max']:g} ms")
        if net.get("loss_model") == "gilbert":
            g = net["gilbert"]
            delay += (f", Gilbert-Elliott loss p {g['p']:g}, r {g['r']:g}, loss_good {g['loss_good']:g}, "
                      f"loss_bad {g['loss_bad']:g}")
        print(f"pspm relay: master -> {doc['listen_master']} -> slave {doc['slave']}; "
              f"slave -> {doc['listen_slave']} -> master {doc['master']}; "
              f"{cfg['name']}: delay {delay}, loss {net['loss']:g}, duplicate {net['duplicate']:g}",
              file=sys.stderr, flush=True)
        t_start = time.monotonic()
        relay.run(duration=a.duration, stop_event=stop)
        doc.update(elapsed=time.monotonic() - t_start, pending=relay.pending, stats=relay.stats(),
                   control=relay.control_stats, channel=relay.channel(),
                   channel_changes=[{"t": t, **ch} for t, ch in relay.channel_changes])
    if a.stats is not None:
        try:
            _write_stats(a.stats, doc)
        except OSError as exc:
            _err(f"--stats {a.stats!r}: {exc.strerror or exc}")
            return 1
    return 0
