"""The ``parallel.slow`` test aid: a slowed rank waits (f - 1) times its kernel time, asleep
or spinning, and the wait counts as load on the load clock."""

import time
from types import SimpleNamespace

import pytest

from demflow.config.schema import Parallel
from demflow.stages.parallel import EmulatedSlowdown, kernel_seconds
from demflow.state import Timers

KERNEL_CPU = 0.05     # s of kernel CPU time in the step the aid stretches
FACTOR = 3.0          # the rank is 3x slower: it waits 2 x 0.05 s


def _stage(wait):
    parallel = Parallel(slow={0: FACTOR}, load_clock="cpu", slow_wait=wait)
    ctx = SimpleNamespace(scene=SimpleNamespace(parallel=parallel), rank=0, timers=Timers())
    stage = EmulatedSlowdown()
    stage.setup(None, ctx)
    ctx.timers.add("contact_forces", KERNEL_CPU, KERNEL_CPU)
    return stage, ctx


@pytest.mark.parametrize("wait", ["sleep", "spin"])
def test_slowed_rank_waits_its_factor(wait):
    """A spin holds the core for the wait in process CPU time; a sleep frees it. The bounds:
    the wait is at least 0.1 s of the clock it runs on, and a sleep spends under a quarter of
    it on the CPU (a spin's loop spends all of it)."""
    stage, ctx = _stage(wait)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    stage.run(None, ctx)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    expected = (FACTOR - 1.0) * KERNEL_CPU
    if wait == "spin":
        assert cpu >= expected
    else:
        assert wall >= expected and cpu < 0.25 * expected


def test_spin_counts_on_the_cpu_clock():
    """On the CPU clock a spin counts with its CPU seconds, a sleep with its wall seconds
    (a sleep spends no CPU time, and would not count at all)."""
    timers = Timers()
    timers.add("contact_forces", 1.0, 0.5)
    timers.add("emulated_slowdown", 3.0, 2.0)
    assert kernel_seconds(timers, "cpu", spin=True) == 0.5 + 2.0
    assert kernel_seconds(timers, "cpu") == 0.5 + 3.0
    assert kernel_seconds(timers, "wall", spin=True) == 1.0 + 3.0
