"""The command line: run, describe, and a clear error (status 2, nothing written) for every
class of bad input."""

import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from demflow.cli import cli
from helpers import particle, scene_dict

GOOD = scene_dict(
    domain={"lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1]},
    walls={"box": True}, gravity=[0, 0, -9.81],
    contact={"restitution": 0.5, "friction": 0.3},
    time={"dt": 1e-5, "steps": 30},
    output={"snapshots": {"every": 10}},
    particles=[{"list": [particle((0.05, 0.05, 0.02), 0.005),
                         particle((0.05, 0.05, 0.04), 0.005, (0, 0, -0.5))]}])


def write(tmp_path, d, name="scene.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(d) if isinstance(d, dict) else d)
    return path


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def test_run_writes_snapshots_and_xdmf(tmp_path):
    scene = write(tmp_path, GOOD)
    out = tmp_path / "out"
    res = invoke("run", scene, "--out", out, "--quiet")
    assert res.exit_code == 0, res.output
    assert "particle-steps/s" in res.output
    with h5py.File(out / "snapshots.h5") as f:
        names = sorted(f["snapshots"])
        assert [int(n) for n in names] == [0, 10, 20, 30]
        last = f["snapshots"][names[-1]]
        assert list(last["id"]) == [0, 1]
        assert last["x"].shape == (2, 3)
        assert f["totals/ke_trans"].shape == (4,)
        assert "domain" in f.attrs["scene"]
    root = ET.parse(out / "snapshots.xdmf").getroot()
    steps = root.findall("./Domain/Grid/Grid")
    assert [g.get("Name") for g in steps] == ["step 0", "step 10", "step 20", "step 30"]
    # each step: its particles and, the scene having a box, the walls
    assert all(g.find("./Grid[@Name='particles']") is not None and
               g.find("./Grid[@Name='walls']") is not None for g in steps)
    with h5py.File(out / "snapshots.h5") as f:
        for item in root.iter("DataItem"):
            file, path = item.text.split(":")
            assert file == "snapshots.h5" and path in f


def test_run_steps_flag_and_threads(tmp_path):
    scene = write(tmp_path, GOOD)
    res = invoke("run", scene, "--out", tmp_path / "o", "--steps", "5", "--threads", "1",
                 "--quiet")
    assert res.exit_code == 0, res.output
    assert "5 steps" in res.output
    res = invoke("run", scene, "--out", tmp_path / "o2", "--threads", "999")
    assert res.exit_code == 2 and "--threads" in res.output
    assert not (tmp_path / "o2").exists()


def test_the_progress_bar_counts_the_particles_of_each_step(tmp_path):
    """A run that starts empty and fills by insertion: the progress bar's particle-steps/s
    are the particles present at each step over the time (they read 0, from the empty
    start's count, before)."""
    import re

    pour = scene_dict(
        domain={"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.06]}, walls={"box": True},
        contact={"restitution": 0.5, "friction": 0.5}, gravity=[0.0, 0.0, -9.81],
        time={"dt": 2e-5, "steps": 200},
        particles=[{"insert": {"region": {"box": {"lo": [0.002, 0.002, 0.04],
                                                  "hi": [0.038, 0.038, 0.058]}},
                               "rate": 1.0e5, "interval": 0.001, "radius": 0.001,
                               "material": "m", "seed": 1}}])
    res = invoke("run", write(tmp_path, pour), "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    bar = [line for line in res.output.splitlines() if line.startswith("[") and "ETA" in line]
    rate = float(re.search(r"steps/s\s+(\S+) particle-steps/s", bar[-1]).group(1))
    done = float(re.search(r"\(([\d.e+]+) particle-steps/s", res.output).group(1))
    # the bar's rate leaves out the first step (it may compile): of the same order as the
    # run's own
    assert 0.2 * done < rate < 5.0 * done, (rate, done, bar[-1])


def test_describe_prints_pipeline_and_derived_numbers(tmp_path):
    res = invoke("describe", write(tmp_path, GOOD))
    assert res.exit_code == 0, res.output
    for text in ("contact_forces", "history_remap", "walls", "Rayleigh time", "total mass",
                 "contact time", "memory estimate", "particles"):
        assert text in res.output
    frictionless = scene_dict(**{k: v for k, v in GOOD.items() if k != "contact"})
    res = invoke("describe", write(tmp_path, frictionless, "f.yaml"))
    assert "- history_remap" in res.output and "no friction" in res.output
    assert "rotation: off" in res.output


def _with(**over):
    from helpers import merge
    return merge(GOOD, over)


BAD = {
    "unknown key": (_with(contact={"frction": 0.3}),
                    ["contact.frction", "unknown key 'frction'", "did you mean 'friction'"]),
    "wrong type": (_with(time={"dt": "fast", "steps": 3}), ["time.dt", "'fast'"]),
    "modulus <= 0": (_with(materials={"m": {"density": 2500.0, "youngs_modulus": 0.0,
                                            "poisson_ratio": 0.3}}),
                     ["materials.m.youngs_modulus", "greater than 0", "got 0.0"]),
    "poisson 0.5": (_with(materials={"m": {"density": 2500.0, "youngs_modulus": 1e7,
                                           "poisson_ratio": 0.5}}),
                    ["materials.m.poisson_ratio", "less than 0.5", "got 0.5"]),
    "restitution 0": (_with(contact={"restitution": 0.0}),
                      ["contact.restitution", "greater than 0", "got 0.0"]),
    "restitution > 1": (_with(contact={"restitution": 1.2}),
                        ["contact.restitution", "less than or equal to 1", "got 1.2"]),
    "friction < 0": (_with(contact={"friction": -0.1}),
                     ["contact.friction", "greater than or equal to 0", "got -0.1"]),
    "radius <= 0": (_with(particles=[{"list": [particle((0.05, 0.05, 0.05), 0.0)]}]),
                    ["particles[0].list[0].radius", "greater than 0", "got 0.0"]),
    "unknown material": (_with(particles=[{"list": [particle((0.05, 0.05, 0.05), 0.005,
                                                             material="mm")]}]),
                         ["particles[0].list[0].material", "unknown material 'mm'",
                          "did you mean 'm'"]),
    "overlaps a wall": (_with(particles=[{"list": [particle((0.05, 0.05, 0.004), 0.005)]}]),
                        ["particles[0].list[0]", "overlaps wall", "0.2 of its radius",
                         "expected at most 0.001"]),
    "overlaps a particle": (_with(particles=[{"list": [particle((0.05, 0.05, 0.05), 0.005),
                                                       particle((0.05, 0.05, 0.059), 0.005)]}]),
                            ["particles[0].list[0]", "overlaps particle id 1",
                             "0.2 of the smaller radius"]),
    "coincident particles": (_with(particles=[{"list": [particle((0.05, 0.05, 0.05), 0.005),
                                                        particle((0.05, 0.05, 0.05), 0.005)]}]),
                             ["particles[0].list[0]", "coincides with particle id 1"]),
    "outside the domain": (_with(walls={"box": False},
                                 particles=[{"list": [particle((0.05, 0.05, 0.2), 0.005)]}]),
                           ["particles[0].list[0]", "lies outside the domain", "0.2"]),
    "dt and fraction": (_with(time={"dt": 1e-5, "rayleigh_fraction": 0.1, "steps": 3}),
                        ["time", "exactly one of 'dt'"]),
    "lattice speed": (_with(particles=[{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.1] * 3},
                                                    "cells": [2, 2, 2], "speed": [1.0, 0.5],
                                                    "material": "m"}}]),
                      ["particles[0].lattice.speed", "a <= b"]),
    "missing particle file": (_with(particles=[{"file": {"path": "nope.csv", "material": "m"}}]),
                              ["particles[0]", "nope.csv", "not found"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_rejected_with_its_key_path(tmp_path, case):
    d, expected = BAD[case]
    scene = write(tmp_path, d)
    out = tmp_path / "out"
    res = invoke("run", scene, "--out", out)
    assert res.exit_code == 2, res.output
    assert str(scene) in res.output
    for text in expected:
        assert text in res.output, f"{text!r} not in {res.output!r}"
    assert not out.exists(), "nothing may be written"


def test_resume_of_a_run_folder_names_its_latest_checkpoint(tmp_path):
    """`demflow resume out/run` (the folder, not a file in it): status 2, and the message
    names the folder's latest checkpoint to resume from; a folder without checkpoints is
    named as a folder."""
    from test_reliability import BED

    res = invoke("run", write(tmp_path, BED), "--out", tmp_path / "o", "--quiet",
                 "--steps", "20")
    assert res.exit_code == 0, res.output
    latest = sorted((tmp_path / "o" / "ckpt").glob("step_*.h5"))[-1]
    res = invoke("resume", tmp_path / "o", "--quiet")
    assert res.exit_code == 2, res.output
    assert "is a folder, not a checkpoint file" in res.output and str(latest) in res.output
    res = invoke("resume", tmp_path / "o" / "ckpt" / "..", "--quiet")
    assert res.exit_code == 2 and "is a folder" in res.output
    empty = tmp_path / "empty"
    empty.mkdir()
    res = invoke("resume", empty)
    assert res.exit_code == 2 and "give a checkpoint file" in res.output, res.output


def test_missing_scene_and_bad_yaml(tmp_path):
    res = invoke("run", tmp_path / "none.yaml")
    assert res.exit_code == 2 and "none.yaml: scene file not found" in res.output
    res = invoke("describe", write(tmp_path, "domain: [1, 2\n", "broken.yaml"))
    assert res.exit_code == 2 and "broken.yaml" in res.output and "not valid YAML" in res.output


def test_error_names_the_line(tmp_path):
    text = yaml.safe_dump(_with(contact={"frction": 0.3}), sort_keys=False)
    scene = write(tmp_path, text)
    line = next(i for i, l in enumerate(text.splitlines(), 1) if "frction" in l)
    res = invoke("describe", scene)
    assert f"{scene}:{line}:" in res.output


def test_particle_files_hdf5_and_csv(tmp_path):
    x = np.array([[0.03, 0.05, 0.05], [0.07, 0.05, 0.05]])
    r = np.array([0.005, 0.006])
    with h5py.File(tmp_path / "p.h5", "w") as f:
        f["particles/x"] = x
        f["particles/radius"] = r
        f["particles/v"] = np.array([[0.1, 0, 0], [-0.1, 0, 0]])
    np.savetxt(tmp_path / "p.csv", np.column_stack([x, r]), delimiter=",",
               header="x,y,z,radius", comments="")
    for name in ("p.h5", "p.csv"):
        d = _with(particles=[{"file": {"path": name, "material": "m"}}])
        res = invoke("run", write(tmp_path, d, f"{name}.yaml"), "--out", tmp_path / f"o-{name}",
                     "--quiet", "--steps", "2")
        assert res.exit_code == 0, res.output
        with h5py.File(tmp_path / f"o-{name}" / "snapshots.h5") as f:
            last = f["snapshots"][sorted(f["snapshots"])[-1]]
            assert np.allclose(last["radius"][:], r)
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,radius\n0.1,0.1,0.01\n")
    d = _with(particles=[{"file": {"path": "bad.csv", "material": "m"}}])
    res = invoke("run", write(tmp_path, d, "bad.yaml"), "--out", tmp_path / "b")
    assert res.exit_code == 2 and "lacks column(s) z" in res.output
