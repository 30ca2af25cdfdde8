"""``bench.flood_run(pin=True)``: the side on CPU 0, the master and flooder (this process) on CPU 1
while it runs, this process's CPUs given back after (the flood bench's figures, not timed here)."""
import os

import pytest

from pspm import bench


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or not {0, 1} <= os.sched_getaffinity(0),
                    reason="needs CPUs 0 and 1 (Linux)")
def test_pinned_flood_run_gives_this_process_its_cpus_back():
    before = os.sched_getaffinity(0)
    r = bench.flood_run(1.0, 2000.0, kind="forged", pin=True)
    assert os.sched_getaffinity(0) == before
    assert r["pinned"] is True
    assert r["ticks"] > 100 and r["servo_period_p50"] > 0
    assert r["flood_sent"] > 0 and r["flood_read"] > 0
    # forgeries are refused, never credited: no flood datagram decodes
    assert r["ok"] <= r["packets_sent_genuine"]
