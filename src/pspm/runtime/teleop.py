"""What ``pspm teleop`` (``pspm.apps.teleop``: slave, relay and master as three processes on
loopback, in real time) does with the pair's directories, and free ports to run them on.

A fresh random key (passed to the two sides in ``PSPM_KEY``, never written to disk, never given
to the relay, which forwards sealed datagrams it cannot read), free
loopback ports, the scenario's operator script as the human on the simulated master; a progress
line while it runs; then the two per-side run directories ``DIR/master``, ``DIR/slave``, the
relay's statistics, ``DIR/summary.json`` for the pair (its loss figures counted on distinct
sequence numbers from the sides' packet logs, the relay's own drop count beside them),
``DIR/packets.csv`` (the run contract's: a row per packet a side sent, with its authenticated
arrivals) and one ``DIR/figure.png``.
"""
import json
import socket
from pathlib import Path

import numpy as np

from pspm.runtime.packetlog import RECEIVED_FILE, SENT_FILE, pair_packets, read_received, read_sent
from pspm.sim.output import PACKET_COLS, SERVO_AXES, read_csv
from pspm.sim.run import Result


def free_ports(n, host="127.0.0.1"):
    """n distinct free UDP ports on host (bound, read, released)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _load_side(d):
    summ = json.loads((d / "summary.json").read_text())
    return summ, read_csv(d / "servo.csv"), read_csv(d / "events.csv")


def merge(out, cfg):
    """A two-sided ``Result`` from the per-side directories: the master's time base (from 0),
    the slave's servo columns interpolated onto it (for the figure and the pair's summary)."""
    out = Path(out)
    n = cfg["dof"]
    sides = [_load_side(out / name) for name in ("master", "slave")]
    t_m = sides[0][1]["t"]
    t0 = t_m[0]
    t = t_m - t0
    servo = {c: np.zeros((2, len(t), n)) for c in SERVO_AXES}
    servo.update(E=np.zeros((2, len(t))), ke=np.zeros((2, len(t))))
    if all(f"W{s + 1}" in sv for s, (_, sv, _) in enumerate(sides)):     # simulated devices: exact port work
        servo["W"] = np.zeros((2, len(t)))
    events = []
    for s, (_, sv, ev) in enumerate(sides):
        ts = sv["t"] - t0
        for c in SERVO_AXES:
            for j in range(n):
                col = f"{c}{s + 1}" if n == 1 else f"{c}{s + 1}_{j}"
                servo[c][s, :, j] = np.interp(t, ts, sv[col])
        servo["E"][s] = np.interp(t, ts, sv[f"E{s + 1}"])
        servo["ke"][s] = np.interp(t, ts, sv[f"ke{s + 1}"])
        if "W" in servo:
            servo["W"][s] = np.interp(t, ts, sv[f"W{s + 1}"] - sv[f"W{s + 1}"][0])
        e = {c: ev[c] for c in ("k", "E_prev", "dEy", "Dmin_prev", "dP", "E", "dEx", "dEd", "Dmin_range",
                                "Dmin_samples", "D")}
        e["t"] = ev["t"] - t0
        for c in ("x", "y", "ybar_prev", "ybar"):
            e[c] = np.stack([ev[c] if n == 1 else ev[f"{c}_{j}"] for j in range(n)], axis=1) if len(ev["t"]) \
                else np.zeros((0, n))
        events.append(e)
    net, packets = network_figures(out, [s[0] for s in sides])
    if packets is not None:
        packets = dict(packets, t_send=packets["t_send"] - t0, t_arrival=packets["t_arrival"] - t0)
    return Result(config=cfg, t=t, servo=servo, events=events, network=net, saturated_ticks=[0, 0],
                  sent_dE=np.zeros((2, 0)), packets=packets), [s[0] for s in sides]


def network_figures(out, summaries):
    """Per direction ``"1->2"``, ``"2->1"``: the loss figures of the pair from the two sides' packet
    logs (``packetlog.pair_packets``: distinct sequence numbers), the receiver's judgement
    (accepted, stale, rejected datagrams by reason) and, under ``relay``, the relay's own counts
    (``dropped``: data datagrams none of whose copies it queued).  Also the rows of packets.csv
    (host clock), or None for side directories without packet logs (then ``lost`` is the
    receiver's count of datagrams opened subtracted from the packets sent)."""
    out = Path(out)
    names = ("master", "slave")
    logs = all((out / n / f).exists() for n in names for f in (SENT_FILE, RECEIVED_FILE))
    relay = None
    if (out / "relay.json").exists():
        relay = json.loads((out / "relay.json").read_text()).get("stats")
    net, blocks = {}, []
    for d, (snd, rcv) in (("1->2", (0, 1)), ("2->1", (1, 0))):
        ms, mr = summaries[snd]["metrics"], summaries[rcv]["metrics"]
        rec = mr["receiver"]
        acc = rec.get("accepted", 0)
        if logs:
            rows, fig = pair_packets(read_sent(out / names[snd] / SENT_FILE),
                                     read_received(out / names[rcv] / RECEIVED_FILE), copies=mr.get("copies_received"))
            blocks.append(dict(rows, side=np.full(len(rows["seq"]), snd + 1)))
        else:
            ok = mr["decode"].get("ok", 0)
            fig = dict(sent=ms["packets_sent"], unsent=ms.get("packets_unsent", 0), delivered=ok,
                       lost=max(0, ms["packets_sent"] - ok), copies=None, duplicates=None, foreign=None)
        net[d] = dict(sent=fig["sent"], arrived=fig["delivered"], accepted=acc, stale=rec.get("stale", 0),
                      duplicates=fig["duplicates"], lost=fig["lost"], lost_fraction=fig["lost"] / max(1, fig["sent"]),
                      copies=fig["copies"], unsent=fig["unsent"], foreign=fig["foreign"],
                      accepted_fraction=acc / max(1, fig["sent"]),
                      mean_accepted_interval=mr.get("mean_accepted_interval"),
                      rejected={k: v for k, v in mr["decode"].items() if k not in ("ok", "handshake")})
        if relay is not None and d in relay:
            r = relay[d]
            net[d]["relay"] = dict(data=r.get("data"), dropped=r.get("data_dropped"), lost_copies=r["lost"],
                                   duplicated=r["duplicated"], partitioned=r["partitioned"], overflow=r["overflow"],
                                   errors=r["errors"])
    packets = None
    if blocks:
        packets = {c: np.concatenate([b[c] for b in blocks]) for c in PACKET_COLS}
    return net, packets
