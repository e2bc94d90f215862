"""Failures a careless user, a full disk or a hostile file cause: each class ends with a
clear message and its status (2 invalid input, 3 physics, 4 output cannot be written), never
a traceback, and what was written before stays valid.

The classes follow the reliability audit: the run folder's ownership, YAML bombs, unstable
time steps, untrusted checkpoints, oversized scenes, I/O failures, accepted nonsense, paths,
resuming at a snapshot step, long runs. The MPI classes are in tests/mpi/test_failures.py.
"""

import errno
import json
import os
import resource
import shutil
import signal
import stat
import subprocess
import sys
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from demflow.cli import cli
from helpers import particle, reseal_attributes, scene_dict

# a small settling bed with contacts, walls, friction: checkpoints and snapshots every 10
BED = scene_dict(
    name="bed",
    domain={"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.04]}, walls={"box": True},
    gravity=[0, 0, -9.81],
    materials={"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    contact={"restitution": 0.5, "friction": 0.4},
    time={"dt": 2e-5, "steps": 40},
    particles=[{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.02]},
                            "cells": [6, 6, 3], "diameter_fraction": 1.0,
                            "speed": [0.2, 0.5], "seed": 3, "material": "m"}}],
    output={"snapshots": {"every": 10}, "checkpoints": {"every": 10, "keep": 2}})


def write(path, d):
    path.write_text(yaml.safe_dump(d, sort_keys=False) if isinstance(d, dict) else d)
    return path


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def no_traceback(res):
    """The outcome is a status, not an exception escaping the command."""
    assert res.exception is None or isinstance(res.exception, SystemExit), (
        f"traceback: {res.exception!r}\n{res.output}")


def snapshots_of(out):
    with h5py.File(out / "snapshots.h5") as f:
        return {name: ({k: f["snapshots"][name][k][()] for k in f["snapshots"][name]},
                       dict(f["snapshots"][name].attrs)) for name in f["snapshots"]}


# -- 1. a run owns its folder -------------------------------------------------------------------

def test_a_second_run_into_a_used_folder_is_refused_and_loses_nothing(tmp_path):
    scene = write(tmp_path / "s.yaml", BED)
    out = tmp_path / "out"
    assert invoke("run", scene, "--out", out, "--quiet").exit_code == 0
    before = {p.name: p.read_bytes() for p in (out / "ckpt").iterdir()}
    assert sorted(before) == ["step_0000000030.h5", "step_0000000040.h5"]
    res = invoke("run", scene, "--out", out, "--quiet", "--steps", "20")
    assert res.exit_code == 2, res.output
    assert "holds the output of another run" in res.output and "--overwrite" in res.output
    assert {p.name: p.read_bytes() for p in (out / "ckpt").iterdir()} == before


def test_overwrite_replaces_only_what_a_run_writes_and_keeps_the_new_checkpoints(tmp_path):
    scene = write(tmp_path / "s.yaml", BED)
    out = tmp_path / "out"
    assert invoke("run", scene, "--out", out, "--quiet").exit_code == 0
    (out / "notes.txt").write_text("mine")
    (out / "ckpt" / "README").write_text("mine too")
    old_id = json.loads((out / "run.json").read_text())["run_id"]
    res = invoke("run", scene, "--out", out, "--quiet", "--steps", "20", "--overwrite")
    assert res.exit_code == 0, res.output
    run_id = json.loads((out / "run.json").read_text())["run_id"]
    assert run_id != old_id
    # the earlier run's step 30 and 40 checkpoints are gone; this run's 10 and 20 kept
    names = sorted(p.name for p in (out / "ckpt").glob("step_*.h5"))
    assert names == ["step_0000000010.h5", "step_0000000020.h5"]
    for p in (out / "ckpt").glob("step_*.h5"):
        with h5py.File(p) as f:
            assert f.attrs["run_id"] == run_id
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "ckpt" / "README").read_text() == "mine too"
    assert sorted(snapshots_of(out)) == ["0000000000", "0000000010", "0000000020"]


def test_pruning_never_deletes_another_runs_checkpoint(tmp_path):
    scene = write(tmp_path / "s.yaml", BED)
    a, b = tmp_path / "a", tmp_path / "b"
    assert invoke("run", scene, "--out", a, "--quiet", "--steps", "20").exit_code == 0
    assert invoke("run", scene, "--out", b, "--quiet").exit_code == 0
    # a checkpoint of run b, with a higher step than any of a's, put into a's folder
    foreign = a / "ckpt" / "step_0000000999.h5"
    shutil.copy(b / "ckpt" / "step_0000000040.h5", foreign)
    res = invoke("resume", a / "ckpt" / "step_0000000020.h5", "--quiet", "--steps", "20")
    assert res.exit_code == 0, res.output
    assert foreign.exists()
    names = sorted(p.name for p in (a / "ckpt").glob("step_*.h5"))
    assert names == ["step_0000000030.h5", "step_0000000040.h5", "step_0000000999.h5"]


def test_a_folder_in_use_by_a_running_run_is_refused(tmp_path):
    scene = write(tmp_path / "s.yaml", dict(BED, time={"dt": 2e-5, "steps": 10**7}))
    out = tmp_path / "busy"
    cmd = [sys.executable, "-m", "demflow", "run", str(scene), "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for _ in range(600):
            if (out / "snapshots.h5").exists():
                break
            proc.poll()
            assert proc.returncode is None, proc.stderr.read().decode()
            import time
            time.sleep(0.1)
        res = invoke("run", scene, "--out", out, "--quiet", "--overwrite")
        assert res.exit_code == 4, res.output
        assert "in use by another run" in res.output and f"pid {proc.pid}" in res.output
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)


# -- 3. YAML bombs -------------------------------------------------------------------------------

def _bomb(levels=9):
    lines = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    for i in range(1, levels + 1):
        prev, cur = chr(96 + i), chr(97 + i)
        lines.append(f"{cur}: &{cur} [" + ", ".join([f"*{prev}"] * 9) + "]")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("text,message", [
    (_bomb(), "expands to more than"),
    ("name: x\nlist: " + "[" * 20000 + "]" * 20000 + "\n", "nested more than 64 levels"),
])
def test_alias_bombs_and_deep_nesting_are_refused(tmp_path, text, message):
    scene = write(tmp_path / "bomb.yaml", text)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    res = invoke("run", scene, "--out", tmp_path / "o")
    assert res.exit_code == 2 and message in res.output, res.output
    # the peak of this process did not grow by the expanded document (10^9 nodes: GBs)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200_000   # KiB
    assert not (tmp_path / "o").exists()


def test_a_bomb_in_a_checkpoints_scene_is_refused(tmp_path):
    scene = write(tmp_path / "s.yaml", BED)
    assert invoke("run", scene, "--out", tmp_path / "r", "--quiet").exit_code == 0
    bad = tmp_path / "bad.h5"
    shutil.copy(tmp_path / "r" / "ckpt" / "step_0000000040.h5", bad)
    with h5py.File(bad, "a") as f:
        f.attrs["scene"] = _bomb() + f.attrs["scene"]
        reseal_attributes(f)
    res = invoke("resume", bad, "--out", tmp_path / "o")
    assert res.exit_code == 2 and "expands to more than" in res.output, res.output
    assert not (tmp_path / "o").exists()


# -- 4. unstable time steps ----------------------------------------------------------------------

def test_an_unstable_step_between_guard_checks_is_a_guard_error(tmp_path):
    d = dict(BED, time={"rayleigh_fraction": 1.0, "steps": 3000},
             guards={"every": 100000}, output={"snapshots": {"every": 100000}})
    d["contact"] = {"restitution": 0.9, "friction": 0.4}
    scene = write(tmp_path / "s.yaml", d)
    res = invoke("run", scene, "--out", tmp_path / "o", "--quiet")
    no_traceback(res)
    assert res.exit_code == 3, res.output
    assert "left the domain" in res.output or "non-finite" in res.output
    assert "of the Rayleigh time" in res.output
    assert "at step" in res.output and "particle id" in res.output
    assert list((tmp_path / "o" / "ckpt").glob("failure_step_*.h5"))


def test_run_warns_when_dt_is_too_large(tmp_path):
    # T_R = 4.04e-4 s for these spheres: dt = 1.5 T_R
    d = dict(BED, time={"dt": 6.06e-4, "steps": 1})
    res = invoke("run", write(tmp_path / "s.yaml", d), "--out", tmp_path / "o", "--quiet")
    assert "warning: dt" in res.output and "1.50 of the Rayleigh time" in res.output
    assert "(above 1: unstable)" in res.output


# -- 5. resume trusts nothing --------------------------------------------------------------------

def _edit(name):
    def set_attr(key, value):
        return lambda f: f.attrs.__setitem__(key, value)

    def replace(path, data):
        def go(f):
            del f[path]
            f[path] = data
        return go

    def scale(path, factor, row=0):
        def go(f):
            a = f[path][()]
            a[row] = a[row] * factor
            f[path][...] = a
            f[path].attrs["checksum"] = _checksum(a)
        return go

    def put(path, value, row=0):
        def go(f):
            a = f[path][()]
            a[row] = value
            f[path][...] = a
            f[path].attrs["checksum"] = _checksum(a)
        return go

    def external(f):
        x = f["particles/x"][()]
        other = f.filename + ".x.h5"
        with h5py.File(other, "w") as g:
            g["x"] = x
        del f["particles/x"]
        f["particles/x"] = h5py.ExternalLink(other, "x")

    def flip(f):
        a = f["particles/x"][()]
        a.view(np.uint64)[1, 2] ^= np.uint64(1 << 40)
        f["particles/x"][...] = a

    return {
        "x shape": replace("particles/x", np.zeros((1, 2))),
        "x dtype": lambda f: replace("particles/x", f["particles/x"][()].astype(np.int64))(f),
        "radius 2-D": lambda f: replace("particles/radius", f["particles/radius"][()][:, None])(f),
        "radius zero": scale("particles/radius", 0.0),
        "velocity inf": scale("particles/v", np.inf),
        "position outside": scale("particles/x", 1e3),
        "material out of range": put("particles/material", 7),
        "partner missing": put("contacts/partner", 10**6),
        "contacts mismatched": lambda f: replace("contacts/partner", f["contacts/partner"][()][:-1])(f),
        "spring shape": lambda f: replace("contacts/spring", f["contacts/spring"][()][:, :2])(f),
        "negative step": set_attr("step", -10),
        "fractional step": set_attr("step", 10.5),
        "nan time": set_attr("time", np.nan),
        "zero dt": set_attr("dt", 0.0),
        "weights": set_attr("weights", np.array([-1.0])),
        "zero weights": set_attr("weights", np.array([0.0])),
        "scene changed": lambda f: f.attrs.__setitem__(
            "scene", f.attrs["scene"].replace("friction: 0.4", "friction: 0.5")),
        "external link": external,
        "flipped bit": flip,
        "missing group": lambda f: f.__delitem__("contacts"),
        "string radius": lambda f: replace("particles/radius", np.array(["a"] * f["particles/radius"].shape[0], dtype="S1"))(f),
    }[name]


def _checksum(a):
    from demflow.io.checksum import slab_checksum
    return np.uint64(slab_checksum(a))


RESUME_CASES = {"x shape": "particles/x", "x dtype": "particles/x",
                "radius 2-D": "particles/radius", "radius zero": "particles/radius",
                "velocity inf": "particles/v", "position outside": "particles/x",
                "material out of range": "particles/material",
                "partner missing": "contacts/partner", "contacts mismatched": "contacts/partner",
                "spring shape": "contacts/spring", "negative step": "'step'",
                "fractional step": "'step'", "nan time": "'time'", "zero dt": "'dt'",
                "weights": "'weights'", "zero weights": "'weights'", "external link": "particles/x",
                "scene changed": "attributes_checksum",
                "flipped bit": "checksum", "missing group": "'contacts'",
                "string radius": "particles/radius"}


@pytest.fixture(scope="module")
def bed_checkpoint(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bed")
    scene = write(tmp / "s.yaml", BED)
    res = invoke("run", scene, "--out", tmp / "r", "--quiet")
    assert res.exit_code == 0, res.output
    ck = tmp / "r" / "ckpt" / "step_0000000040.h5"
    with h5py.File(ck) as f:
        assert f["contacts/owner"].shape[0] > 0, "the bed must have contacts"
    return ck


@pytest.mark.parametrize("case", sorted(RESUME_CASES))
def test_resume_refuses_a_damaged_checkpoint_naming_the_dataset(bed_checkpoint, tmp_path, case):
    bad = tmp_path / "bad.h5"
    shutil.copy(bed_checkpoint, bad)
    with h5py.File(bad, "a") as f:
        _edit(case)(f)
    res = invoke("resume", bad, "--out", tmp_path / "o", "--quiet")
    no_traceback(res)
    assert res.exit_code == 2, res.output
    assert str(bad) in res.output and RESUME_CASES[case] in res.output, res.output
    assert not (tmp_path / "o").exists(), "nothing may be written"


def test_the_untouched_checkpoint_resumes(bed_checkpoint, tmp_path):
    good = tmp_path / "good.h5"
    shutil.copy(bed_checkpoint, good)
    res = invoke("resume", good, "--out", tmp_path / "o", "--quiet", "--steps", "5")
    assert res.exit_code == 0, res.output


def test_resume_by_default_writes_only_into_the_checkpoints_own_run(bed_checkpoint, tmp_path):
    lone = tmp_path / "lone.h5"          # a top-level copy: its grandparent is not its run
    shutil.copy(bed_checkpoint, lone)
    res = invoke("resume", lone, "--quiet")
    assert res.exit_code == 2 and "--out" in res.output, res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lone.h5"]


# -- 6. oversized scenes ---------------------------------------------------------------------------

@pytest.mark.parametrize("cells", [[100000, 100000, 1000], [2**21, 2**21, 2**21]])
def test_a_scene_that_cannot_fit_in_memory_is_refused_before_allocating(tmp_path, cells):
    d = dict(BED)
    d["particles"] = [{"lattice": dict(BED["particles"][0]["lattice"], cells=cells)}]
    res = invoke("run", write(tmp_path / "s.yaml", d), "--out", tmp_path / "o")
    no_traceback(res)
    assert res.exit_code == 2, res.output
    assert "GiB" in res.output and "more than this machine's" in res.output
    assert not (tmp_path / "o").exists()


# -- 7. I/O failures -----------------------------------------------------------------------------

def test_output_folder_that_is_a_file_or_lies_under_one(tmp_path):
    scene = write(tmp_path / "s.yaml", BED)
    (tmp_path / "f").write_text("a file")
    for out, what in ((tmp_path / "f", "is a file"), (tmp_path / "f" / "sub", "lies under")):
        res = invoke("run", scene, "--out", out, "--quiet")
        no_traceback(res)
        assert res.exit_code == 4 and what in res.output, res.output
    assert (tmp_path / "f").read_text() == "a file"


def test_an_output_folder_that_cannot_be_created(tmp_path, monkeypatch):
    # root may write anywhere, so the refusal of the file system is made to happen
    from pathlib import Path

    real = Path.mkdir

    def refuse(self, *a, **k):
        if self.name == "ro":
            raise PermissionError(errno.EROFS, "Read-only file system", str(self))
        return real(self, *a, **k)

    monkeypatch.setattr(Path, "mkdir", refuse)
    res = invoke("run", write(tmp_path / "s.yaml", BED), "--out", tmp_path / "ro", "--quiet")
    no_traceback(res)
    assert res.exit_code == 4 and "read-only" in res.output, res.output


def _run(scene, out):
    cmd = [sys.executable, "-m", "demflow", "run", str(scene), "--out", str(out), "--quiet"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


LARGER_BED = dict(BED, time={"dt": 2e-5, "steps": 400},
                  particles=[{"lattice": dict(BED["particles"][0]["lattice"], cells=[12, 12, 6])}])


def test_a_full_disk_during_a_checkpoint_keeps_the_last_one(tmp_path, small_disk):
    # checkpoints of ~250 kB every 10 steps, none pruned: the 1 MiB disk fills in a checkpoint
    d = dict(LARGER_BED, output={"checkpoints": {"every": 10, "keep": 50}})
    res = _run(write(tmp_path / "s.yaml", d), small_disk / "o")
    assert res.returncode == 4, res.stderr[-3000:]
    assert "Traceback" not in res.stderr and "cannot write the checkpoint" in res.stderr
    assert "the disk is full" in res.stderr
    from demflow.io.checkpoint import read_checkpoint

    files = sorted((small_disk / "o" / "ckpt").iterdir())
    assert files and all(not p.name.startswith(".") for p in files), "a temporary file is left"
    assert read_checkpoint(files[-1]).step > 0


def test_a_full_disk_during_a_snapshot_leaves_a_readable_file(tmp_path, small_disk):
    d = dict(LARGER_BED, output={"snapshots": {"every": 5}})
    res = _run(write(tmp_path / "s.yaml", d), small_disk / "o")
    assert res.returncode == 4, res.stderr[-3000:]
    assert "Traceback" not in res.stderr and "snapshots" in res.stderr
    assert "the disk is full" in res.stderr
    with h5py.File(small_disk / "o" / "snapshots.h5") as f:
        names = sorted(f["snapshots"])
        assert len(names) >= 2
        assert f["snapshots"][names[0]]["x"].shape[1] == 3


def test_temporary_files_of_a_killed_write_are_cleaned_at_the_next_run(bed_checkpoint, tmp_path):
    run = tmp_path / "r"
    shutil.copytree(bed_checkpoint.parent.parent, run)
    junk = run / "ckpt" / ".step_0000000050.h5.tmp-4242"
    junk.write_bytes(b"half a checkpoint")
    res = invoke("resume", run / "ckpt" / "step_0000000040.h5", "--quiet", "--steps", "5")
    assert res.exit_code == 0, res.output
    assert not junk.exists() and "temporary file" in res.output


# -- 9. accepted nonsense ------------------------------------------------------------------------

def _scene_text(**over):
    return yaml.safe_dump(dict(BED, **over), sort_keys=False)


NONSENSE = {
    "inf steps per contact": (_scene_text(time={"dt": "auto", "steps": 10,
                                                "auto": {"steps_per_contact": float("inf")}}),
                              "time.auto.steps_per_contact"),
    "duplicate key": (_scene_text() + "name: again\n", "given twice"),
    "steps as text": (_scene_text(time={"dt": 2e-5, "steps": "100"}), "time.steps"),
    "steps as boolean": (_scene_text(time={"dt": 2e-5, "steps": True}), "time.steps"),
    "empty output dir": (_scene_text(output={"dir": ""}), "output.dir"),
    "name escapes out/": (_scene_text(name="../../x"), "name"),
}


@pytest.mark.parametrize("case", sorted(NONSENSE))
def test_nonsense_in_a_scene_is_refused(tmp_path, case):
    text, where = NONSENSE[case]
    res = invoke("run", write(tmp_path / "s.yaml", text), "--out", tmp_path / "o")
    no_traceback(res)
    assert res.exit_code == 2 and where in res.output, res.output
    assert not (tmp_path / "o").exists()


def test_a_scene_that_is_not_utf8_is_refused(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_bytes(_scene_text().encode() + b"# caf\xe9\n")
    res = invoke("run", path, "--out", tmp_path / "o")
    no_traceback(res)
    assert res.exit_code == 2 and "not UTF-8" in res.output, res.output


def _h5_particles(path, **datasets):
    with h5py.File(path, "w") as f:
        for k, v in datasets.items():
            f[k] = v
    return path


PARTICLE_FILES = {
    "missing group": (lambda p: _h5_particles(p / "p.h5", x=np.zeros((1, 3)) + 0.01,
                                              radius=[0.001]), {"group": "nope"}, "no group 'nope'"),
    "2-D radius": (lambda p: _h5_particles(p / "p.h5", x=np.zeros((2, 3)) + 0.01,
                                           radius=np.full((2, 1), 0.001)), {}, "'radius' has shape"),
    "scalar radius": (lambda p: _h5_particles(p / "p.h5", x=np.zeros((1, 3)) + 0.01,
                                              radius=0.001), {}, "'radius' has shape"),
    "string radius": (lambda p: _h5_particles(p / "p.h5", x=np.zeros((1, 3)) + 0.01,
                                              radius=np.array([b"a"])), {}, "has type"),
    "compound x": (lambda p: _h5_particles(p / "p.h5", x=np.zeros(1, dtype=[("a", "f8"), ("b", "f8")]),
                                           radius=[0.001]), {}, "has type"),
    "empty csv": (lambda p: (p / "p.csv").write_text("") and p / "p.csv" or p / "p.csv", {},
                  "is empty"),
    "duplicated csv column": (lambda p: (p / "p.csv").write_text(
        "x,y,z,radius,x\n0.01,0.01,0.01,0.001,0.02\n") and p / "p.csv", {}, "more than once"),
    "csv without rows": (lambda p: (p / "p.csv").write_text("x,y,z,radius\n") and p / "p.csv",
                         {}, "no particle rows"),
}


@pytest.mark.parametrize("case", sorted(PARTICLE_FILES))
def test_bad_particle_files_are_refused(tmp_path, case):
    make, extra, message = PARTICLE_FILES[case]
    path = make(tmp_path)
    d = dict(BED, particles=[{"file": dict({"path": path.name, "material": "m"}, **extra)}])
    res = invoke("run", write(tmp_path / "s.yaml", d), "--out", tmp_path / "o")
    no_traceback(res)
    assert res.exit_code == 2 and message in res.output, res.output
    assert not (tmp_path / "o").exists()


# -- 10. paths -----------------------------------------------------------------------------------

def test_a_planted_symlink_is_not_followed(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    target = tmp_path / "precious.txt"
    target.write_text("do not overwrite")
    (out / "snapshots.h5").symlink_to(target)
    res = invoke("run", write(tmp_path / "s.yaml", BED), "--out", out, "--quiet", "--overwrite")
    no_traceback(res)
    assert res.exit_code == 4 and "symbolic link" in res.output, res.output
    assert target.read_text() == "do not overwrite"


def test_the_kernel_cache_is_private():
    from demflow.kernels.dispatch import CACHE_DIR

    mode = stat.S_IMODE(os.stat(CACHE_DIR).st_mode)
    assert mode & 0o077 == 0, oct(mode)


# -- 11. resume at a snapshot step ---------------------------------------------------------------

def test_snapshots_after_a_resume_equal_the_uninterrupted_runs(tmp_path):
    scene = write(tmp_path / "s.yaml", BED)
    assert invoke("run", scene, "--out", tmp_path / "full", "--quiet").exit_code == 0
    assert invoke("run", scene, "--out", tmp_path / "half", "--quiet", "--steps", "20").exit_code == 0
    res = invoke("resume", tmp_path / "half" / "ckpt" / "step_0000000020.h5", "--quiet")
    assert res.exit_code == 0, res.output
    full, half = snapshots_of(tmp_path / "full"), snapshots_of(tmp_path / "half")
    assert sorted(full) == sorted(half)
    contacts = [full[name][1]["contacts"] for name in sorted(full)]
    assert max(contacts) > 0, "the bed must have contacts"
    for name in sorted(full):
        (fa, fattrs), (ha, hattrs) = full[name], half[name]
        for k in fa:
            assert fa[k].tobytes() == ha[k].tobytes(), (name, k)
        assert fattrs == hattrs, name
    with h5py.File(tmp_path / "full" / "snapshots.h5") as f, \
            h5py.File(tmp_path / "half" / "snapshots.h5") as g:
        for k in f["totals"]:
            assert f["totals"][k][()].tobytes() == g["totals"][k][()].tobytes(), k


# -- 12. long runs -------------------------------------------------------------------------------

def test_each_snapshot_adds_one_grid_to_the_xdmf(tmp_path, monkeypatch):
    from demflow.io.snapshots import SnapshotWriter

    calls = []
    real = SnapshotWriter._grid
    monkeypatch.setattr(SnapshotWriter, "_grid",
                        lambda self, *a: calls.append(a[0]) or real(self, *a))
    w = SnapshotWriter(tmp_path / "snapshots.h5", "scene")
    x = np.zeros((3, 3))
    for step in range(60):
        w.write(step, step * 1e-3, np.arange(3), x, x, x, np.ones(3),
                {k: 0 for k in ("ke_trans", "ke_rot", "pe_grav", "pe_elastic", "contacts",
                                "wall_contacts")})
    w.close()
    assert len(calls) == 60, "the XDMF of N snapshots must not be formatted N times over"
    root = ET.parse(tmp_path / "snapshots.xdmf").getroot()
    times = [float(t.get("Value")) for t in root.iter("Time")]
    assert times == [step * 1e-3 for step in range(60)]
    # resumed (the file is continued): the first write formats the whole file once
    calls.clear()
    w = SnapshotWriter(tmp_path / "snapshots.h5", "scene", from_step=30)
    w.write(30, 0.03, np.arange(3), x, x, x, np.ones(3),
            {k: 0 for k in ("ke_trans", "ke_rot", "pe_grav", "pe_elastic", "contacts",
                            "wall_contacts")})
    w.close()
    assert len(calls) == 31
    root = ET.parse(tmp_path / "snapshots.xdmf").getroot()
    assert len(root.findall(".//Grid[@GridType='Uniform']")) == 31


def test_a_run_with_dt_auto_resumes_with_its_own_dt(tmp_path):
    """dt: auto depends on the initial speeds; a checkpoint's particles move differently, so
    the resumed run must keep the dt its run chose (it refused: 'the scene gives dt = ...')."""
    d = dict(BED, time={"dt": "auto", "steps": 40})
    scene = write(tmp_path / "s.yaml", d)
    assert invoke("run", scene, "--out", tmp_path / "full", "--quiet").exit_code == 0
    assert invoke("run", scene, "--out", tmp_path / "half", "--quiet", "--steps", "20").exit_code == 0
    res = invoke("resume", tmp_path / "half" / "ckpt" / "step_0000000020.h5", "--quiet")
    assert res.exit_code == 0, res.output
    full, half = snapshots_of(tmp_path / "full"), snapshots_of(tmp_path / "half")
    last = sorted(full)[-1]
    assert full[last][0]["x"].tobytes() == half[last][0]["x"].tobytes()
