"""Bad mesh input: each a clear error with status 2 that names the file (and the triangle),
with nothing written; a degenerate triangle is dropped with a warning that names it."""

import struct

import h5py
import numpy as np
import yaml
from click.testing import CliRunner

from demflow.cli import cli
from helpers import particle, scene_dict
from meshes import square, write_stl


def scene_with_mesh(tmp_path, mesh_file, centre=(0.0, 0.0, 0.02), **mesh):
    d = scene_dict(
        domain={"lo": [-0.1, -0.1, -0.1], "hi": [0.1, 0.1, 0.1]},
        walls={"meshes": [{"file": mesh_file, **mesh}]}, gravity=[0, 0, -9.81],
        contact={"restitution": 0.5, "friction": 0.3},
        time={"dt": 1e-5, "steps": 20}, output={"snapshots": {"every": 10}},
        particles=[{"list": [particle(centre, 0.005)]}])
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def run(tmp_path, scene):
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["run", str(scene), "--out", str(out), "--quiet"])
    return res, out


def refused(tmp_path, scene, *words):
    res, out = run(tmp_path, scene)
    assert res.exit_code == 2, res.output
    for w in words:
        assert w in res.output, res.output
    assert "Traceback" not in res.output
    assert not out.exists()


def test_missing_file(tmp_path):
    refused(tmp_path, scene_with_mesh(tmp_path, "nowhere.stl"), "nowhere.stl", "not found")


def test_empty_file(tmp_path):
    (tmp_path / "empty.stl").write_bytes(b"")
    refused(tmp_path, scene_with_mesh(tmp_path, "empty.stl"), "empty.stl", "empty")


def test_truncated_binary(tmp_path):
    path = write_stl(tmp_path / "cut.stl", square(0.05))
    data = open(path, "rb").read()
    open(path, "wb").write(data[:-30])      # the second triangle's record cut short
    refused(tmp_path, scene_with_mesh(tmp_path, "cut.stl"), "cut.stl", "truncated",
            "2 triangles")


def test_not_stl(tmp_path):
    (tmp_path / "notes.stl").write_text("solid x\nthis is not a facet list\nendsolid x\n" * 3)
    refused(tmp_path, scene_with_mesh(tmp_path, "notes.stl"), "notes.stl")


def test_non_finite_vertex(tmp_path):
    tri = square(0.05)
    tri[1, 2, 0] = np.nan
    write_stl(tmp_path / "nan.stl", tri)
    refused(tmp_path, scene_with_mesh(tmp_path, "nan.stl"), "nan.stl", "triangle 1",
            "non-finite")


def test_non_finite_in_ascii(tmp_path):
    tri = square(0.05)
    tri[0, 0, 2] = np.inf
    write_stl(tmp_path / "inf.stl", tri, ascii=True)
    refused(tmp_path, scene_with_mesh(tmp_path, "inf.stl"), "inf.stl", "triangle 0")


def test_mesh_through_a_particle(tmp_path):
    """A particle that overlaps the mesh at the start (centre 1 mm above it, radius 5 mm)."""
    write_stl(tmp_path / "floor.stl", square(0.05))
    refused(tmp_path, scene_with_mesh(tmp_path, "floor.stl", centre=(0.01, 0.0, 0.001)),
            "floor.stl", "overlap")


def test_binary_count_beyond_file(tmp_path):
    """A header that announces more triangles than the file holds."""
    path = write_stl(tmp_path / "liar.stl", square(0.05))
    data = bytearray(open(path, "rb").read())
    data[80:84] = struct.pack("<I", 1000)
    open(path, "wb").write(bytes(data))
    refused(tmp_path, scene_with_mesh(tmp_path, "liar.stl"), "liar.stl", "1000 triangles")


def test_degenerate_triangle_is_dropped_with_a_warning(tmp_path):
    tri = np.concatenate([square(0.05), [[[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]]]])
    write_stl(tmp_path / "sliver.stl", tri)
    scene = scene_with_mesh(tmp_path, "sliver.stl")
    res, out = run(tmp_path, scene)
    assert res.exit_code == 0, res.output
    said = "dropped 1 degenerate (zero-area) triangle(s): 2"
    assert "sliver.stl" in res.output and said in res.output, res.output
    assert said in (out / "log.txt").read_text()
    assert (out / "snapshots.h5").is_file()


def test_ascii_and_binary_read_alike(tmp_path):
    """The same triangles as ASCII and binary STL give the same trajectory (float32 in both:
    numpy-stl stores vertices as float32)."""
    outs = []
    for ascii in (False, True):
        sub = tmp_path / ("ascii" if ascii else "binary")
        sub.mkdir()
        write_stl(sub / "floor.stl", square(0.05), ascii=ascii)
        res, out = run(sub, scene_with_mesh(sub, "floor.stl", centre=(0.0, 0.0, 0.0051)))
        assert res.exit_code == 0, res.output
        with h5py.File(out / "snapshots.h5") as f:
            last = sorted(f["snapshots"], key=int)[-1]
            outs.append(f["snapshots"][last]["x"][()])
    assert np.array_equal(outs[0], outs[1])
