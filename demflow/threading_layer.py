"""numba's CPU threading layer: GNU OpenMP first, then numba's own work queue, TBB last.

numba picks TBB first where the library is installed (a distribution's libtbb12, the ``tbb``
wheel). With oneTBB 2021 a parallel kernel call costs about 430 us of launch against 10 us
with OpenMP (a prange loop over 20,000 elements on 2 threads, 18,000 calls:
``tools/bench_threading_layer.py``, benchmarks/threading_layer.md), and the process's exit
waits on TBB's finalisation, longer the more calls were made: 3 s after 18,000 calls on a
quiet machine, 17 s with one core busy, and a run stopped after 655,871 steps was still in
it two minutes later, spinning on a core (numba's ``unload_tbb`` in ``tbb::finalize``). A
DEM run makes ten kernel calls a step, so demflow asks for OpenMP first. A layer chosen by the user
(``NUMBA_THREADING_LAYER`` or ``NUMBA_THREADING_LAYER_PRIORITY`` in the environment) is kept.
The results do not depend on the layer: every kernel writes each row from one thread.
"""

from __future__ import annotations

import os
import sys

PRIORITY = ["omp", "workqueue", "tbb"]


def prefer() -> None:
    """Set numba's layer priority, unless the environment names one; before the first
    parallel kernel call (numba starts its layer then), so at demflow's import. Before numba
    is imported the environment variable carries it (numba reads it at its import, and a
    child process, an MPI rank, inherits it); after, numba's config."""
    if "NUMBA_THREADING_LAYER" in os.environ or "NUMBA_THREADING_LAYER_PRIORITY" in os.environ:
        return
    if "numba" not in sys.modules:
        os.environ["NUMBA_THREADING_LAYER_PRIORITY"] = " ".join(PRIORITY)
        return
    from numba.core import config

    config.THREADING_LAYER_PRIORITY = list(PRIORITY)


def name() -> str:
    """The layer in use ('none' before the first parallel call)."""
    import numba

    try:
        return numba.threading_layer()
    except ValueError:          # no parallel kernel has run yet
        return "none"
