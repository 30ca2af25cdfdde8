"""Packet channel model, deterministic from a seed, and the receiver's acceptance rule.

Each side sends a packet every ``period`` [s] carrying (sequence number, send time, position,
dE_x).  Every copy of a packet gets its own one-way delay [s] from a distribution in ``DELAYS``
(``recorded``: a ``ping -D`` or ``t, rtt`` recording, see ``pspm.network.recorded``) and is lost
with probability ``loss`` (Bernoulli), or by a ``GilbertElliott`` burst-loss chain; with
probability ``duplicate`` a packet is sent twice.
``draw_copies`` draws this fate for any packets (the simulator's ``make_schedule`` for a whole run,
the UDP relay of ``pspm.runtime.relay`` per datagram: one channel model for both).
The receiver (``classify``) accepts a packet only if it is newer than the newest accepted one
(the paper's dropping of time-swapped packets) and credits the dE of every distinct packet
exactly once, duplicates included.
"""
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from pspm.network.recorded import read_recorded, recorded_delay

ACCEPT, STALE, DUPLICATE = 0, 1, 2


def _uniform(rng, seq, spec, direction=0, t=None):
    return rng.uniform(spec["min"], spec["max"], len(seq))


def _constant(rng, seq, spec, direction=0, t=None):
    return np.full(len(seq), float(spec["min"]))


def _trace(rng, seq, spec, direction=0, t=None):
    d = spec["_trace"]
    col = d[:, min(direction, d.shape[1] - 1)]      # one column serves both directions
    return col[seq % len(col)]


def _recorded(rng, seq, spec, direction=0, t=None):
    if t is None:
        raise ValueError("network.delay.kind = 'recorded' needs the packets' send times")
    r = spec["_recorded"]
    return recorded_delay(r["recording"], t, one_way=r["one_way"], fit=r["fit"], duration=r["duration"])


#: one-way delay distributions by TOML name:
#: f(rng, seq, spec, direction, t) -> delay [s] of each copy, shape (len(seq),) (t: the copies'
#: send times [s] from the start of the run, or None where the caller has none)
DELAYS = {"uniform": _uniform, "constant": _constant, "trace": _trace, "recorded": _recorded}

#: loss models by TOML name (``network.loss_model``); "bernoulli" is ``network.loss`` per copy
LOSS_MODELS = ("bernoulli", "gilbert")


class GilbertElliott:
    """Gilbert-Elliott burst loss: a two-state Markov chain over the packets of one direction.

    At each packet the chain moves from good to bad with probability ``p`` and from bad to good
    with ``r``; a copy is then lost with ``loss_good`` or ``loss_bad``.  With ``loss_good`` 0 and
    ``loss_bad`` 1 the loss bursts are the bad sojourns: geometric, P(length = k) =
    r (1 - r)^(k-1), mean 1/r, and the loss rate is p / (p + r).  The chain starts in its
    stationary distribution (bad with probability p / (p + r) at the first packet).

    Parameters
    ----------
    p, r : float
        Transition probabilities per packet, good -> bad and bad -> good, in [0, 1], p + r > 0.
    loss_good, loss_bad : float
        Loss probability of a copy in each state, in [0, 1].
    """

    def __init__(self, *, p, r, loss_good=0.0, loss_bad=1.0):
        for k, v in (("p", p), ("r", r), ("loss_good", loss_good), ("loss_bad", loss_bad)):
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"network.gilbert.{k}: must be in [0, 1], got {v!r}")
        if p + r <= 0.0:
            raise ValueError("network.gilbert.p, r: p + r must be > 0 (else the chain never moves)")
        self.p, self.r, self.loss_good, self.loss_bad = float(p), float(r), float(loss_good), float(loss_bad)
        self.bad = None            # the state at the last packet (None: not started)

    @classmethod
    def from_config(cls, net):
        """The model of a resolved ``network`` config, or None for Bernoulli loss."""
        if net.get("loss_model", "bernoulli") != "gilbert":
            return None
        g = net["gilbert"]
        return cls(p=g["p"], r=g["r"], loss_good=g["loss_good"], loss_bad=g["loss_bad"])

    @property
    def loss_rate(self):
        """Stationary loss probability of a copy."""
        pb = self.p / (self.p + self.r)
        return (1.0 - pb) * self.loss_good + pb * self.loss_bad

    def states(self, rng, n):
        """Advance the chain by ``n`` packets (one draw each) -> whether each is in the bad
        state, shape (n,)."""
        u = rng.random(n)
        out = np.empty(n, bool)
        bad, pb = self.bad, self.p / (self.p + self.r)
        for i in range(n):
            if bad is None:
                bad = bool(u[i] < pb)             # the first packet: the stationary draw
            else:
                bad = bool(u[i] >= self.r) if bad else bool(u[i] < self.p)
            out[i] = bad
        self.bad = bad
        return out


def read_trace(path):
    """Read a delay trace: one delay [s] per line, or two comma-separated columns
    (master->slave, slave->master); ``#`` starts a comment.  Used cyclically per packet."""
    rows = []
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read: {exc}") from None
    for i, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if line:
            try:
                rows.append([float(v) for v in line.replace(",", " ").split()])
            except ValueError:
                raise ValueError(f"{path} line {i}: expected numbers [s], got {line[:40]!r}") from None
    if not rows or len({len(r) for r in rows}) != 1 or len(rows[0]) > 2:
        raise ValueError(f"{path}: expected 1 or 2 numeric columns of times [s]")
    d = np.asarray(rows, float)
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError(f"{path}: values must be finite and >= 0 s")
    return d


@dataclass(frozen=True)
class Schedule:
    """Arrivals of one direction, in arrival order.

    Attributes
    ----------
    n_sent : int
        Packets sent (sequence numbers 0 .. n_sent - 1, sent at seq * period).
    tick : ndarray of int64, shape (m,)
        Receiver servo tick of each arriving copy (first tick at or after arrival).
    seq : ndarray of int64, shape (m,)
        Sequence number of each arriving copy.
    delay : ndarray, shape (m,)
        One-way delay of each arriving copy [s].
    n_lost : int
        Copies lost.
    late_seq, late_delay : ndarray, shape (l,)
        Sequence numbers and delays [s] of the copies not lost that arrive after the run's last
        tick (still travelling when it ends).
    """

    n_sent: int
    tick: np.ndarray
    seq: np.ndarray
    delay: np.ndarray
    n_lost: int
    late_seq: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    late_delay: np.ndarray = field(default_factory=lambda: np.zeros(0))


def load_delay_spec(delay, *, recorded=None, duration=None):
    """The delay spec of ``draw_copies`` from a resolved ``network.delay`` config: a copy of it,
    with the trace file read into ``"_trace"`` (shape (m, 1 or 2) [s]) for kind = "trace", and
    for kind = "recorded" the recording with ``recorded`` (the resolved ``network.recorded``:
    one_way, fit) and the run's ``duration`` [s] in ``"_recorded"``."""
    spec = dict(delay)
    if spec["kind"] == "trace":
        spec["_trace"] = read_trace(spec["file"])
    elif spec["kind"] == "recorded":
        rec = recorded or {"one_way": 0.5, "fit": "loop"}
        spec["_recorded"] = {"recording": read_recorded(spec["file"]), "one_way": float(rec["one_way"]),
                             "fit": rec["fit"], "duration": duration}
    return spec


def draw_copies(rng, seqs, *, delay_spec, loss, duplicate, direction=0, t_send=None, loss_model=None):
    """Draw the channel's fate of packets: duplication, one-way delay and loss of each copy.

    The one channel model of pspm: ``make_schedule`` (the simulator) calls it for a whole run,
    the UDP relay for each datagram.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    seqs : array_like of int, shape (n,)
        Sequence numbers of the packets sent (the trace index for kind = "trace").
    delay_spec : dict
        ``network.delay`` config (kind, min [s], max [s], and ``_trace`` for kind = "trace",
        see ``load_delay_spec``).
    loss, duplicate : float
        Probability that a copy is lost, and that a packet is sent twice.
    direction : int
        0 master->slave, 1 slave->master (the trace column if the trace has two).
    t_send : array_like, shape (n,), optional
        Send time of each packet [s] from the start of the run (kind = "recorded" needs it).
    loss_model : GilbertElliott, optional
        Burst loss instead of ``loss`` (its chain advances by the n packets; both copies of a
        duplicated packet share its state).  None: Bernoulli loss with ``loss``, drawn as ever.

    Returns
    -------
    copy_seqs : ndarray of int64, shape (m,)
        Sequence number of each copy: ``seqs`` first, then those duplicated (n <= m <= 2 n).
    delays : ndarray, shape (m,)
        One-way delay of each copy [s].
    lost : ndarray of bool, shape (m,)
        Whether each copy is lost.
    """
    kind = delay_spec["kind"]
    if kind not in DELAYS:
        raise ValueError(f"network.delay.kind: must be one of {', '.join(map(repr, DELAYS))}, got {kind!r}")
    seqs = np.asarray(seqs, dtype=np.int64).reshape(-1)
    # the order of the draws is part of the model: a seed gives the same schedule as ever
    dup = rng.random(len(seqs)) < duplicate
    copy_seqs = np.concatenate([seqs, seqs[dup]])
    t = None
    if t_send is not None:
        t = np.asarray(t_send, float).reshape(-1)
        t = np.concatenate([t, t[dup]])
    delays = np.asarray(DELAYS[kind](rng, copy_seqs, delay_spec, direction, t), float)
    if loss_model is None:
        lost = rng.random(len(copy_seqs)) < loss
    else:
        bad = loss_model.states(rng, len(seqs))
        bad = np.concatenate([bad, bad[dup]])
        lost = rng.random(len(copy_seqs)) < np.where(bad, loss_model.loss_bad, loss_model.loss_good)
    return copy_seqs, delays, lost


def make_schedule(rng, *, n_sent, period, Ts, n_ticks, delay_spec, loss, duplicate, direction=0,
                  send_times=None, loss_model=None):
    """Draw the arrivals of one direction.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness (the run is reproducible from the seed).
    n_sent : int
        Number of packets sent, at times seq * period [s].
    period, Ts : float
        Packet period and servo period [s]; period is a multiple of Ts.
    n_ticks : int
        Servo ticks of the run; copies arriving later are never received.
    delay_spec : dict
        ``network.delay`` config (kind, min, max, and ``_trace`` for kind = "trace").
    loss, duplicate : float
        Probability that a copy is lost, and that a packet is sent twice.
    direction : int
        0 master->slave, 1 slave->master (the trace column).
    send_times : ndarray, shape (n_sent,), optional
        Send time of each packet [s] (a virtual environment's update times); default
        seq * period.
    loss_model : GilbertElliott, optional
        Burst loss instead of Bernoulli ``loss`` (see ``draw_copies``).
    """
    seq = np.arange(n_sent, dtype=np.int64)
    t_send = seq * period if send_times is None else np.asarray(send_times, float)[seq]
    seqs, delays, lost = draw_copies(rng, seq, delay_spec=delay_spec, loss=loss, duplicate=duplicate,
                                     direction=direction, t_send=t_send, loss_model=loss_model)
    sent_at = seqs * period if send_times is None else np.asarray(send_times, float)[seqs]
    send_tick = np.ceil(sent_at / Ts - 1e-9).astype(np.int64)
    arrive = sent_at + delays
    # first servo tick at or after the arrival, never the send tick itself (>= 1 tick latency)
    tick = np.maximum(np.ceil(arrive / Ts - 1e-9).astype(np.int64), send_tick + 1)
    keep = ~lost & (tick < n_ticks)
    late = ~lost & (tick >= n_ticks)
    order = np.lexsort((np.arange(len(seqs))[keep], arrive[keep], tick[keep]))
    return Schedule(n_sent=int(n_sent), tick=tick[keep][order], seq=seqs[keep][order],
                    delay=delays[keep][order], n_lost=int(lost.sum()), late_seq=seqs[late], late_delay=delays[late])


@njit(cache=True, inline="always")
def classify(seq, newest, seen):
    """Receiver rule for one arriving copy.

    Parameters
    ----------
    seq : int
        Its sequence number.
    newest : int
        Newest accepted sequence number so far (-1 if none).
    seen : bool
        Whether a copy of this sequence number arrived before.

    Returns
    -------
    int
        ``DUPLICATE`` (ignore entirely), ``ACCEPT`` (new position, credit dE) or ``STALE``
        (older than the newest accepted: drop the position, credit dE).
    """
    if seen:
        return DUPLICATE
    if seq > newest:
        return ACCEPT
    return STALE
