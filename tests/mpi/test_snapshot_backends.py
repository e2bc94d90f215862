"""Snapshots with the contact network and moving walls at 2 ranks, under either back end (the
collective mpio writer where h5py has MPI, as in CI's second environment): the run ends (a
dataset that one rank writes must not wait for the others) and its file holds what the
one-rank run's holds."""

import json
import sys
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "geometry"))
from meshes import square, write_stl  # noqa: E402
from mpirun import mpiexec, write_scene  # noqa: E402
from test_decomposition import SCENE  # noqa: E402


def test_network_and_moving_walls_under_both_back_ends(tmp_path):
    write_stl(tmp_path / "belt.stl", square(0.04))
    d = json.loads(json.dumps(SCENE))
    d["time"]["steps"] = 100
    d["walls"] = {"box": True, "meshes": [{"file": "belt.stl", "translate": [0.04, 0.04, 0.0],
                                           "motion": {"velocity": [0.05, 0.0, 0.0]}}]}
    d["output"] = {"snapshots": {"every": 50, "network": True}}
    scene = write_scene(tmp_path / "scene.yaml", d)
    files = {}
    for n in (1, 2):
        res = mpiexec(n, "run", scene, "--out", tmp_path / f"r{n}", "--quiet", timeout=180)
        assert res.returncode == 0, res.stderr[-3000:]
        files[n] = h5py.File(tmp_path / f"r{n}" / "snapshots.h5")
    one, two = files[1], files[2]
    last = sorted(one["snapshots"])[-1]
    for key in ("network/pair", "network/normal_force", "wall_points", "x"):
        a, b = one["snapshots"][last][key][()], two["snapshots"][last][key][()]
        assert a.shape == b.shape and a.shape[0] > 0, key
        assert np.array_equal(a, b), key
    assert np.array_equal(one["totals/wall_load"][()], two["totals/wall_load"][()])
