"""Seconds that numba spends compiling, read from its compile events.

numba compiles a kernel at its first call for a new set of argument types (or loads it from
the on-disk cache, which is fast and raises no compile event). The set-up warms every kernel
of the loop, but a kernel can still compile inside the time loop: a rank whose row count
grows past ``PARALLEL_MIN`` (:mod:`demflow.kernels.dispatch`) (a pour, a repartition that hands
it particles) calls the parallel variant for the first time. Those seconds are not the
kernel's work: booked to the stage, they would make the rank look slow to the balancer for a
whole decision period, and they would hide in the stage's share of the run. The pipeline
therefore moves them from the stage into a ``compilation`` bucket of their own, which the
run's timing table shows and the balancer's load leaves out.

A compilation of one kernel compiles the functions that it calls within the same event pair;
only the outermost pair is counted (numba's ``numba:compile`` events nest).

numba-cuda compiles a GPU kernel at its first launch for a new set of argument types, and
raises no ``numba:compile`` event for it: on a GPU rank the clock also times numba-cuda's
compiler lock (``numba-cuda:compiler_lock``, in numba-cuda's own event registry), which
that compilation holds (:func:`listen_to_cuda`). Without it a cold cache's kernel
compilations of the set-up's force evaluation counted as the cost of a repartition, and the
balancer put off the first one for as long as that cost outweighed the imbalance.
"""

from __future__ import annotations

import time

from numba.core import event

BUCKET = "compilation"


class CompileClock(event.Listener):
    """Total seconds and names of the outermost compilations since the process started."""

    def __init__(self):
        self.seconds = 0.0
        self.kernels: list[str] = []
        self._depth = 0
        self._t0 = 0.0

    def on_start(self, ev):
        if self._depth == 0:
            self._t0 = time.perf_counter()
        self._depth += 1

    def on_end(self, ev):
        self._depth -= 1
        if self._depth == 0:
            self.seconds += time.perf_counter() - self._t0
            disp = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
            fn = getattr(disp, "py_func", None)
            # numba-cuda's lock events name no kernel
            self.kernels.append(getattr(fn, "__name__", None) or
                                ("a CUDA kernel" if ev.kind == CUDA_LOCK else "?"))


_CLOCK: CompileClock | None = None


def clock() -> CompileClock:
    """The process's compile clock, listening from its first use on."""
    global _CLOCK
    if _CLOCK is None:
        _CLOCK = CompileClock()
        event.register("numba:compile", _CLOCK)
    return _CLOCK


CUDA_LOCK = "numba-cuda:compiler_lock"
_CUDA_LISTENING = False


def listen_to_cuda() -> None:
    """Time numba-cuda's compilations too (a GPU rank, once; numba-cuda imported only
    here, where the rank uses it)."""
    global _CUDA_LISTENING
    if _CUDA_LISTENING:
        return
    from numba.cuda.core import event as cuda_event

    class Relay(cuda_event.Listener):
        """numba-cuda's registry takes only its own listeners: this one hands the lock's
        events to the process's clock (one nesting depth for both registries)."""

        def on_start(self, ev):
            clock().on_start(ev)

        def on_end(self, ev):
            clock().on_end(ev)

    cuda_event.register(CUDA_LOCK, Relay())
    _CUDA_LISTENING = True
