"""Core blocks of the ranks of a node, and pinning every thread of a process (Linux)."""

import os
import threading

import pytest

from demflow.parallel.pinning import core_blocks, cores_text, pin_process


def test_core_blocks_follow_the_ranks_threads_in_order():
    assert core_blocks([1, 2, 2, 5], list(range(16))) == [[0], [1, 2], [3, 4], [5, 6, 7, 8, 9]]
    # the pool as the launcher left it: any cores, taken in order
    assert core_blocks([2, 1], [9, 4, 6]) == [[4, 6], [9]]
    assert core_blocks([2, 2], [0, 1, 2]) is None


def test_cores_text_joins_runs():
    assert cores_text([0, 1, 2, 3, 8, 10, 11]) == "0-3,8,10-11"
    assert cores_text([5]) == "5"


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
def test_pin_process_pins_threads_started_before():
    """A thread running before the call (as numba's pool does) is pinned too; the affinity
    is put back afterwards."""
    before = os.sched_getaffinity(0)
    core = min(before)
    ready, stop = threading.Event(), threading.Event()
    seen = {}

    def worker():
        seen["tid"] = threading.get_native_id()
        ready.set()
        stop.wait(10)

    t = threading.Thread(target=worker)
    t.start()
    ready.wait(10)
    try:
        assert pin_process([core]) >= 2
        assert os.sched_getaffinity(seen["tid"]) == {core}
        assert os.sched_getaffinity(0) == {core}
    finally:
        stop.set()
        t.join()
        pin_process(sorted(before))
    assert os.sched_getaffinity(0) == before
