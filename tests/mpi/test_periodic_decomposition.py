"""Decomposition and thread invariance with periodic boundaries and fixed particles, under
real mpiexec: a frictional bed on a rough base of fixed spheres, periodic along x and y,
driven by gravity tilted by 26 degrees (a chute), gives the same bits at 1, 2, 3 and 4 ranks
and at 1 and 2 threads (DESIGN 2.1). Particles cross the periodic faces (they wrap at
rebuilds), pairs meet across them through images, the base stays where it was, and the
ranks repartition while the bed flows."""

import math
import re

import h5py
import numpy as np
import pytest

from mpirun import last_snapshot, mpiexec, write_scene

TILT = math.radians(26.0)
SCENE = {
    "name": "periodic-chute",
    "domain": {"lo": [0.0, 0.0, 0.0], "hi": [0.03, 0.02, 0.04], "periodic": ["x", "y"]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.4, "friction": 0.5, "rolling_friction": 0.05},
    "walls": {"box": True},          # the floor and the lid: z is not periodic
    "gravity": [9.81 * math.sin(TILT), 0.0, -9.81 * math.cos(TILT)],
    "time": {"dt": 2e-5, "steps": 600},
    "neighbour": {"skin": 0.0004},
    "output": {"snapshots": {"every": 100}, "checkpoints": {"every": 250, "keep": 3}},
    "parallel": {"repartition": {"period": 60, "check_every": 20, "imbalance_threshold": 0.05}},
    # a base of 96 fixed spheres of d = 2.5 mm, touching, on the floor; above it 768 spheres
    # of d = 2.4 mm, thrown at 0.3 .. 0.8 m/s
    "particles": [{"lattice": {"region": {"lo": [0.0, 0.0, 0.0], "hi": [0.03, 0.02, 0.0025]},
                               "cells": [12, 8, 1], "diameter_fraction": 1.0,
                               "material": "m"}, "fixed": True},
                  {"lattice": {"region": {"lo": [0.0, 0.0, 0.0026], "hi": [0.03, 0.02, 0.0226]},
                               "cells": [12, 8, 8], "diameter_fraction": 0.95,
                               "speed": [0.3, 0.8], "seed": 4, "material": "m"}}],
}
LAYOUTS = [(1, 1), (1, 2), (2, 1), (3, 1), (4, 1)]      # (ranks, threads per rank)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("periodic")
    scene = write_scene(tmp / "scene.yaml", SCENE)
    out = {}
    for ranks, threads in LAYOUTS:
        where = tmp / f"r{ranks}t{threads}"
        res = mpiexec(ranks, "run", scene, "--out", where, "--quiet", "--threads", threads,
                      NUMBA_NUM_THREADS=str(threads), timeout=400)
        assert res.returncode == 0, res.stderr[-3000:]
        with h5py.File(where / "snapshots.h5") as f:
            first = f["snapshots"][sorted(f["snapshots"])[0]]["x"][:]
            contacts = f["totals/contacts"][()]
        out[ranks, threads] = (last_snapshot(where), first, contacts, res.stderr)
    # the one-rank run resumed at 2 ranks from its checkpoint of step 250 (particles outside
    # their faces until the next rebuild wraps them)
    res = mpiexec(2, "resume", tmp / "r1t1" / "ckpt" / "step_0000000250.h5", "--out",
                  tmp / "resumed", "--quiet", timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    out["resumed"] = last_snapshot(tmp / "resumed")
    return out


def test_particles_cross_the_faces_and_ranks_repartition(runs):
    """Several particles cross the face x = 0.03 m (the flow runs along +x) and come back
    near x = 0, every snapshot from step 100 holds contacts, and 4 ranks repartition."""
    (last, attrs), first, contacts, log = runs[4, 1]
    assert attrs["step"] == 600
    assert (contacts[1:] > 0).all()
    assert last["x"][:, 0].min() >= 0.0 and last["x"][:, 0].max() < 0.03   # wrapped
    # a particle that crossed x = 0.03 m is back near x = 0: its x fell
    assert (last["x"][:, 0] < first[:, 0] - 0.02).sum() >= 5
    base = last["id"] < 96
    assert np.array_equal(last["x"][base], first[base]) and (last["v"][base] == 0).all()
    assert last["x"][~base, 2].min() > 0.0025, "the bed rests on the base"
    assert int(re.search(r"(\d+) repartitions", log).group(1)) >= 3


@pytest.mark.parametrize("layout", LAYOUTS[1:], ids=lambda l: f"{l[0]}ranks-{l[1]}threads")
def test_bit_identical_to_one_rank_one_thread(runs, layout):
    (ref, _), _, ref_contacts, _ = runs[1, 1]
    (got, _), _, got_contacts, _ = runs[layout]
    assert np.array_equal(ref["id"], got["id"])
    for k in ("x", "v", "omega"):
        assert ref[k].tobytes() == got[k].tobytes(), f"{k} differs at {layout}"
    assert np.array_equal(ref_contacts, got_contacts)


def test_resumed_at_two_ranks_continues_the_same_bits(runs):
    (ref, attrs), _, _, _ = runs[1, 1]
    got, got_attrs = runs["resumed"]
    assert got_attrs["step"] == attrs["step"] == 600
    for k in ("id", "x", "v", "omega"):
        assert ref[k].tobytes() == got[k].tobytes(), k
