"""Per-side logs of the data packets a side sent and received, and what a pair's logs say.

Each side logs every packet its loop emits (``packets_sent.csv``: ``n, session, seq, t_send,
dE``; ``session`` 16 hex digits, empty with ``seq`` -1 for a packet that had no session to be
sealed in, i.e. was never sent) and every authenticated copy it received
(``packets_received.csv``: ``session, seq, t_arrival``, the host clock's time of the tick that
read it): one row per (session, seq), the first authenticated copy, whatever the number of
copies, so that a replay flood never grows the log.  Later copies are only counted (``copies``):
a datagram byte for byte an authenticated one of the latest ``RECENT`` (a copy the relay
duplicated: the replay window drops it before any decryption, and an identical datagram needs
none).  Anybody on the path can replay a copy, so ``copies`` is a count, never evidence; a
forgery reusing a sequence number never matches (``foreign``).

``pair_packets`` joins one side's sent log with the other side's received log on (session,
sequence number): the rows of the run contract's ``packets.csv`` for that side's packets and
the direction's loss figures, counted on distinct sequence numbers (``lost`` = sent and never
delivered; duplicate copies never hide a loss).

May import numpy only.
"""
import csv
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

SENT_FILE, RECEIVED_FILE = "packets_sent.csv", "packets_received.csv"
SENT_COLS = ("n", "session", "seq", "t_send", "dE")
RECEIVED_COLS = ("session", "seq", "t_arrival")
#: authenticated datagrams remembered to recognise their copies (20 s of packets at 200 per second)
RECENT = 4096

_SENT = np.dtype([("sent", "?"), ("session", "u8"), ("seq", "i8"), ("t_send", "f8"), ("dE", "f8")])
_RECV = np.dtype([("session", "u8"), ("seq", "i8"), ("t_arrival", "f8")])


class _Rows:
    """A growing structured array (amortised O(1) appends); ``trim`` forgets all but the latest
    rows (``base``: the number of rows forgotten, the global index of the first one kept)."""

    def __init__(self, dtype, cap=1024):
        self.a, self.n, self.base = np.zeros(cap, dtype), 0, 0

    def add(self, *values):
        if self.n == len(self.a):
            self.a = np.concatenate([self.a, np.zeros_like(self.a)])
        self.a[self.n] = values
        self.n += 1

    def data(self):
        return self.a[:self.n]

    def since(self, i):
        """The rows of global index >= ``i`` still kept."""
        return self.a[max(i - self.base, 0):self.n]

    def trim(self, keep):
        if self.n > 2 * keep:
            drop = self.n - keep
            self.a[:keep] = self.a[drop:self.n]
            self.n, self.base = keep, self.base + drop


class PacketLog:
    """What one side sent and received, packet by packet.

    ``sent(session, seq, t_send, dE)`` for every packet the loop emits (``session`` None: no
    session, not sent); ``delivered(data, pkt, t)`` for each datagram the transport opened
    ("ok"); ``copy(data, session, seq, t)`` for each one its replay window called a duplicate
    (logged only if identical to an authenticated one).
    """

    def __init__(self):
        self._sent = _Rows(_SENT)
        self._recv = _Rows(_RECV)
        self._recent = OrderedDict()       # (session, seq) -> the authenticated datagram's bytes
        self.copies = 0                    # duplicate copies identical to an authenticated datagram
        self.foreign = 0                   # "duplicates" identical to none (forged, or too old)

    def sent(self, session, seq, t_send, dE):
        """One packet the loop emitted at ``t_send`` [s] carrying ``dE`` [J]."""
        if session is None:
            self._sent.add(False, 0, -1, t_send, dE)
        else:
            self._sent.add(True, session, seq, t_send, dE)

    def delivered(self, data, pkt, t):
        """The first authenticated copy of ``pkt`` (its datagram ``data``), read at ``t`` [s]."""
        self._recv.add(pkt.session, pkt.seq, t)
        self._recent[(pkt.session, pkt.seq)] = bytes(data)
        if len(self._recent) > RECENT:
            self._recent.popitem(last=False)

    def copy(self, data, session, seq, t):
        """A datagram the replay window dropped as seen: counted as a copy (True) only if it is
        byte for byte the authenticated datagram of (``session``, ``seq``); never a row."""
        if self._recent.get((session, seq)) == bytes(data):
            self.copies += 1
            return True
        self.foreign += 1
        return False

    def sent_rows(self):
        """Structured array of the packets emitted: sent, session, seq, t_send [s], dE [J] (since
        the last ``trim``)."""
        return self._sent.data()

    def received_rows(self):
        """Structured array of the packets received (their first authenticated copy): session,
        seq, t_arrival [s] (since the last ``trim``)."""
        return self._recv.data()

    @property
    def n_sent(self):
        """Packets emitted, all of them (trimmed ones included)."""
        return self._sent.base + self._sent.n

    @property
    def n_received(self):
        """Packets received, all of them (trimmed ones included)."""
        return self._recv.base + self._recv.n

    def sent_since(self, i):
        """The rows of the packets emitted from the ``i``-th on (those still kept)."""
        return self._sent.since(i)

    def received_since(self, i):
        """The rows of the packets received from the ``i``-th on (those still kept)."""
        return self._recv.since(i)

    def trim(self, keep=RECENT):
        """Forget all but the latest ``keep`` rows of each log (once they are on disk: the
        memory of a run of hours stays bounded); ``write`` then writes only what is kept."""
        self._sent.trim(keep)
        self._recv.trim(keep)

    def write(self, out):
        """``packets_sent.csv`` and ``packets_received.csv`` into the directory ``out``."""
        _write(Path(out) / SENT_FILE, SENT_COLS,
               ([i, f"{int(q['session']):016x}" if q["sent"] else "", int(q["seq"]), repr(float(q["t_send"])),
                 repr(float(q["dE"]))] for i, q in enumerate(self.sent_rows())))
        _write(Path(out) / RECEIVED_FILE, RECEIVED_COLS,
               ([f"{int(q['session']):016x}", int(q["seq"]), repr(float(q["t_arrival"]))]
                for q in self.received_rows()))


def _write(path, cols, rows):
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows(rows)
    os.replace(tmp, path)


def read_sent(path):
    """``packets_sent.csv`` -> structured array as ``PacketLog.sent_rows``."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))[1:]
    a = np.zeros(len(rows), _SENT)
    for i, (_, sess, seq, t, dE) in enumerate(rows):
        a[i] = (bool(sess), int(sess, 16) if sess else 0, int(seq), float(t), float(dE))
    return a


def read_received(path):
    """``packets_received.csv`` -> structured array as ``PacketLog.received_rows``."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))[1:]
    a = np.zeros(len(rows), _RECV)
    for i, (sess, seq, t) in enumerate(rows):
        a[i] = (int(sess, 16), int(seq), float(t))
    return a


def pair_packets(sent, received, copies=None):
    """One direction: the sender's log of packets sent against the receiver's of copies received.

    Parameters
    ----------
    sent : structured array
        The sender's packets (``read_sent``): sent, session, seq, t_send [s], dE [J].
    received : structured array
        The receiver's authenticated copies (``read_received``): session, seq, t_arrival [s];
        one row per (session, seq) since issue 23 (older logs: a row per copy).
    copies : int, optional
        The receiver's count of copies beyond the first (its summary's ``copies_received``);
        None: counted from the rows (a log with a row per copy).

    Returns
    -------
    rows : dict of ndarray
        ``seq`` (the packet's number in the sender's send order: the wire's sequence number
        starts again with each session), ``t_send`` [s], ``dE`` [J], ``arrivals``
        (authenticated copies received; 0 if none, and for a packet never sent), ``t_arrival``
        (the first copy's [s], nan if none): the sender's rows of ``packets.csv``.
    figures : dict of int
        ``sent`` (packets sent), ``unsent`` (emitted without a session), ``delivered`` (distinct
        sequence numbers received), ``lost`` (sent and never delivered), ``copies``
        (authenticated copies received), ``duplicates`` (copies beyond the first: ``copies`` when
        given; ``arrivals`` then counts the first copy only), ``foreign``
        (copies of no packet in the sent log: another life of the sender, not in this log).
    """
    ok = sent["sent"]
    ks = _keys(sent["session"], sent["seq"], received["session"])
    kr = _keys(received["session"], received["seq"], sent["session"])
    arrivals = np.zeros(len(sent), np.int64)
    t_arr = np.full(len(sent), np.nan)
    foreign = len(kr)
    if len(kr):
        order = np.argsort(kr, kind="stable")
        kr, tr = kr[order], received["t_arrival"][order]
        uniq, first, counts = np.unique(kr, return_index=True, return_counts=True)
        t_first = np.minimum.reduceat(tr, first)
        pos = np.minimum(np.searchsorted(uniq, ks), len(uniq) - 1)
        hit = ok & (uniq[pos] == ks)
        arrivals[hit], t_arr[hit] = counts[pos[hit]], t_first[pos[hit]]
        foreign = int(len(kr) - arrivals.sum())
    delivered = int((arrivals > 0).sum())
    rows = {"seq": np.arange(len(sent)), "t_send": sent["t_send"].copy(), "dE": sent["dE"].copy(),
            "arrivals": arrivals, "t_arrival": t_arr}
    dup = int(arrivals.sum()) - delivered if copies is None else int(copies)
    figures = {"sent": int(ok.sum()), "unsent": int((~ok).sum()), "delivered": delivered,
               "lost": int(ok.sum()) - delivered, "copies": delivered + dup,
               "duplicates": dup, "foreign": foreign}
    return rows, figures


def _keys(session, seq, other_session):
    """One int64 key per (session, seq): the session's rank among both logs' sessions, times
    2**40, plus seq (a session never carries 2**40 packets: 174 years at 200 per second)."""
    sessions = np.unique(np.concatenate([session, other_session]))
    return np.searchsorted(sessions, session).astype(np.int64) * (1 << 40) + seq.astype(np.int64)
