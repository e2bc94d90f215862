"""Decomposition invariance under real mpiexec: 1, 2, 3 and 4 ranks give the same bits.

With friction, rolling resistance, walls and contact history active, the trajectory after
several repartitions (particles and their history migrate, ghosts are chosen anew) must equal
the one-rank trajectory in every bit (DESIGN 2.1).
"""

import numpy as np
import pytest

from mpirun import last_snapshot, mpiexec, write_scene

SCENE = {
    "name": "mpi",
    "domain": {"lo": [0, 0, 0], "hi": [0.08, 0.08, 0.08]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.4, "friction": 0.5, "rolling_friction": 0.05},
    "walls": {"box": True},
    "gravity": [0.0, 0.0, -9.81],
    "time": {"dt": 2e-5, "steps": 400},
    "neighbour": {"skin": 0.0004},
    "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.08, 0.08, 0.05]},
                               "cells": [16, 16, 10], "diameter_fraction": 0.95,
                               "speed": [0.3, 0.8], "seed": 4, "material": "m"}}],
    "output": {"snapshots": {"every": 400}},
    "parallel": {"repartition": {"period": 60, "check_every": 20, "imbalance_threshold": 0.05}},
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("decomp")
    scene = write_scene(tmp / "scene.yaml", SCENE)
    out = {}
    for n in (1, 2, 3, 4):
        res = mpiexec(n, "run", scene, "--out", tmp / f"r{n}", "--quiet")
        assert res.returncode == 0, res.stderr[-3000:]
        out[n] = (last_snapshot(tmp / f"r{n}"), res.stderr)
    return out


def test_contacts_and_repartitions_happen(runs):
    import re

    (snap, attrs), log = runs[4]
    assert attrs["contacts"] > 500 and attrs["step"] == 400
    assert int(re.search(r"(\d+) repartitions", log).group(1)) >= 6
    counts = [int(c) for c in re.search(r"owned particles \[([\d, ]+)\]", log).group(1).split(",")]
    assert len(counts) == 4 and min(counts) > 0 and sum(counts) == 2560
    assert np.abs(snap["omega"]).max() > 0


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_contact_count_is_each_pair_once(runs, n):
    """The snapshot's contact count (each pair counted once over all ranks, at the rank of
    its lower id, from the flags the force kernel left) equals a brute-force count of the
    overlapping pairs of the snapshot's positions: exact integers, no tolerance."""
    (snap, attrs), _ = runs[n]
    x, r = snap["x"], snap["radius"]
    # the kernel's test in its own arithmetic: dx^2 + dy^2 + dz^2 < (r_a + r_b)^2
    dx, dy, dz = (x[:, None, c] - x[None, :, c] for c in range(3))
    rsum = r[:, None] + r[None, :]
    overlapping = np.triu(dx * dx + dy * dy + dz * dz < rsum * rsum, k=1)
    assert attrs["contacts"] == int(overlapping.sum()) > 500


@pytest.mark.parametrize("n", [2, 3, 4])
def test_bit_identical_to_one_rank(runs, n):
    (ref, _), _ = runs[1]
    (got, _), log = runs[n]
    assert np.array_equal(ref["id"], got["id"])
    for k in ("x", "v", "omega"):
        assert ref[k].tobytes() == got[k].tobytes(), f"{k} differs at {n} ranks"


def test_describe_under_mpi_shows_weights(tmp_path):
    scene = write_scene(tmp_path / "scene.yaml", SCENE)
    res = mpiexec(3, "describe", scene)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "MPI: 3 ranks; initial weights [0.3333, 0.3333, 0.3333]" in res.stdout
    assert "+ rcb_migrate" in res.stdout and "+ ghost_exchange" in res.stdout
    assert res.stdout.count("pipeline (in step order)") == 1      # rank 0 only
