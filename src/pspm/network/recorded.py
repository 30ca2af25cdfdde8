"""Networks as people record them: round-trip times from ``ping -D`` or a ``t, rtt`` CSV.

``read_recorded(path)`` reads either format (detected from the text) into a ``Recording``:

- ``ping -D`` output (Linux iputils): lines ``[1734600000.123456] 64 bytes from H: icmp_seq=N
  ttl=T time=R ms``, each a reply: its time stamp [s] and round trip [ms]; the sequence numbers
  that never answered (missing between the first and the last, or reported ``no answer yet for
  icmp_seq=N`` with ``-O``) are the losses.  Other lines (the header, the statistics) are skipped.
- a CSV of two columns ``t, rtt`` in seconds (a header line of names is allowed, ``#`` starts a
  comment); a row whose rtt is empty or ``nan`` is a lost probe.

``network.delay.kind = "recorded"`` makes the one-way delay of a packet sent at time t the
sample last measured at or before t (sample and hold) times ``network.recorded.one_way``
(0.5: half the round trip), the recording either looped (``network.recorded.fit = "loop"``: its
time line repeats, one mean sample interval after its last sample) or stretched over the run's
duration (``"stretch"``).  A lost probe gives no delay: the sample before it holds; losses are
the channel's own (``network.loss``, ``network.loss_model``), and ``trace_stats`` fits a
Gilbert-Elliott model to a recording's losses for them.  May import numpy only.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_PING = re.compile(r"^\[(?P<t>\d+(?:\.\d*)?)\]\s.*?icmp_seq=(?P<seq>\d+).*?time[=<](?P<rtt>[\d.]+)\s*ms")
_PING_MISS = re.compile(r"^\[(?P<t>\d+(?:\.\d*)?)\]\s.*?no answer yet for icmp_seq=(?P<seq>\d+)")


@dataclass(frozen=True)
class Recording:
    """Round-trip samples of one recording.

    Attributes
    ----------
    format : str
        ``"ping"`` or ``"csv"``.
    t : ndarray, shape (m,)
        Time of each answered probe [s] from the first probe (the first is 0 when it answered).
    rtt : ndarray, shape (m,)
        Its round trip [s].
    received : ndarray of bool, shape (n,)
        Per probe in send order, whether it answered (n >= m; n - m lost).
    """

    format: str
    t: np.ndarray
    rtt: np.ndarray
    received: np.ndarray

    @property
    def period(self):
        """Mean interval between probes [s] (the recording's sampling period)."""
        if len(self.t) < 2:
            return 0.0
        n = len(self.received)
        return float((self.t[-1] - self.t[0]) / max(1, n - 1)) if n > 1 else 0.0

    @property
    def span(self):
        """Length of the recording's time line [s]: first to last sample, plus one period."""
        return float(self.t[-1] - self.t[0]) + self.period if len(self.t) else 0.0


def _fail(path, why):
    raise ValueError(f"{path}: {why}")


def _stamp(text):
    """A ``ping -D`` time stamp -> (whole seconds, fraction [s])."""
    whole, _, frac = text.partition(".")
    return int(whole), float("0." + (frac or "0"))


def _read_ping(path, lines):
    got, missing = {}, set()
    for line in lines:
        m = _PING.match(line.strip())
        if m:
            got[int(m["seq"])] = (_stamp(m["t"]), float(m["rtt"]) * 1e-3)
            continue
        m = _PING_MISS.match(line.strip())
        if m:
            missing.add(int(m["seq"]))
    if not got:
        _fail(path, "no reply lines of `ping -D` ([time stamp] ... icmp_seq=N ... time=R ms)")
    seqs = sorted(got)
    lo, hi = min(seqs[0], min(missing, default=seqs[0])), max(seqs[-1], max(missing, default=seqs[-1]))
    received = np.array([q in got for q in range(lo, hi + 1)], bool)
    s0 = got[seqs[0]][0][0]
    # whole seconds apart from the fraction: a float of 1.7e9 s keeps only ~0.2 us
    t = np.array([(got[q][0][0] - s0) + got[q][0][1] for q in seqs])
    rtt = np.array([got[q][1] for q in seqs])
    return Recording("ping", t - t[0], rtt, received)


def _read_csv(path, lines):
    t, rtt, received = [], [], []
    for i, raw in enumerate(lines, 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != 2:
            _fail(path, f"line {i}: expected two columns t, rtt [s], got {line[:40]!r}")
        try:
            ti = float(cells[0])
        except ValueError:
            if not t and not received:       # a header line of names
                continue
            _fail(path, f"line {i}: expected a time [s], got {cells[0][:40]!r}")
        try:
            ri = float(cells[1]) if cells[1] else math.nan
        except ValueError:
            _fail(path, f"line {i}: expected a round trip [s] (or empty: lost), got {cells[1][:40]!r}")
        if not math.isfinite(ti) or (math.isfinite(ri) and ri < 0) or ri == math.inf:
            _fail(path, f"line {i}: times must be finite and round trips >= 0 s")
        received.append(math.isfinite(ri))
        if math.isfinite(ri):
            t.append(ti)
            rtt.append(ri)
    if not t:
        _fail(path, "no samples t, rtt [s]")
    t = np.array(t)
    if np.any(np.diff(t) < 0):
        _fail(path, "times must not decrease")
    return Recording("csv", t - t[0], np.array(rtt), np.array(received, bool))


def read_recorded(path):
    """A ``ping -D`` output or a ``t, rtt`` CSV -> ``Recording``; ValueError (one line) if neither."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read: {exc}") from None
    lines = text.splitlines()
    if any(_PING.match(ln.strip()) or _PING_MISS.match(ln.strip()) for ln in lines):
        return _read_ping(path, lines)
    return _read_csv(path, lines)


def recorded_delay(rec, t, *, one_way=0.5, fit="loop", duration=None):
    """One-way delay [s] of packets sent at times ``t`` [s], shape (k,), from a recording.

    ``fit = "loop"``: the recording's time line repeats every ``rec.span``; ``"stretch"``: it is
    stretched over ``duration`` [s] (the run's).  Sample and hold: the sample last measured at or
    before the (looped or stretched) time.
    """
    t = np.asarray(t, float)
    if fit == "loop":
        u = np.mod(t, rec.span) if rec.span > 0 else np.zeros_like(t)
    elif fit == "stretch":
        if not (duration and duration > 0):
            raise ValueError("network.recorded.fit = 'stretch' needs the run's duration > 0")
        u = t * (rec.span / duration)
    else:
        raise ValueError(f"network.recorded.fit: must be 'loop' or 'stretch', got {fit!r}")
    i = np.clip(np.searchsorted(rec.t, u, side="right") - 1, 0, len(rec.t) - 1)
    return one_way * rec.rtt[i]


def bursts(received):
    """Lengths of the runs of consecutive losses, in order; ndarray of int."""
    lost = ~np.asarray(received, bool)
    if not lost.any():
        return np.zeros(0, np.int64)
    d = np.diff(np.concatenate([[0], lost.astype(np.int8), [0]]))
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


def fit_gilbert(received):
    """Gilbert-Elliott (p, r) of a loss sequence with loss only in the bad state (loss_good 0,
    loss_bad 1): p = P(lost | previous received), r = P(received | previous lost); None where
    the sequence has no transition out of that state."""
    rec = np.asarray(received, bool)
    a, b = rec[:-1], rec[1:]
    n_good, n_bad = int(a.sum()), int((~a).sum())
    p = float((a & ~b).sum() / n_good) if n_good else None
    r = float((~a & b).sum() / n_bad) if n_bad else None
    return p, r


def trace_stats(path, *, one_way=0.5):
    """What ``pspm trace stats FILE`` prints, as a dict (times [s])."""
    rec = read_recorded(path)
    n, m = len(rec.received), len(rec.t)
    q = np.percentile(rec.rtt, [0, 50, 90, 99, 100])
    bl = bursts(rec.received)
    p, r = fit_gilbert(rec.received)
    return {"file": str(path), "format": rec.format, "probes": n, "samples": m, "lost": n - m,
            "loss": (n - m) / n, "span": rec.span, "period": rec.period,
            "rate": 1.0 / rec.period if rec.period > 0 else None,
            "rtt": dict(zip(("min", "p50", "p90", "p99", "max"), map(float, q), strict=True)),
            "one_way": one_way, "delay": dict(zip(("min", "p50", "p90", "p99", "max"), map(float, one_way * q),
                                                  strict=True)),
            "bursts": len(bl), "burst_mean": float(bl.mean()) if len(bl) else None,
            "burst_max": int(bl.max()) if len(bl) else None, "gilbert_p": p, "gilbert_r": r}


def format_stats(s):
    """The lines ``pspm trace stats`` prints."""
    ms = lambda v: f"{1e3 * v:.2f}"  # noqa: E731
    lines = [f"{s['file']}: {s['format']}, {s['samples']} samples of {s['probes']} probes over {s['span']:.2f} s"
             + (f" (every {ms(s['period'])} ms, {s['rate']:.2f} /s)" if s["rate"] else ""),
             "  rtt [ms]        " + ", ".join(f"{k} {ms(v)}" for k, v in s["rtt"].items()),
             f"  one-way [ms]    {s['one_way']:g} rtt: " + ", ".join(f"{k} {ms(v)}" for k, v in s["delay"].items()),
             f"  loss            {s['lost']} of {s['probes']} ({100 * s['loss']:.2f} %)"
             + (f" in {s['bursts']} bursts, mean {s['burst_mean']:.2f}, longest {s['burst_max']}"
                if s["bursts"] else "")]
    if s["bursts"]:
        lines.append(f"  Gilbert-Elliott network.gilbert.p = {s['gilbert_p']:.4g}, network.gilbert.r = "
                     + ("-" if s["gilbert_r"] is None else f"{s['gilbert_r']:.4g}")
                     + " (loss_good = 0, loss_bad = 1)")
    return lines
