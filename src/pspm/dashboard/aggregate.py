"""What the page shows, from the sides' snapshots: pure data, no web stack.

``Aggregator.update(snapshot)`` takes one side's snapshot (``pspm.runtime.dashlink``);
``frame()`` returns what changed since the last frame, ready for JSON: the new plotted samples
on a common time grid (``GRID`` s bins of the host clock both sides share, emitted ``LAG`` s
after their time so that both sides' snapshots are in), and the panels: per side the state,
PSPM on or off, reservoir and ceiling, servo period percentiles and deadline misses; per
direction the network figures; the energy in flight and the passivity margin so far.

Energy in flight: the dE of the packets a side sent that the other side has not received yet,
matched on (session, sequence number); a packet not received within the longest one-way delay
(the relay's, as last set) + ``LOST_AFTER`` is counted lost.  The passivity margin so far is
min over t of V(0) + W(t) - V(t), V the kinetic, coupling-spring and reservoir energies of the
sides plus the energy in flight, W their port work; from snapshots taken up to a snapshot
period apart, it is a live estimate (the exact figure is in the run's summary.json).  With one
side alone (``pspm side --dashboard``), the network is its port: V(0) + W + received - sent -
discarded - V.

May import numpy and pspm.runtime (ring statistics).
"""
import math
from collections import OrderedDict, deque

import numpy as np

from pspm.runtime.ring import Ring

#: bin of the common time grid [s] (a sample every 10 servo ticks at 1 kHz)
GRID = 0.010
#: a bin is emitted this long after its time [s] (snapshots come every 20 ms)
LAG = 0.08
#: seconds of samples kept for a page that connects
WINDOW = 10.0
#: a packet not received this long after the longest one-way delay is lost [s]
LOST_AFTER = 0.3
#: packets tracked in flight per direction (a bound: a flood of snapshots cannot grow it)
TRACK_MAX = 20000
#: servo periods kept per side for the percentiles (the latest 10 s at 1 kHz)
PERIODS_KEPT = 10000
#: one-way delay histogram: bins of 10 ms up to 2 s (and one for later)
DELAY_BIN, DELAY_BINS = 0.010, 200
SIDES = {"master": 1, "slave": 2}
OTHER = {"master": "slave", "slave": "master"}


class _Flight:
    """Packets of one direction sent and not yet received (see the module docstring)."""

    def __init__(self):
        self.pending = OrderedDict()   # (session, seq) -> (t_send [s], dE [J])
        self.early = OrderedDict()     # received before the sender's snapshot said it was sent
        self.energy = 0.0
        self.lost = 0
        self.lost_energy = 0.0
        self.sent = 0

    def sent_rows(self, rows):
        for sid, seq, t, dE in rows:
            key = (sid, seq)
            self.sent += 1
            if self.early.pop(key, None) is not None:
                continue
            if len(self.pending) >= TRACK_MAX:
                _, (_, e) = self.pending.popitem(last=False)
                self.energy -= e
                self.lost += 1
                self.lost_energy += e
            self.pending[key] = (t, dE)
            self.energy += dE

    def received_rows(self, rows, now):
        for sid, seq in rows:
            key = (sid, seq)
            hit = self.pending.pop(key, None)
            if hit is not None:
                self.energy -= hit[1]
            elif len(self.early) < TRACK_MAX:
                self.early[key] = now

    def expire(self, now, max_delay):
        horizon = now - max_delay - LOST_AFTER
        while self.pending:
            key, (t, e) = next(iter(self.pending.items()))
            if t >= horizon:
                break
            self.pending.popitem(last=False)
            self.energy -= e
            self.lost += 1
            self.lost_energy += e
        while self.early and next(iter(self.early.values())) < horizon:
            self.early.popitem(last=False)
        if not self.pending:
            self.energy = 0.0            # no round-off drift


class Aggregator:
    """The page's data from the sides' snapshots.

    Parameters
    ----------
    cfg : dict
        Resolved scenario config.
    roles : sequence of str
        The sides shown (``("master", "slave")`` for ``pspm teleop``, one for ``pspm side``).
    """

    def __init__(self, cfg, roles):
        self.cfg, self.roles = cfg, tuple(roles)
        self.n = cfg["dof"]
        self.max_delay = float(cfg["network"]["delay"]["max"])
        self.T0 = None
        self.latest = {}             # role -> the latest snapshot (its scalars)
        self.first = {}              # role -> (W0, V0) at its first snapshot with energies
        self.bins = OrderedDict()    # bin index -> {series: value}
        self.emitted = -1            # the last bin index emitted
        self.history = deque()       # emitted rows (t, {series: value}) of the last WINDOW
        self.periods = {r: Ring(PERIODS_KEPT) for r in self.roles}
        self.delays = {r: np.zeros(DELAY_BINS + 1, dtype=np.int64) for r in self.roles}
        self.flight = {r: _Flight() for r in self.roles}     # packets sent by role
        self.margin_min = None
        self.margin = None
        self.late = 0                # samples that came after their bin was emitted
        self.snapshots = dict.fromkeys(self.roles, 0)
        self.now = None
        self.relay = None            # the relay's latest channel settings (delay, loss, duplicate)

    # -- input --------------------------------------------------------------------------
    def update(self, snap):
        """Take one side's snapshot (a dict as ``SideLink`` sends it)."""
        role = snap.get("role")
        if role not in self.snapshots:
            return
        self.snapshots[role] += 1
        self.latest[role] = {**self.latest.get(role, {}), **{k: v for k, v in snap.items() if k != "rows"}}
        t = snap.get("t")
        if isinstance(t, (int, float)) and math.isfinite(t):
            self.now = t if self.now is None else max(self.now, t)
        rows = snap.get("rows") or []
        if rows and self.T0 is None:
            self.T0 = rows[0][0]
        for r in rows:
            self._sample(role, r)
        for v in snap.get("periods") or ():
            self.periods[role].add(v)
        h = self.delays[role]
        for d in snap.get("delays") or ():
            h[min(int(max(d, 0.0) / DELAY_BIN), DELAY_BINS)] += 1
        if "pk_sent" in snap and role in self.flight:
            self.flight[role].sent_rows(snap["pk_sent"])
        other = OTHER[role]
        if "pk_recv" in snap and other in self.flight:
            self.flight[other].received_rows(snap["pk_recv"], self.now or 0.0)
        if snap.get("ke") is not None and snap.get("W") is not None and role not in self.first:
            self.first[role] = (snap["W"], self._V(snap), snap)

    def _sample(self, role, r):
        n, s = self.n, SIDES[role]
        t = r[0] - self.T0
        k = int(round(t / GRID))
        if k <= self.emitted:
            self.late += 1
            return
        b = self.bins.setdefault(k, {})
        b[f"x{s}"] = r[1]
        b[f"f{s}"] = r[1 + n]
        b[f"y{s}"] = r[1 + 2 * n]
        b[f"ybar{s}"] = r[1 + 3 * n]
        b[f"E{s}"] = r[1 + 4 * n]
        if len(r) > 2 + 4 * n:           # the master's hand: its reference and whether it grasps
            b["xh"] = r[2 + 4 * n]
            b["grasp"] = r[2 + 5 * n]
        if n >= 2:                        # the pad of a 2-D pointer shows the second axis too
            b[f"x{s}_1"] = r[2]
            if len(r) > 2 + 4 * n:
                b["xh_1"] = r[3 + 4 * n]

    @staticmethod
    def _V(snap):
        return snap["ke"] + snap["spring"] + snap["E"]

    # -- output -------------------------------------------------------------------------
    def _energy(self):
        """(energy in flight [J], passivity margin now [J]) or (None, None) without energies."""
        if self.now is not None:
            for f in self.flight.values():
                f.expire(self.now, self.max_delay)
        inflight = sum(f.energy for f in self.flight.values()) if len(self.roles) == 2 else None
        if not self.first:
            return inflight, None
        m = 0.0
        for role, (W0, V0, _) in self.first.items():
            q = self.latest[role]
            m += V0 + (q["W"] - W0) - self._V(q)
            if len(self.roles) == 1:          # one side: the network is its port
                m += q["energy_credited"] - q["energy_sent"] - q["energy_discarded"]
        if inflight is not None:
            m -= inflight
        return inflight, m

    def frame(self, panels=True):
        """What changed since the last frame: {"t": [...], "series": {name: [...]}, "panels": {...}}
        (``panels`` False: None there, the percentiles and histograms not computed)."""
        inflight, margin = self._energy()
        if margin is not None:
            self.margin = margin
            self.margin_min = margin if self.margin_min is None else min(self.margin_min, margin)
        t_out, rows = [], []
        if self.now is not None and self.T0 is not None:
            upto = int(math.floor((self.now - self.T0 - LAG) / GRID))
            while self.bins:
                k = next(iter(self.bins))
                if k > upto:
                    break
                b = self.bins.pop(k)
                self.emitted = k
                t_out.append(round(k * GRID, 6))
                rows.append(b)
            if rows:      # the energy figures ride on the newest bin (the page spans the gaps)
                rows[-1]["inflight"] = inflight
                rows[-1]["margin"] = margin
        for t, b in zip(t_out, rows, strict=True):
            self.history.append((t, b))
        while self.history and t_out and self.history[0][0] < t_out[-1] - WINDOW:
            self.history.popleft()
        return {"type": "frame", "t": t_out, "series": self._columns(rows),
                "panels": self.panels() if panels else None}

    def _columns(self, rows):
        names = sorted({c for b in rows for c in b})
        return {c: [b.get(c) for b in rows] for c in names}

    def snapshot_history(self):
        """Every emitted sample of the last ``WINDOW`` s, as one frame (for a page that connects)."""
        t = [h[0] for h in self.history]
        return {"type": "frame", "t": t, "series": self._columns([h[1] for h in self.history]),
                "panels": self.panels(), "reset": True}

    def panels(self):
        """The figures beside the plots (see the module docstring)."""
        sides = {}
        for role in self.roles:
            q = self.latest.get(role)
            if q is None:
                sides[role] = {"state": "absent"}
                continue
            per = self.periods[role]
            sides[role] = {
                "state": q.get("state"), "enabled": q.get("enabled"), "mouse": q.get("mouse"), "E": q.get("E"),
                "Ebar": q.get("Ebar"), "session": q.get("session"), "misses": q.get("misses"),
                "period_p50": per.percentile(50), "period_p99": per.percentile(99), "period_max": per.max,
                "snapshots": self.snapshots[role], "link": q.get("link"),
                "energy_sent": q.get("energy_sent"), "energy_credited": q.get("energy_credited")}
        net = {}
        for snd, d in (("master", "1->2"), ("slave", "2->1")):
            rcv = OTHER[snd]
            q = self.latest.get(rcv)
            if q is None or "decode" not in q:
                continue
            dec, rec = q["decode"], q["receiver"]
            ok = dec.get("ok", 0)
            ps = self.latest.get(snd, {})
            sent = ps.get("sent") if snd in self.roles else None
            fl = self.flight.get(snd) if len(self.roles) == 2 else None
            net[d] = {"arrived": ok, "accepted": rec.get("accepted", 0), "stale": rec.get("stale", 0),
                      "duplicates": dec.get("duplicate", 0), "sent": sent,
                      "accepted_pct": 100.0 * rec.get("accepted", 0) / max(1, sent if sent else ok),
                      "lost": None if fl is None else fl.lost,
                      "in_flight": None if fl is None else len(fl.pending),
                      "rejected": {k: v for k, v in dec.items() if k not in ("ok", "handshake", "duplicate") and v},
                      "delay_hist": self.delays[rcv].tolist(), "delay_bin": DELAY_BIN}
        return {"sides": sides, "network": net, "margin": self.margin, "margin_min": self.margin_min,
                "inflight": sum(f.energy for f in self.flight.values()) if len(self.roles) == 2 else None,
                "late_samples": self.late, "relay": self.relay}
