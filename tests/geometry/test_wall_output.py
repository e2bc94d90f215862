"""The walls in the outputs: their loads in snapshots.h5, timings.h5 and the rerun recording,
their triangles in the XDMF (following a moving mesh) and in the recording, and in
``demflow describe``."""

import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from demflow.cli import cli
from helpers import particle, scene_dict
from meshes import square, write_stl

U = 0.1       # the belt's speed (m/s)
DT = 1e-5
EVERY = 10


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """Two spheres in a drum with end plates over a mesh belt moving at U."""
    tmp = tmp_path_factory.mktemp("wall-output")
    write_stl(tmp / "belt.stl", square(0.05))
    d = scene_dict(
        domain={"lo": [-0.1, -0.1, -0.1], "hi": [0.1, 0.1, 0.1]},
        walls={"box": True,
               "cylinders": [{"point": [0, 0, 0], "axis": [0, 1, 0], "radius": 0.09,
                              "length": [-0.05, 0.05], "motion": {"rpm": 30}}],
               "meshes": [{"file": "belt.stl", "motion": {"velocity": [U, 0, 0]}}]},
        gravity=[0, 0, -9.81], contact={"restitution": 0.5, "friction": 0.3},
        time={"dt": DT, "steps": 40},
        output={"snapshots": {"every": EVERY}, "rerun": {"every": EVERY}},
        particles=[{"list": [particle((0.0, 0.0, 0.004996), 0.005),
                             particle((0.0, 0.0, -0.085004), 0.005)]}])
    (tmp / "scene.yaml").write_text(yaml.safe_dump(d))
    res = CliRunner().invoke(cli, ["run", str(tmp / "scene.yaml"), "--out", str(tmp / "out"),
                                   "--quiet"])
    assert res.exit_code == 0, res.output
    desc = CliRunner().invoke(cli, ["describe", str(tmp / "scene.yaml")])
    assert desc.exit_code == 0, desc.output
    return tmp / "out", desc.output


def test_loads_agree_between_outputs(run_dir):
    """snapshots.h5 and timings.h5 hold the same loads at the same steps; the belt, touched,
    carries a downward force, the walls out of contact none."""
    out, _ = run_dir
    with h5py.File(out / "snapshots.h5") as f:
        snap = f["totals/wall_load"][()]
        names = list(f["totals/wall_load"].attrs["walls"])
        steps = f["totals/step"][()]
    with h5py.File(out / "timings.h5") as f:
        timed = f["wall_load"][()]
        timed_steps = f["step"][()]
        assert list(f.attrs["walls"]) == names
    assert names[-2:] == ["cylinder 0", "mesh 0 (belt.stl)"]
    common = np.intersect1d(steps, timed_steps)
    assert common.size >= 3
    a = snap[np.searchsorted(steps, common)]
    b = timed[np.searchsorted(timed_steps, common)]
    assert np.array_equal(a, b)
    assert (a[:, -1, 2] < 0).all()                    # the belt is pressed down
    assert (a[:, -2, 2] < 0).all()                    # so is the drum, at its bottom
    assert not a[:, :6].any()                         # the box walls touch nothing


def test_xdmf_follows_the_moving_mesh(run_dir):
    """Each snapshot's walls grid reads that snapshot's wall points; the belt's vertices have
    moved U t along x, the drum's turned in its plane (the same radius)."""
    out, _ = run_dir
    root = ET.parse(out / "snapshots.xdmf").getroot()
    with h5py.File(out / "snapshots.h5") as f:
        ref = f["walls/points"][()]
        for grid in root.findall("./Domain/Grid/Grid"):
            walls = grid.find("./Grid[@Name='walls']")
            path = walls.find("./Geometry/DataItem").text.split(":")[1]
            step = int(grid.get("Name").split()[1])
            assert path == f"/snapshots/{step:010d}/wall_points"
            now = f[path][()]
            t = step * DT
            belt = slice(-4, None)                   # the mesh's vertices come last
            assert np.allclose(now[belt] - ref[belt], [U * t, 0, 0], rtol=0, atol=1e-15)
            drum = now[:-4]
            radius = np.hypot(drum[-96:, 0], drum[-96:, 2])
            assert np.allclose(radius, 0.09, rtol=1e-12)


def test_recording_shows_walls_and_their_loads(run_dir):
    out, _ = run_dir
    from test_rerun import column, read, rows

    ents = read(out / "run.rrd")
    for k in ("/world/walls/box", "/world/walls/cylinder_0", "/world/walls/mesh_0_belt_stl",
              "/walls/mesh_0_belt_stl/force_z", "/walls/cylinder_0/torque_y"):
        assert k in ents, sorted(ents)
    # the moving mesh is logged at each log (steps 0, 10, .., 40)
    assert rows(ents["/world/walls/mesh_0_belt_stl"]) == 5
    with h5py.File(out / "timings.h5") as f:
        fz = f["wall_load"][:, -1, 2]
    logged = [v for v in column(ents["/walls/mesh_0_belt_stl/force_z"], "Scalars:scalars")
              if v is not None]
    assert np.allclose(np.ravel(logged), fz, rtol=1e-6)


def test_describe_lists_each_wall(run_dir):
    _, text = run_dir
    assert "cylinder 0: cylinder of radius 0.09 m" in text
    assert "turning at 3.14159 rad/s (30 rpm)" in text
    assert "mesh 0: belt.stl, 2 triangles; moving at [0.1, 0.0, 0.0] m/s" in text
