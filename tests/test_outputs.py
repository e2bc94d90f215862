"""Outputs users post-process: per-particle force, torque and contact count, the contact
network, units on every dataset, the walls in the XDMF, and VTK files read back with VTK."""

import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from demflow.cli import cli
from helpers import scene_dict

# a touching cluster colliding in free space (no gravity, walls far away); e = 1 and no
# tangential damping: the pair forces depend on positions and springs only
CLUSTER = scene_dict(
    name="cluster", domain={"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.04]}, walls={"box": True},
    materials={"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    contact={"restitution": 1.0, "friction": 0.4, "tangential_damping": False},
    time={"dt": 1e-5, "steps": 30},
    particles=[{"lattice": {"region": {"lo": [0.01, 0.01, 0.01], "hi": [0.03, 0.03, 0.03]},
                            "cells": [4, 4, 4], "diameter_fraction": 1.0, "speed": [0.2, 0.4],
                            "seed": 5, "material": "m"}}],
    output={"snapshots": {"every": 10, "fields": ["force", "torque", "contacts"],
                          "network": True, "vtk": True},
            "checkpoints": {"every": 30}, "rerun": {"every": 10, "recording": False}})


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("outputs")
    (tmp / "s.yaml").write_text(yaml.safe_dump(CLUSTER))
    res = CliRunner().invoke(cli, ["run", str(tmp / "s.yaml"), "--out", str(tmp / "o"),
                                   "--quiet"])
    assert res.exit_code == 0, res.output
    return tmp / "o"


def test_the_network_forces_sum_to_each_particles_contact_force(run):
    with h5py.File(run / "snapshots.h5") as f:
        g = f["snapshots/0000000030"]
        x, force, count = g["x"][()], g["force"][()], g["contacts"][()]
        pair, fn, ft = (g["network"][k][()] for k in ("pair", "normal_force",
                                                         "tangential_force"))
    assert pair.shape[0] > 50 and (pair[:, 0] < pair[:, 1]).all() and (fn > 0).all()
    # the force on the lower id: -fn n + ft, n from the lower to the higher id; its partner
    # takes the opposite (no wall is reached, so the contacts are the whole force)
    n = x[pair[:, 1]] - x[pair[:, 0]]
    n /= np.linalg.norm(n, axis=1)[:, None]
    on_lower = -fn[:, None] * n + ft
    total = np.zeros_like(force)
    np.add.at(total, pair[:, 0], on_lower)
    np.add.at(total, pair[:, 1], -on_lower)
    # the law evaluated again at the same state: equal to rounding (1e-9 of the largest)
    assert np.abs(total - force).max() <= 1e-9 * np.abs(force).max()
    assert (np.abs(ft).sum(axis=1) > 0).any(), "friction must act"
    # each particle's contact count is its number of network pairs
    assert np.array_equal(count, np.bincount(pair.ravel(), minlength=count.shape[0]))


def test_every_dataset_states_its_units(run):
    missing = []

    def check(name, obj):
        if isinstance(obj, h5py.Dataset) and "units" not in obj.attrs:
            missing.append(f"{obj.file.filename}:{name}")

    for path in (run / "snapshots.h5", run / "timings.h5",
                 run / "ckpt" / "step_0000000030.h5"):
        with h5py.File(path) as f:
            f.visititems(check)
    assert not missing, missing


def test_the_xdmf_shows_walls_and_the_network(run):
    root = ET.parse(run / "snapshots.xdmf").getroot()
    steps = root.findall("./Domain/Grid/Grid")
    assert [g.get("Name") for g in steps] == ["step 0", "step 10", "step 20", "step 30"]
    walls = steps[-1].find("./Grid[@Name='walls']/Topology")
    assert walls.get("TopologyType") == "Triangle" and walls.get("NumberOfElements") == "12"
    lines = steps[-1].find("./Grid[@Name='contacts']/Topology")
    assert lines.get("TopologyType") == "Polyline"
    names = {a.get("Name") for a in steps[-1].iter("Attribute")}
    assert {"force", "torque", "contacts", "normal_force", "tangential_force"} <= names
    with h5py.File(run / "snapshots.h5") as f:
        for item in root.iter("DataItem"):
            file, path = item.text.split(":")
            assert file == "snapshots.h5" and path in f, path


def test_vtk_files_read_back_with_vtk(run):
    vtk = pytest.importorskip("vtkmodules.vtkIOXML")
    from vtkmodules.util.numpy_support import vtk_to_numpy

    series = ET.parse(run / "snapshots.pvd").getroot()
    entries = [(float(d.get("timestep")), d.get("file")) for d in series.iter("DataSet")]
    assert [f for _, f in entries] == [f"vtk/step_{s:010d}.vtp" for s in (0, 10, 20, 30)]
    assert entries[-1][0] == pytest.approx(30 * 1e-5)
    reader = vtk.vtkXMLPolyDataReader()
    reader.SetFileName(str(run / entries[-1][1]))
    reader.Update()
    poly = reader.GetOutput()
    with h5py.File(run / "snapshots.h5") as f:
        g = f["snapshots/0000000030"]
        x, v, force, m = g["x"][()], g["v"][()], g["force"][()], g["network/pair"].shape[0]
    assert poly.GetNumberOfPoints() == x.shape[0] and poly.GetNumberOfLines() == m
    assert np.array_equal(vtk_to_numpy(poly.GetPoints().GetData()), x)
    data = poly.GetPointData()
    assert np.array_equal(vtk_to_numpy(data.GetArray("velocity")), v)
    assert np.array_equal(vtk_to_numpy(data.GetArray("force")), force)
    assert poly.GetCellData().GetArray("normal_force") is not None
