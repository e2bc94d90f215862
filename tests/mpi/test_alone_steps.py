"""Steps alone (demflow.parallel.alone) under real mpiexec: once ``fastest_alone: take`` has
given rank 0 every particle (ranks 1 and 2 slowed 20x, sleeping), rank 0 runs the steps
between two joint steps alone while the others sleep. The results are the one-rank run's to
the bit (outlets removing particles and a moving wall included); a signal to a sleeping rank
or to the rank alone stops every rank with a checkpoint; a guard's failure on the rank alone
ends every rank with status 3, its message once and a failure checkpoint."""

import copy
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from demflow.io.checkpoint import read_checkpoint
from mpirun import env, last_snapshot, launcher, mpiexec, write_scene
from test_checkpoints import _kill_ranks, _rank_pids

# spheres on an incline that slide out through the open x-hi face or into a region at the
# bottom, squeezed by a wall moving in from y-lo (its motion alone forces list builds)
DRAIN = {
    "name": "drain",
    "domain": {"lo": [0.0, 0.0, 0.0], "hi": [0.03, 0.02, 0.04]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.5, "friction": 0.5},
    "walls": {"box": True, "planes": [
        {"point": [0.0, 0.0, 0.012], "normal": [0.4, 0.0, 1.0]},
        {"point": [0.0, 0.0, 0.0], "normal": [0.0, 1.0, 0.0],
         "motion": {"velocity": [0.0, 0.02, 0.0]}}]},
    "gravity": [0.0, 0.0, -9.81],
    "time": {"dt": 2e-5, "steps": 2000},
    "neighbour": {"skin": 0.0004},
    "outlets": {"faces": ["x-hi"],
                "regions": [{"box": {"lo": [0.0, 0.0, 0.0], "hi": [0.03, 0.02, 0.004]}}]},
    "particles": [{"lattice": {"region": {"lo": [0.0, 0.001, 0.013], "hi": [0.03, 0.02, 0.03]},
                               "cells": [15, 9, 8], "diameter_fraction": 0.9,
                               "speed": [0.2, 0.5], "seed": 3, "material": "m"}}],
    "output": {"snapshots": {"every": 2000}, "thermo": 500},
    "parallel": {"repartition": {"period": 0, "fastest_alone": "take"},
                 "slow": {1: 20.0, 2: 20.0}},
}


def _run(tmp_path, name, d, ranks):
    scene = write_scene(tmp_path / f"{name}.yaml", d)
    res = mpiexec(ranks, "run", scene, "--out", tmp_path / name, timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    text = res.stdout + res.stderr
    builds = int(text.split(" neighbour-list builds")[0].rsplit("; ", 1)[1])
    return last_snapshot(tmp_path / name)[0], builds, tmp_path / name


def test_steps_alone_end_where_one_rank_ends(tmp_path):
    """Three ranks: rank 0 takes every particle at the first check (step 5) and runs the
    steps alone up to each joint step (the checks every 100 steps, the thermo lines every
    500, the last step): 2,000 - 5 - 20 of them, in 20 spans. The particles the outlets
    removed and the final positions and velocities are the one-rank run's, and those of
    three ranks that run every step together (``alone_steps: false``), which also make the
    same list builds: the parked ranks take on the walls' pose at the last build."""
    alone, builds_alone, out = _run(tmp_path, "alone", DRAIN, 3)
    data = json.loads((out / "balance.json").read_text())
    assert data["fastest_alone"]["taken"] and data["fastest_alone"]["step"] == 5
    assert data["fastest_alone"]["rank"] == 0 and data["owned"][1:] == [0, 0]
    a = data["alone_steps"]
    assert a["steps"] == 2000 - 5 - 20 and a["spans"] == 20, a
    # the two empty ranks slept through most of the run; the rank alone never waited
    assert a["waited_s"][0] == 0.0 and min(a["waited_s"][1:]) > 0.0, a

    together = copy.deepcopy(DRAIN)
    together["parallel"]["repartition"]["alone_steps"] = False
    joint, builds_joint, out_joint = _run(tmp_path, "joint", together, 3)
    assert json.loads((out_joint / "balance.json").read_text())["alone_steps"]["steps"] == 0
    one, builds_one, _ = _run(tmp_path, "one", {**DRAIN, "parallel": {}}, 1)
    assert alone["id"].size < 15 * 9 * 8, "no particle left: the outlets are not exercised"
    # the same list builds; one rank's run lacks only the repartition's at step 5
    assert builds_alone == builds_joint == builds_one + 1, (builds_alone, builds_joint,
                                                            builds_one)
    for k in ("id", "x", "v", "omega"):
        assert alone[k].tobytes() == one[k].tobytes() == joint[k].tobytes(), k


def _rank_of(pid: int) -> int:
    environ = open(f"/proc/{pid}/environ", "rb").read().split(b"\0")
    for item in environ:
        key, _, value = item.partition(b"=")
        if key in (b"PMI_RANK", b"OMPI_COMM_WORLD_RANK"):
            return int(value)
    raise AssertionError(f"no rank variable in the environment of process {pid}")


def _wait_for_take(log, proc, timeout=120.0):
    """Until the run's log says that a rank took every particle."""
    deadline = time.time() + timeout
    while not (log.exists() and "now holds every particle" in log.read_text(errors="replace")):
        assert time.time() < deadline and proc.poll() is None, "no take"
        time.sleep(0.2)


@pytest.mark.parametrize("target", [0, 2], ids=["to-the-rank-alone", "to-a-sleeping-rank"])
def test_a_signal_during_steps_alone_stops_every_rank(tmp_path, target):
    """SIGTERM to rank 0 while it runs steps alone, or to rank 2 while it sleeps: every rank
    agrees at the next step, writes the checkpoint and stops, within seconds. Resumed from
    that checkpoint on three ranks, rank 0 holds every particle again and runs alone."""
    d = copy.deepcopy(DRAIN)
    d["time"]["steps"] = 400_000       # minutes: stopped long before
    d["outlets"] = {"faces": []}
    d["walls"]["planes"] = d["walls"]["planes"][:1]
    d["output"] = {"checkpoints": {"every": 0, "keep": 2}, "thermo": 100_000}
    d["parallel"]["repartition"]["check_every"] = 2000
    path = write_scene(tmp_path / "long.yaml", d)
    out = tmp_path / "o"
    cmd = launcher(3) + [sys.executable, "-m", "demflow", "run", str(path), "--out", str(out)]
    proc = subprocess.Popen(cmd, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        pids = {_rank_of(p): p for p in _rank_pids(out, 3)}
        _wait_for_take(out / "log.txt", proc)
        time.sleep(3)
        t0 = time.time()
        os.kill(pids[target], signal.SIGTERM)
        stdout, err = proc.communicate(timeout=60)
        took = time.time() - t0
    finally:
        if proc.poll() is None:                # never leave the job running
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        _kill_ranks(out)
    assert "stopped by a signal" in stdout + err, err[-2000:]
    assert took < 30, took
    files = list((out / "ckpt").glob("step_*.h5"))
    assert len(files) == 1, files
    step = read_checkpoint(files[0]).step
    assert step > 5 and step % 2000, step        # stopped after the take, between checks
    assert "steps alone:" in stdout + err
    # the checkpoint holds the take's weights (1, 0, 0): resumed on three ranks, rank 0
    # keeps every particle and runs the steps alone
    res = mpiexec(3, "resume", files[0], "--steps", 300, "--out", tmp_path / "resumed",
                  "--quiet", timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads((tmp_path / "resumed" / "balance.json").read_text())
    assert data["owned"][1:] == [0, 0] and data["repartitions"] == [], data
    # every step alone but the first (no step before it to decide on) and the joint ones:
    # the checks every 2,000 steps and the last
    joint = {s for s in range(step + 2, step + 301) if s % 2000 == 0} | {step + 300}
    assert data["alone_steps"]["steps"] == 300 - 1 - len(joint), data["alone_steps"]


def test_a_guard_failure_during_steps_alone_ends_every_rank(tmp_path):
    """No walls: the spheres leave the domain within a few hundred steps (the first at
    step 119), long after rank 0 took them all (step 5). The guard that finds it runs on rank 0 alone; every rank ends
    with status 3, the message printed once, and the failure checkpoint written by all."""
    d = copy.deepcopy(DRAIN)
    d["walls"] = {"box": False}
    d["outlets"] = {"faces": []}
    d["gravity"] = [0.0, 0.0, -100.0]
    d["output"] = {"checkpoints": {"every": 0}, "thermo": 10_000}
    d["guards"] = {"every": 7}
    scene = write_scene(tmp_path / "s.yaml", d)
    res = mpiexec(3, "run", scene, "--out", tmp_path / "o", "--quiet", timeout=300)
    assert res.returncode == 3, res.stderr[-3000:]
    assert res.stderr.count("a particle left the domain") == 1, res.stderr[-3000:]
    message = res.stderr[res.stderr.index("a particle left the domain"):]
    step = int(message.split("at step ")[1].split(",")[0])
    assert step > 5 and step % 100, step     # after the take, between two joint steps
    assert list((tmp_path / "o" / "ckpt").glob("failure_step_*.h5")), "failure checkpoint"


def test_a_run_started_on_one_rank_runs_alone_from_its_first_step(tmp_path):
    """``parallel.weights: [1, 0, 0]`` with ``fastest_alone: take`` (no rank slowed): rank 0
    starts with every particle, no repartition moves any, and every step after the first is
    run alone but the joint ones (the checks every 100 steps, which include the thermo lines
    and the last step): 2,000 - 1 - 20. The run ends bit for bit where one rank's does."""
    d = copy.deepcopy(DRAIN)
    d["parallel"] = {"repartition": {"period": 0, "fastest_alone": "take"},
                     "weights": [1, 0, 0]}
    alone, _, out = _run(tmp_path, "started", d, 3)
    data = json.loads((out / "balance.json").read_text())
    assert data["repartitions"] == [] and data["owned"][1:] == [0, 0], data
    assert data["alone_steps"]["steps"] == 2000 - 1 - 20, data["alone_steps"]
    one, _, _ = _run(tmp_path, "one", {**DRAIN, "parallel": {}}, 1)
    for k in ("id", "x", "v", "omega"):
        assert alone[k].tobytes() == one[k].tobytes(), k


def test_initial_weights_need_one_per_rank(tmp_path):
    d = copy.deepcopy(DRAIN)
    d["parallel"] = {"repartition": {"fastest_alone": "take"}, "weights": [1, 0, 0]}
    scene = write_scene(tmp_path / "s.yaml", d)
    res = mpiexec(2, "run", scene, "--out", tmp_path / "o", "--quiet", timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "parallel.weights" in res.stderr and "expected 2 entries" in res.stderr
    assert not (tmp_path / "o").exists()
