"""Insertion and outlets under real mpiexec: spheres poured into a slice periodic along y
(an insertion source whose region spans the period, so that candidates near one face meet
the images of spheres near the other) slide down an incline and leave through an open
face, and a region at the bottom takes the rest: the same ids, trajectories and removed
counts and masses, to the bit, at 1, 2, 3 and 4 ranks (DESIGN 2.1, 10); a run resumed
mid-insertion at 2 ranks from the one-rank run's checkpoint ends with the same bits."""

import h5py
import numpy as np
import pytest

from mpirun import last_snapshot, mpiexec, write_scene

SCENE = {
    "name": "pour-drain",
    "domain": {"lo": [0.0, 0.0, 0.0], "hi": [0.03, 0.02, 0.04], "periodic": ["y"]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.5, "friction": 0.5},
    "walls": {"box": True, "planes": [{"point": [0.0, 0.0, 0.012],
                                       "normal": [0.4, 0.0, 1.0]}]},
    "gravity": [0.0, 0.0, -9.81],
    "time": {"dt": 2e-5, "steps": 4000},
    "neighbour": {"skin": 0.0004},
    "outlets": {"faces": ["x-hi"],
                "regions": [{"box": {"lo": [0.0, 0.0, 0.0], "hi": [0.03, 0.02, 0.004]}}]},
    # 10,000 spheres/s (100 every 10 ms) of radius 0.8 .. 1.1 mm into the top, falling
    "particles": [{"insert": {"region": {"box": {"lo": [0.002, 0.0, 0.025],
                                                 "hi": [0.02, 0.02, 0.038]}},
                              "rate": 10000.0, "count": 600, "interval": 0.01,
                              "velocity": [0.0, 0.0, -0.5], "seed": 5, "material": "m",
                              "radius": {"kind": "uniform", "min": 0.0008, "max": 0.0011}}}],
    "output": {"snapshots": {"every": 500}, "checkpoints": {"every": 1200, "keep": 4}},
    "parallel": {"repartition": {"period": 300, "check_every": 50}},
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("flows")
    scene = write_scene(tmp / "scene.yaml", SCENE)
    out = {}
    for ranks in (1, 2, 3, 4):
        where = tmp / f"r{ranks}"
        res = mpiexec(ranks, "run", scene, "--out", where, "--quiet", timeout=400)
        assert res.returncode == 0, res.stderr[-3000:]
        with h5py.File(where / "snapshots.h5") as f:
            t = f["totals"]
            flows = {k: t[k][()] for k in ("step", "inserted", "inserted_mass", "removed",
                                            "removed_mass")}
        out[ranks] = (last_snapshot(where), flows, res.stderr)
    res = mpiexec(2, "resume", tmp / "r1" / "ckpt" / "step_0000001200.h5", "--out",
                  tmp / "resumed", "--quiet", timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    out["resumed"] = last_snapshot(tmp / "resumed")
    return out


def test_the_pour_fills_and_drains(runs):
    """Insertions at 10, 20, ... ms add their 100 until 600 (the count), all placed; the
    outlets remove some while the run goes, and what is left is what came in less what went
    out."""
    (last, attrs), flows, _ = runs[1]
    assert attrs["step"] == 4000
    assert flows["inserted"][-1] == 600
    assert (np.diff(flows["removed"]) >= 0).all() and flows["removed"][-1] > 20
    assert len(last["id"]) == flows["inserted"][-1] - flows["removed"][-1]
    # the ids are those of the spheres inserted that have not left: distinct, below 600
    assert np.unique(last["id"]).size == len(last["id"]) and last["id"].max() < 600


@pytest.mark.parametrize("ranks", [2, 3, 4])
def test_bit_identical_to_one_rank(runs, ranks):
    (ref, _), ref_flows, _ = runs[1]
    (got, _), got_flows, _ = runs[ranks]
    assert np.array_equal(ref["id"], got["id"])
    for k in ("x", "v", "omega"):
        assert ref[k].tobytes() == got[k].tobytes(), f"{k} differs at {ranks} ranks"
    for k, v in ref_flows.items():
        assert v.tobytes() == got_flows[k].tobytes(), f"{k} differs at {ranks} ranks"


def test_resumed_mid_insertion_at_two_ranks_continues_the_same_bits(runs):
    (ref, _), flows, _ = runs[1]
    got, attrs = runs["resumed"]
    assert attrs["step"] == 4000
    assert flows["inserted"][flows["step"] == 1000][0] < 600, "the checkpoint is mid-insertion"
    for k in ("id", "x", "v", "omega"):
        assert ref[k].tobytes() == got[k].tobytes(), k
