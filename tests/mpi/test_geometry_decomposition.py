"""Decomposition and thread invariance with real geometry, under real mpiexec: a hopper (a
triangle mesh, the shipped configs/geometry/hopper.stl) and a rotating drum (a turning
cylinder and turning end plates) give the same bits at 1, 2 and 3 ranks and at 1 and 2
threads, particles, their mesh history and the loads on every wall (DESIGN 2.1)."""

import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from mpirun import last_snapshot, mpiexec, write_scene

ROOT = Path(__file__).resolve().parents[2]
BASE = {
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.4, "friction": 0.5, "rolling_friction": 0.05},
    "gravity": [0.0, 0.0, -9.81],
    "time": {"dt": 2e-5, "steps": 400},
    "neighbour": {"skin": 0.0004},
    "output": {"snapshots": {"every": 100}},
    "parallel": {"repartition": {"period": 60, "check_every": 20, "imbalance_threshold": 0.05}},
}
SCENES = {
    # 512 spheres (d = 2.6 mm) on a lattice in the cone of the shipped hopper, thrown at it:
    # 0.6 m/s outwards and 0.3 m/s down (tests/mpi/test_geometry_decomposition.hopper_bed)
    "hopper": dict(BASE, name="hopper", domain={"lo": [-0.06, -0.06, -0.05],
                                                 "hi": [0.06, 0.06, 0.15]},
                   walls={"box": True,
                          "meshes": [{"file": str(ROOT / "configs/geometry/hopper.stl")}]},
                   particles=[{"file": {"path": "bed.csv", "material": "m"}}]),
    # 720 spheres in a drum of radius 30 mm turning at 120 rpm, its end plates with it
    "drum": dict(BASE, name="drum", domain={"lo": [-0.032, -0.012, -0.032],
                                             "hi": [0.032, 0.012, 0.032]},
                 walls={"cylinders": [{"point": [0, 0, 0], "axis": [0, 1, 0], "radius": 0.03,
                                       "motion": {"rpm": 120}}],
                        "planes": [{"point": [0, -0.01, 0], "normal": [0, 1, 0],
                                    "motion": {"rpm": 120, "axis": [0, 1, 0],
                                               "origin": [0, 0, 0]}},
                                   {"point": [0, 0.01, 0], "normal": [0, -1, 0],
                                    "motion": {"rpm": 120, "axis": [0, 1, 0],
                                               "origin": [0, 0, 0]}}]},
                 particles=[{"lattice": {"region": {"lo": [-0.018, -0.009, -0.022],
                                                    "hi": [0.018, 0.009, 0.008]},
                                         "cells": [12, 6, 10], "diameter_fraction": 0.95,
                                         "speed": [0.3, 0.8], "seed": 4, "material": "m"}}]),
}
LAYOUTS = [(1, 1), (1, 2), (2, 1), (3, 1)]      # (ranks, threads per rank)


def hopper_bed(path: Path) -> None:
    """8 x 8 x 8 spheres of d = 2.6 mm, 2.75 mm apart, the lowest at z = 14.0 mm (the corner
    ones about 0.1 mm from the cone), each moving outwards at 0.6 m/s and down at 0.3 m/s."""
    c = -0.013 + 0.00275 * (np.arange(8) + 0.5)
    x, y, z = (a.ravel() for a in np.meshgrid(c, c, 0.0126 + 0.00275 * (np.arange(8) + 0.5),
                                              indexing="ij"))
    rho = np.hypot(x, y)
    v = np.stack([0.6 * x / rho, 0.6 * y / rho, np.full_like(x, -0.3)], axis=1)
    rows = np.column_stack([x, y, z, np.full_like(x, 0.0013), v])
    np.savetxt(path, rows, delimiter=",", header="x,y,z,radius,vx,vy,vz", comments="")


def wall_loads(out):
    """(walls' loads (snapshots, walls, 6), particle contacts, wall contacts per snapshot)."""
    with h5py.File(out / "snapshots.h5") as f:
        return (f["totals/wall_load"][()], f["totals/contacts"][()],
                f["totals/wall_contacts"][()])


@pytest.fixture(scope="module", params=sorted(SCENES))
def runs(request, tmp_path_factory):
    name = request.param
    tmp = tmp_path_factory.mktemp(f"geometry-{name}")
    if name == "hopper":
        hopper_bed(tmp / "bed.csv")
    scene = write_scene(tmp / "scene.yaml", SCENES[name])
    out = {}
    for ranks, threads in LAYOUTS:
        where = tmp / f"r{ranks}t{threads}"
        res = mpiexec(ranks, "run", scene, "--out", where, "--quiet", "--threads", threads,
                      NUMBA_NUM_THREADS=str(threads), timeout=400)
        assert res.returncode == 0, res.stderr[-3000:]
        out[ranks, threads] = (last_snapshot(where), wall_loads(where), res.stderr)
    return name, out


def test_the_walls_are_touched_and_ranks_repartition(runs):
    """Every snapshot from step 200 on holds particle and wall contacts (a granular gas: each
    collision lasts about 0.1 ms of the run's 8 ms), the wall that shapes the flow (the mesh;
    the drum's cylinder) carries a load at each, and the ranks repartition."""
    name, out = runs
    (_, attrs), (loads, contacts, wall_contacts), log = out[3, 1]
    assert attrs["step"] == 400
    assert (contacts[2:] > 0).all() and (wall_contacts[2:] > 0).all()
    shaping = -1 if name == "hopper" else 0
    assert (np.abs(loads[2:, shaping, :3]).sum(axis=1) > 0).all()
    assert int(re.search(r"(\d+) repartitions", log).group(1)) >= 3


@pytest.mark.parametrize("layout", LAYOUTS[1:], ids=lambda l: f"{l[0]}ranks-{l[1]}threads")
def test_bit_identical_to_one_rank_one_thread(runs, layout):
    name, out = runs
    (ref, _), (ref_loads, _, _), _ = out[1, 1]
    (got, _), (got_loads, _, _), _ = out[layout]
    assert np.array_equal(ref["id"], got["id"])
    for k in ("x", "v", "omega"):
        assert ref[k].tobytes() == got[k].tobytes(), f"{name}: {k} differs at {layout}"
    assert ref_loads.tobytes() == got_loads.tobytes(), f"{name}: wall loads differ at {layout}"
