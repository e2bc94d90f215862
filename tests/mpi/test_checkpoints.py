"""Checkpoints and resume under real mpiexec: N steps in one go against N/2, checkpoint,
resume for N/2 -- bit-identical final states for 1->1, 2->2, 2->3 and 4->1 ranks; a job
killed in the middle of a checkpoint write leaves the previous checkpoint intact."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from demflow.io.checkpoint import read_checkpoint
from mpirun import env, last_snapshot, launcher, mpiexec, write_scene

SCENE = {
    "name": "ck",
    "domain": {"lo": [0, 0, 0], "hi": [0.08, 0.08, 0.08]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.4, "friction": 0.5, "rolling_friction": 0.05},
    "walls": {"box": True},
    "time": {"dt": 2e-5, "steps": 400},
    "neighbour": {"skin": 0.0004},
    "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.08, 0.08, 0.05]},
                               "cells": [16, 16, 10], "diameter_fraction": 0.95,
                               "speed": [0.3, 0.8], "seed": 4, "material": "m"}}],
    "output": {"snapshots": {"every": 400}, "checkpoints": {"every": 100, "keep": 4}},
    "parallel": {"repartition": {"period": 60}},
}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ck")
    scene = write_scene(tmp / "s.yaml", SCENE)
    res = mpiexec(1, "run", scene, "--out", tmp / "full", "--quiet")
    assert res.returncode == 0, res.stderr[-2000:]
    return tmp, scene, last_snapshot(tmp / "full")[0]


@pytest.mark.parametrize("before,after", [(1, 1), (2, 2), (2, 3), (4, 1)])
def test_resume_is_bit_identical(reference, before, after):
    tmp, scene, ref = reference
    half = tmp / f"half{before}{after}"
    res = mpiexec(before, "run", scene, "--out", half, "--steps", 200, "--quiet")
    assert res.returncode == 0, res.stderr[-2000:]
    ckpt = half / "ckpt" / "step_0000000200.h5"
    assert read_checkpoint(ckpt).n_ranks == before
    res = mpiexec(after, "resume", ckpt, "--quiet")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "resuming" in res.stderr and "done: 200 steps" in res.stderr
    got = last_snapshot(half)[0]
    for k in ("id", "x", "v", "omega"):
        assert ref[k].tobytes() == got[k].tobytes(), f"{k} differs after {before}->{after}"


def _kill_ranks(out):
    """Some launchers (Open MPI) start ranks outside mpiexec's process group: kill every
    process that names this run's folder, and wait until none is left."""
    for _ in range(50):
        subprocess.run(["pkill", "-9", "-f", str(out)], check=False)
        if subprocess.run(["pgrep", "-f", str(out)], capture_output=True).returncode != 0:
            return
        time.sleep(0.2)


def test_kill_during_a_checkpoint_write_keeps_the_previous_one(reference):
    tmp, scene, ref = reference
    out = tmp / "killed"
    e = env(DEMFLOW_TEST_CHECKPOINT_PAUSE="200:60")
    cmd = launcher(2) + [sys.executable, "-m", "demflow", "run", str(scene), "--out", str(out),
                         "--quiet"]
    proc = subprocess.Popen(cmd, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            if list((out / "ckpt").glob(".step_0000000200.h5.tmp-*")):
                break
            time.sleep(0.1)
        else:
            pytest.fail("the checkpoint of step 200 never started")
        time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGKILL)       # every process of the job, mid-write
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        _kill_ranks(out)
    assert not (out / "ckpt" / "step_0000000200.h5").exists()
    previous = out / "ckpt" / "step_0000000100.h5"
    assert read_checkpoint(previous).step == 100            # intact
    res = mpiexec(1, "resume", previous, "--quiet")
    assert res.returncode == 0, res.stderr[-2000:]
    got = last_snapshot(out)[0]
    for k in ("id", "x", "v", "omega"):
        assert ref[k].tobytes() == got[k].tobytes()


def test_sigterm_writes_a_checkpoint_and_stops(reference, tmp_path):
    _, scene, _ = reference
    d = dict(SCENE, time={"dt": 2e-5, "steps": 200_000})   # minutes: stopped long before
    d["output"] = {"checkpoints": {"every": 0, "keep": 2}}
    path = write_scene(tmp_path / "long.yaml", d)
    cmd = launcher(2) + [sys.executable, "-m", "demflow", "run", str(path), "--out",
                         str(tmp_path / "o"), "--quiet"]
    proc = subprocess.Popen(cmd, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        time.sleep(8)
        proc.send_signal(signal.SIGTERM)       # mpiexec forwards it to the ranks
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:                # never leave the job running
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        _kill_ranks(tmp_path / "o")
    assert proc.returncode != 0 and "stopped by a signal" in err
    files = list((tmp_path / "o" / "ckpt").glob("step_*.h5"))
    assert len(files) == 1 and read_checkpoint(files[0]).step > 0


def _rank_pids(out, n):
    """The pids of the n rank processes of the run writing to ``out`` (python -m demflow ...,
    not the launcher), once they have all started."""
    for _ in range(100):
        found = []
        listed = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
        for pid in map(int, listed.stdout.split()):
            try:
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"demflow" in argv and Path(argv[0].decode()).name.startswith("python"):
                found.append(pid)
        if len(found) == n:
            return sorted(found)
        time.sleep(0.1)
    raise AssertionError(f"expected {n} rank processes, found {found}")


def test_a_signal_to_one_rank_stops_every_rank(reference, tmp_path):
    """SIGTERM to one rank alone (a batch system's signal that reaches one node): every rank
    agrees at its next step, writes the checkpoint and stops (none waits for the others)."""
    d = dict(SCENE, time={"dt": 2e-5, "steps": 200_000})   # minutes: stopped long before
    d["output"] = {"checkpoints": {"every": 0, "keep": 2}}
    path = write_scene(tmp_path / "long.yaml", d)
    out = tmp_path / "o"
    cmd = launcher(3) + [sys.executable, "-m", "demflow", "run", str(path), "--out", str(out),
                         "--quiet"]
    proc = subprocess.Popen(cmd, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        pids = _rank_pids(out, 3)
        time.sleep(8)
        os.kill(pids[-1], signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:                # never leave the job running
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        _kill_ranks(out)
    assert "stopped by a signal" in err, err[-2000:]
    files = list((out / "ckpt").glob("step_*.h5"))
    assert len(files) == 1 and read_checkpoint(files[0]).step > 0


def test_back_ends_write_the_same_file(reference, tmp_path):
    """The gathered and (with a parallel h5py) the collective mpio writer give one layout:
    every dataset and attribute reads back identically through either."""
    import h5py

    _, scene, _ = reference
    files = {}
    for backend in ("gather", "auto"):
        out = tmp_path / backend
        extra = {"DEMFLOW_CHECKPOINT_BACKEND": backend}
        res = mpiexec(3, "run", scene, "--out", out, "--steps", 100, "--quiet", **extra)
        assert res.returncode == 0, res.stderr[-2000:]
        files[backend] = out / "ckpt" / "step_0000000100.h5"
    _same_datasets(files["gather"], files["auto"])
    with h5py.File(files["gather"]) as a, h5py.File(files["auto"]) as b:
        # the rank weights follow measured times, which differ between two runs, and each run
        # has its own id; the attributes' checksum covers both
        own = ("weights", "run_id", "attributes_checksum")
        attrs = [{k: str(v) for k, v in f.attrs.items() if k not in own} for f in (a, b)]
        assert attrs[0] == attrs[1]
        assert a.attrs["weights"].shape == b.attrs["weights"].shape == (3,)
    assert read_checkpoint(files["auto"]).step == 100
    assert read_checkpoint(files["gather"]).step == 100     # both pass their checksums
    # the snapshots go through the same two back ends
    snaps = {k: f.parent.parent / "snapshots.h5" for k, f in files.items()}
    # the totals are sums over ranks, whose partitions follow measured times: their order of
    # summation, so their last bits, may differ between two runs (1e-12 relative allows it)
    _same_datasets(snaps["gather"], snaps["auto"], close="totals/")
    with h5py.File(snaps["gather"]) as a, h5py.File(snaps["auto"]) as b:
        assert a.attrs["writer"] == "gather"
        assert b.attrs["writer"] == ("mpio" if h5py.get_config().mpi else "gather")
        assert len(a["snapshots"]) >= 2
    # say which back end "auto" was, so the log shows that both were exercised
    print("parallel h5py:", h5py.get_config().mpi)


def _same_datasets(path_a, path_b, close=None):
    """Every dataset of one file has the same name, dtype, shape and bytes in the other
    (those whose names start with ``close``: the same values to 1e-12 relative)."""
    import h5py
    import numpy as np

    with h5py.File(path_a) as a, h5py.File(path_b) as b:
        names = []
        a.visit(names.append)
        other = []
        b.visit(other.append)
        assert sorted(names) == sorted(other)
        for name in names:
            if isinstance(a[name], h5py.Dataset):
                assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape
                if close and name.startswith(close):
                    assert np.allclose(a[name][()], b[name][()], rtol=1e-12, atol=0), name
                else:
                    assert a[name][()].tobytes() == b[name][()].tobytes(), name
