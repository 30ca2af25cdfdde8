"""The per-side packet logs and the pair's loss figures (``pspm.runtime.packetlog``), in-process.

Losses are counted on distinct sequence numbers: duplicate copies never hide a loss, a forged
"copy" (a seen sequence number with other bytes) adds no arrival, and packets of two sessions
with the same sequence numbers are told apart.
"""
import numpy as np

from pspm.runtime import wire
from pspm.runtime.packetlog import PacketLog, pair_packets, read_received, read_sent


def _datagram(cipher, sid, seq, t):
    return cipher.seal(sid, seq, t, (0.0,), 0.0)


def test_losses_count_distinct_sequence_numbers_and_copies_must_be_identical(tmp_path):
    tx, rx = PacketLog(), PacketLog()
    c = wire.DataCipher(bytes(32))
    sid_a, sid_b = 0xA1A1A1A1A1A1A1A1, 0x0B0B0B0B0B0B0B0B
    tx.sent(None, -1, 0.0, 0.0)                        # no session yet: never sent
    sent = []
    for seq in range(6):                               # session A: 6 packets
        tx.sent(sid_a, seq, 0.01 * (seq + 1), 1e-4)
        sent.append((sid_a, seq, _datagram(c, sid_a, seq, 0.01 * (seq + 1))))
    for seq in range(3):                               # session B starts again at 0
        tx.sent(sid_b, seq, 0.1 + 0.01 * seq, 2e-4)
        sent.append((sid_b, seq, _datagram(c, sid_b, seq, 0.1 + 0.01 * seq)))
    # delivered: A0 (3 copies), A2, A5 (2 copies), B0, B2; lost: A1, A3, A4, B1 (4 of 9)
    t = 1.0
    for i in (0, 2, 5, 6, 8):
        sid, seq, data = sent[i]
        pkt = wire.Packet(sid, seq, 0.0, (0.0,), 0.0)
        rx.delivered(data, pkt, t)
        t += 0.01
    assert rx.copy(sent[0][2], sid_a, 0, 2.0) and rx.copy(sent[0][2], sid_a, 0, 2.1)
    assert rx.copy(sent[5][2], sid_a, 5, 2.2)
    # a forgery reusing a seen sequence number, and a replay of a packet never delivered: no arrival
    forged = bytearray(sent[2][2])
    forged[-1] ^= 1
    assert not rx.copy(bytes(forged), sid_a, 2, 2.3)
    assert not rx.copy(sent[1][2], sid_a, 1, 2.4)
    assert (rx.copies, rx.foreign) == (3, 2)
    tx.write(tmp_path)
    (tmp_path / "rx").mkdir()
    rx.write(tmp_path / "rx")
    s, r = read_sent(tmp_path / "packets_sent.csv"), read_received(tmp_path / "rx" / "packets_received.csv")
    assert np.array_equal(s, tx.sent_rows()) and np.array_equal(r, rx.received_rows())
    rows, fig = pair_packets(s, r, copies=rx.copies)
    assert fig == {"sent": 9, "unsent": 1, "delivered": 5, "lost": 4, "copies": 8, "duplicates": 3, "foreign": 0}
    # one row per packet received: the copies are counted, never logged (issue 23)
    assert len(r) == 5 and list(rows["arrivals"]) == [0, 1, 0, 1, 0, 0, 1, 1, 0, 1]
    assert np.array_equal(np.isnan(rows["t_arrival"]), rows["arrivals"] == 0)
    assert rows["t_arrival"][1] == 1.0 and rows["t_arrival"][6] == 1.02        # the first copy's time
    assert list(rows["seq"]) == list(range(10)) and rows["dE"][7] == 2e-4
    # the old count, sent - copies received, would say 9 - 8 = 1 lost
    assert fig["sent"] - fig["copies"] == 1
    # a copy of another life of the sender is foreign, never an arrival
    other = PacketLog()
    other.delivered(b"x", wire.Packet(0x77, 0, 0.0, (0.0,), 0.0), 3.0)
    _, fig2 = pair_packets(s, np.concatenate([r, other.received_rows()]))
    assert fig2["foreign"] == 1 and fig2["lost"] == 4


def test_a_replay_flood_never_grows_the_received_log():
    """30,000 byte-identical replays of one authenticated datagram: one row, 30,000 copies."""
    rx = PacketLog()
    c = wire.DataCipher(bytes(32))
    data = _datagram(c, 5, 0, 0.0)
    rx.delivered(data, wire.Packet(5, 0, 0.0, (0.0,), 0.0), 1.0)
    for i in range(30000):
        assert rx.copy(data, 5, 0, 1.0 + i * 1e-5)
    assert len(rx.received_rows()) == 1 and rx.copies == 30000


def test_trimmed_logs_keep_their_global_indices():
    """A streamed run trims its packet logs once they are on disk: the rows since any index are
    still found by index, the counts stay whole, and memory holds at most 2 x keep rows (plus
    what came between two trims)."""
    log = PacketLog()
    for i in range(10000):
        log.sent(7, i, 0.001 * i, 0.0)
        log.delivered(b"d%d" % i, wire.Packet(7, i, 0.0, (0.0,), 0.0), 0.001 * i)
        if i % 100 == 0:
            log.trim(keep=256)
        assert len(log.sent_rows()) <= 2 * 256 + 100 and len(log.received_rows()) <= 2 * 256 + 100
    assert log.n_sent == log.n_received == 10000
    tail = log.sent_since(9990)
    assert list(tail["seq"]) == list(range(9990, 10000))
    assert list(log.received_since(9999)["seq"]) == [9999]
