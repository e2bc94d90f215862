"""A mixed run under real mpiexec: one GPU rank (simulated without a GPU) beside CPU ranks,
balanced by the weighted RCB, gives the one-rank CPU trajectory within the float64 tolerance
of ``test_cuda_backend.py`` (1e-9 of each field's largest value)."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "mpi"))

from mpirun import last_snapshot, mpiexec, write_scene  # noqa: E402
from test_cuda_backend import REAL  # noqa: E402

SCENE = {
    "name": "mixed",
    "domain": {"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.04]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.5, "friction": 0.5, "rolling_friction": 0.02},
    "walls": {"box": True},
    "gravity": [0.0, 0.0, -9.81],
    "time": {"dt": 2e-5, "steps": 40},
    "neighbour": {"skin": 0.0005},
    "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.03]},
                               "cells": [4, 4, 3], "diameter_fraction": 0.98,
                               "speed": [0.2, 0.5], "seed": 3, "material": "m"}}],
    # the timings series too: it must not move the GPU rank's state to the host; the thermo
    # line reads particle data, as a snapshot does: at the snapshot's step only
    "output": {"snapshots": {"every": 40}, "rerun": {"every": 10, "recording": False},
               "thermo": 40},
    "parallel": {"repartition": {"period": 10, "check_every": 5}},
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    pytest.importorskip("numba.cuda")
    tmp = tmp_path_factory.mktemp("mixed")
    one = write_scene(tmp / "one.yaml", SCENE)
    mixed = write_scene(tmp / "mixed.yaml", {**SCENE, "parallel": {
        **SCENE["parallel"], "devices": ["cpu", "cuda", "cpu"]}})
    env = {} if REAL else {"NUMBA_ENABLE_CUDASIM": "1"}
    r1 = mpiexec(1, "run", one, "--out", tmp / "one", "--quiet", **env)
    r3 = mpiexec(3, "run", mixed, "--out", tmp / "mixed", "--quiet", timeout=600, **env)
    assert r1.returncode == 0, r1.stderr[-3000:]
    assert r3.returncode == 0, r3.stderr[-3000:]
    return last_snapshot(tmp / "one"), last_snapshot(tmp / "mixed"), r3.stderr


def test_mixed_run_reports_its_devices_and_repartitions(runs):
    import re

    log = runs[2]
    assert "rank 1 cuda:0" in log and "rank 0 cpu" in log
    assert int(re.search(r"(\d+) repartitions", log).group(1)) >= 3
    # migration and ghost rebuilds stay on the device: the whole state crosses only for
    # particle output (the snapshot at step 40 and the final host copy), never at a
    # repartition or for the timings series
    ups, downs = map(int, re.search(r"(\d+) uploads, (\d+) downloads", log).groups())
    assert ups == 1 and downs <= 2, (ups, downs)


def test_mixed_run_agrees_with_one_cpu_rank(runs):
    (ref, _), (got, attrs), _ = runs
    assert attrs["step"] == 40 and np.array_equal(ref["id"], got["id"])
    for k in ("x", "v", "omega"):
        err = np.abs(got[k] - ref[k]).max() / np.abs(ref[k]).max()
        assert err <= 1e-9, (k, err)
