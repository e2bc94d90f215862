"""Numba's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``), made safe and quicker for the GPU
tests that run under it.

The simulator runs every thread of a block as a Python thread; its block manager polls them
all until the block ends. Two consequences, both handled here and nowhere else:

* Its ``cuda.shared.array`` looks the array up by the calling line and creates it when it is
  missing, without a lock: two threads of a block that interleave there get two different
  arrays, and a block reduction or scan then reads memory that no thread wrote (seen at a
  thread switch interval of 20 us: a prefix sum gave an index of 1.4e14). :func:`apply`
  puts the look-up under a lock, keyed by the calling line as before.
* At Python's thread switch interval of 5 ms, the manager's polling holds the interpreter
  while the block's threads wait to run: ``tests/gpu/cases.py periodic`` took 72 s, and
  44 s at 0.5 ms, 42 s at 0.1 ms (548 s at 50 ms). :func:`apply` sets 0.1 ms.

Only a process that runs the simulator is changed; on a real GPU nothing here is imported.
"""

from __future__ import annotations

import sys
import threading

SWITCH_INTERVAL = 1.0e-4     # s, the interpreter's thread switch interval under the simulator
# blocks of the simulated kernels: a quarter and an eighth of the real ones (128 threads, a
# scan tile of 512), since the simulator starts a Python thread for each thread of a block
# however few rows a launch has
THREADS = 32
SCAN_BLOCK = 64

_applied = False


def apply() -> bool:
    """Lock the simulator's shared-array look-up and shorten the thread switch interval, once
    per process. Returns False (and changes nothing) where the simulator's shared-array class
    is not the one this was written against (numba-cuda 0.30: ``FakeCUDAShared`` keeping its
    arrays in ``_allocations``)."""
    global _applied
    if _applied:
        return True
    try:
        from numba.cuda.simulator.kernelapi import FakeCUDAShared
    except ImportError:
        return False
    import numpy as np
    from numba.core import types
    from numba.np import numpy_support

    original = FakeCUDAShared.array
    probe = FakeCUDAShared(0)
    if not isinstance(getattr(probe, "_allocations", None), dict):
        return False
    lock = threading.Lock()

    def array(self, shape, dtype, alignment=None):
        if alignment is not None or shape == 0:
            return original(self, shape, dtype, alignment)   # not used by demflow's kernels
        if isinstance(dtype, types.Type):
            dtype = numpy_support.as_dtype(dtype)
        frame = sys._getframe(1)
        caller = (frame.f_code.co_filename, frame.f_lineno)
        with lock:
            res = self._allocations.get(caller)
            if res is None:
                res = self._allocations[caller] = np.empty(shape, dtype)
        return res

    FakeCUDAShared.array = array
    sys.setswitchinterval(SWITCH_INTERVAL)
    _applied = True
    return True
