"""Every class of bad checkpoint gets a clear error naming the file (status 2), and resuming
from a bad file overwrites nothing."""

import shutil

import h5py
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from demflow.cli import cli
from helpers import particle, reseal_attributes, scene_dict

SCENE = scene_dict(domain={"lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1]}, walls={"box": True},
                   gravity=[0, 0, -9.81], contact={"friction": 0.3},
                   time={"dt": 1e-5, "steps": 20},
                   output={"checkpoints": {"every": 10, "keep": 3}},
                   particles=[{"list": [particle((0.05, 0.05, 0.02), 0.005),
                                        particle((0.05, 0.05, 0.031), 0.005)]}])


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(SCENE))
    res = CliRunner().invoke(cli, ["run", str(path), "--out", str(tmp_path / "run"), "--quiet"])
    assert res.exit_code == 0, res.output
    ckpt = tmp_path / "run" / "ckpt" / "step_0000000010.h5"
    assert ckpt.exists() and (tmp_path / "run" / "ckpt" / "step_0000000020.h5").exists()
    return ckpt


def resume(path, out):
    return CliRunner().invoke(cli, ["resume", str(path), "--out", str(out), "--quiet"])


def damaged(good, tmp_path, how):
    bad = tmp_path / f"bad-{how}.h5"
    shutil.copy(good, bad)
    if how == "truncated":
        data = bad.read_bytes()
        bad.write_bytes(data[: len(data) // 2])
    elif how == "corrupted":
        with h5py.File(bad, "a") as f:
            ids = f["particles/id"][:]
            f["particles/id"][...] = ids[::-1].copy() * 0 + np.arange(len(ids)) + 1
    elif how == "schema":
        with h5py.File(bad, "a") as f:
            f.attrs["schema_version"] = 99
    elif how == "newer":
        with h5py.File(bad, "a") as f:
            f.attrs["demflow_version"] = "99.0.0"
    elif how == "scene":
        with h5py.File(bad, "a") as f:
            f.attrs["scene"] = f.attrs["scene"].replace("friction: 0.3", "friction: -1.0")
            reseal_attributes(f)
    elif how == "garbage":
        bad.write_bytes(b"not an hdf5 file at all" * 100)
    return bad


CASES = {
    "truncated": "not a readable HDF5 checkpoint (truncated or corrupted?)",
    "garbage": "not a readable HDF5 checkpoint",
    "corrupted": "does not match its checksum",
    "schema": "checkpoint schema version 99",
    "newer": "written by demflow 99.0.0, newer than this demflow",
    "scene": "contact.friction",
}


@pytest.mark.parametrize("how", sorted(CASES))
def test_bad_checkpoint_is_rejected(good, tmp_path, how):
    bad = damaged(good, tmp_path, how)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    res = resume(bad, out)
    assert res.exit_code == 2, res.output
    assert str(bad) in res.output and CASES[how] in res.output
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"], "nothing may be written"


def test_missing_checkpoint(tmp_path):
    res = resume(tmp_path / "nope.h5", tmp_path / "o")
    assert res.exit_code == 2 and "nope.h5: checkpoint file not found" in res.output
    assert not (tmp_path / "o").exists()


def test_checkpoint_holds_the_whole_state(good):
    with h5py.File(good) as f:
        assert f.attrs["step"] == 10 and f.attrs["schema_version"] == 2
        assert "friction: 0.3" in f.attrs["scene"]
        for k in ("id", "x", "v", "omega", "force", "torque", "radius", "material",
                  "wall_spring", "wall_touch"):
            assert f["particles"][k].shape[0] == 2
        assert f["contacts/spring"].shape[1] == 3
        assert np.any(f["particles/force"][:] != 0)


def test_keep_the_last_k(tmp_path):
    d = dict(SCENE, time={"dt": 1e-5, "steps": 50},
             output={"checkpoints": {"every": 10, "keep": 2}})
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(d))
    res = CliRunner().invoke(cli, ["run", str(path), "--out", str(tmp_path / "r"), "--quiet"])
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in (tmp_path / "r" / "ckpt").iterdir())
    assert names == ["step_0000000040.h5", "step_0000000050.h5"]
