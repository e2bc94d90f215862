"""demflow asks numba for OpenMP first (demflow.threading_layer): TBB's launches cost about
20 times OpenMP's, and its finalisation holds a long run's process at exit for minutes."""

import os
import subprocess
import sys

PROBE = """
import demflow
import numpy as np
import numba
from numba import njit, prange
from numba.core import config

@njit(parallel=True)
def touch(a):
    for i in prange(a.size):
        a[i] += 1.0

touch(np.zeros(4096))
print(" ".join(config.THREADING_LAYER_PRIORITY), numba.threading_layer())
"""


def probe(**env_extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_THREADING_LAYER")}
    env.update(env_extra, NUMBA_NUM_THREADS="2")
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.split()


def test_openmp_is_asked_for_first():
    # numba's own order is tbb, omp, workqueue; OpenMP ships with numba's wheels
    *priority, layer = probe()
    assert priority == ["omp", "workqueue", "tbb"]
    assert layer == "omp"


def test_the_users_layer_is_kept():
    *priority, layer = probe(NUMBA_THREADING_LAYER="workqueue")
    assert layer == "workqueue"
    *priority, layer = probe(NUMBA_THREADING_LAYER_PRIORITY="workqueue omp tbb")
    assert priority == ["workqueue", "omp", "tbb"] and layer == "workqueue"
