"""Moving walls and meshes across a checkpoint: a run resumed halfway ends where the whole run
ends, bit for bit (the walls' poses follow the time, the mesh contact history is in the
checkpoint), also at another rank count, and without the STL file (the checkpoint holds the
placed mesh)."""

import math
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from helpers import particle, scene_dict
from meshes import square, write_stl

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "mpi"))
from mpirun import last_snapshot, mpiexec  # noqa: E402

STEPS = 120


def scene(mesh_file):
    """Five spheres held by static friction on a belt (a mesh tilted by 10 degrees, mu = 0.4,
    moving at 0.1 m/s along y, the spheres with it), and one sliding in a drum turning at
    60 rpm: mesh history that matters (a spring below the Coulomb limit), list rebuilds as
    the belt moves, a moving analytic wall."""
    tilt = math.radians(10.0)
    normal = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    spheres = []
    for x0 in (-0.03, -0.015, 0.0, 0.015, 0.03):
        c = np.array([x0, 0.0, -x0 * math.tan(tilt)]) + (0.005 - 2e-6) * normal
        spheres.append(particle(c, 0.005, (0.0, 0.1, 0.0)))
    spheres.append(particle((0.0, 0.0, -0.0849), 0.005, (0.2, 0.0, 0.0)))
    return scene_dict(
        domain={"lo": [-0.1, -0.1, -0.1], "hi": [0.1, 0.1, 0.1]},
        walls={"cylinders": [{"point": [0, 0, 0], "axis": [0, 1, 0], "radius": 0.09,
                              "motion": {"rpm": 60}}],
               "meshes": [{"file": mesh_file, "rotate": {"axis": [0, 1, 0], "angle": 10.0},
                           "motion": {"velocity": [0, 0.1, 0]}}]},
        gravity=[0, 0, -9.81], contact={"restitution": 0.5, "friction": 0.4},
        time={"dt": 1e-5, "steps": STEPS}, neighbour={"skin": 0.0002},
        checks={"max_initial_overlap": 0.05},
        output={"snapshots": {"every": STEPS // 2}, "checkpoints": {"every": STEPS // 2}},
        particles=[{"list": spheres}])


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wall-resume")
    write_stl(tmp / "belt.stl", square(0.05))
    path = tmp / "scene.yaml"
    path.write_text(yaml.safe_dump(scene("belt.stl")))
    res = mpiexec(1, "run", path, "--out", tmp / "whole", "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    return tmp


def loads(out):
    with h5py.File(out / "snapshots.h5") as f:
        return f["totals/wall_load"][()]


@pytest.mark.parametrize("ranks", [1, 2])
def test_resume_is_bit_identical(whole, ranks, tmp_path):
    ckpt = whole / "whole" / "ckpt" / f"step_{STEPS // 2:010d}.h5"
    with h5py.File(ckpt) as f:
        assert f["particles/mesh_hist"].shape[1:] == (6, 6)
        assert np.any(f["particles/mesh_tag"][()] != 0), "the checkpoint must hold history"
    # the STL file is gone: the resumed run takes the mesh from the checkpoint
    (whole / "belt.stl").unlink(missing_ok=True)
    copy = tmp_path / "ckpt.h5"
    copy.write_bytes(ckpt.read_bytes())
    res = mpiexec(ranks, "resume", copy, "--out", tmp_path / "resumed", "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    (a, sa), (b, sb) = last_snapshot(whole / "whole"), last_snapshot(tmp_path / "resumed")
    assert sa["step"] == sb["step"] == STEPS
    for k in ("id", "x", "v", "omega"):
        assert a[k].tobytes() == b[k].tobytes(), k
    assert loads(whole / "whole")[-1].tobytes() == loads(tmp_path / "resumed")[-1].tobytes()
