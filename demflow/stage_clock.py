"""The time of each device stage on a GPU rank, read from the device's own clock.

Kernel launches are asynchronous: a stage that only launches returns to the host long before
its kernels finish. Synchronising at the end of every stage would make the host timer true,
but it also empties the device's queue at each stage boundary: the device then idles while
the host prepares the next launches (some tens of microseconds a stage, several percent of a
dense step). Instead, :class:`StageClock` records a CUDA event before and after each device
stage and reads their separation once a step, when the last event has completed:

    t_stage = t(end event) - t(start event)

The start event completes when the device reaches it -- once the previous stage's kernels
are done -- and the end event once this stage's kernels are, so a stage is charged its own
kernels and any gap within it in which the device waited for the host (a blocking copy, host
work between launches); the host stages between device stages keep their host timers.
Events are made once per stage key and reused. ``cuda.event_elapsed_time`` has a resolution
of about half a microsecond (CUDA Driver API, cuEventElapsedTime).

Under numba's CUDA simulator every launch runs to completion on the host and events carry
no time: there the clock reads the host's wall clock at the same two points.
"""

from __future__ import annotations

import time


class StageClock:
    """Start and stop events of each device stage; :meth:`settle` books them into the
    timers once the device has reached the last of them."""

    def __init__(self, cuda, simulated: bool):
        self.cuda = cuda
        self.simulated = simulated
        self.events: dict[str, tuple] = {}
        self.pending: list[tuple[str, float, float]] = []   # key, host seconds, cpu seconds
        self.last = None
        self._t0 = 0.0

    def start(self, key: str) -> None:
        if self.simulated:
            self._t0 = time.perf_counter()
            return
        pair = self.events.get(key)
        if pair is None:
            pair = self.events[key] = (self.cuda.event(timing=True),
                                       self.cuda.event(timing=True))
        pair[0].record()

    def stop(self, key: str, cpu_seconds: float) -> None:
        if self.simulated:
            self.pending.append((key, time.perf_counter() - self._t0, cpu_seconds))
            return
        end = self.events[key][1]
        end.record()
        self.last = end
        self.pending.append((key, 0.0, cpu_seconds))

    def settle(self, timers) -> None:
        """Wait for the device to pass the last stop, then add each stage's device seconds
        (wall seconds under the simulator) and host CPU seconds to its timer bucket."""
        if not self.pending:
            return
        if not self.simulated:
            self.last.synchronize()
        for key, host_seconds, cpu_seconds in self.pending:
            if self.simulated:
                seconds = host_seconds
            else:
                start, end = self.events[key]
                seconds = start.elapsed_time(end) * 1e-3      # ms -> s
            timers.add(key, seconds, cpu_seconds)
        self.pending.clear()
