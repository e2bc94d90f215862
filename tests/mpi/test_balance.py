"""The balancer under real mpiexec with emulated unequal ranks, and failure handling."""

import json
import time
from pathlib import Path

import numpy as np
import pytest

from demflow.state import Particles
from mpirun import mpi_python, mpiexec, write_scene

SCRIPTS = Path(__file__).parent / "scripts"


def steady(weighted, slow=None, steps=480, clock="cpu"):
    """Touching spheres at rest without gravity: the work per particle stays the same."""
    return {
        "name": "steady",
        "domain": {"lo": [0, 0, 0], "hi": [0.2, 0.2, 0.1]},
        "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
        "contact": {"restitution": 0.5, "friction": 0.5},
        "gravity": [0.0, 0.0, 0.0],
        "time": {"dt": 1e-5, "steps": steps},
        "neighbour": {"skin": 0.0002},
        "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.2, 0.2, 0.1]},
                                   "cells": [40, 40, 20], "diameter_fraction": 1.0,
                                   "material": "m"}}],
        # the lambda rule alone (cost_aware off): the rule that waits for the imbalance to
        # outweigh the repartition cost is tested in tests/unit/test_balance_rules.py
        "parallel": {"repartition": {"weighted": weighted, "period": 0, "check_every": 40,
                                     "imbalance_threshold": 0.1, "hysteresis": 0.07,
                                     "cost_aware": False},
                     # 4 ranks share 2 cores here: wall time would measure the contention
                     "slow": slow or {}, "load_clock": clock},
    }


@pytest.fixture(scope="module")
def slowed(tmp_path_factory):
    """Ranks slowed by (1, 1, 2, 4) under the work clock: the load is the rows and list
    entries each rank visits, times its slow factor, so the balancer's response is exact and
    the same on any machine (measured times on 4 ranks sharing 2 cores are not: see
    test_measured_times_drive_the_weights)."""
    tmp = tmp_path_factory.mktemp("bal")
    scene = write_scene(tmp / "s.yaml", steady(True, {2: 2.0, 3: 4.0}, clock="work"))
    res = mpiexec(4, "run", scene, "--out", tmp / "o", "--quiet", timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads((tmp / "o" / "balance.json").read_text()), res.stderr


def test_slowed_ranks_are_announced(slowed):
    assert "TEST AID ACTIVE: slowed ranks 2 x2, 3 x4" in slowed[1]
    assert "TEST AID ACTIVE: load_clock work" in slowed[1]


def test_lambda_falls_below_five_percent_within_three_repartitions(slowed):
    data, _ = slowed
    reps = data["repartitions"]
    assert reps and reps[0]["lambda"] > 0.3, "slowed ranks must first show a large imbalance"
    third = reps[min(2, len(reps) - 1)]["step"]
    after = [c["lambda"] for c in data["checks"] if c["step"] > third]
    assert after, "checks must follow the repartitions"
    assert min(after[:2]) < 0.05
    # steady scene: no check after that climbs back above the threshold
    assert max(after) < 0.1
    # the weights follow the speeds (1, 1, 1/2, 1/4): 4/11, 4/11, 2/11, 1/11 to within the
    # 5 % imbalance the balancer is asked to reach
    w = np.array(data["weights"])
    assert np.allclose(w, np.array([4, 4, 2, 1]) / 11, rtol=0.05), w


def test_each_migration_is_recorded_on_every_rank(slowed):
    """balance.json keeps each rank's migrations, one at each repartition's step: the owned
    rows after it sum to the 32,000 particles; the rows a rank sent are no more than it
    owned before; a weight change from 1/4 to 4/11 at the first must have moved rows."""
    data, _ = slowed
    steps = [r["step"] for r in data["repartitions"]]
    migrations = data["migrations"]
    assert len(migrations) == 4
    for rank in migrations:
        assert [m["step"] for m in rank] == steps
        assert all(m["cuts_s"] >= 0.0 and m["migrate_s"] >= 0.0 for m in rank)
    for i in range(len(steps)):
        assert sum(rank[i]["owned"] for rank in migrations) == 40 * 40 * 20
    assert sum(rank[0]["sent"] for rank in migrations) > 0
    # every row sent carries its 22 dense float64 columns (Particles.MIGRATING_DENSE); the
    # contact state goes with some of them only
    dense = Particles(1).row_width(Particles.MIGRATING_DENSE)
    for rank in migrations:
        for m in rank:
            assert m["sent_bytes"] >= 8 * dense * m["sent"]
            assert 0 <= m["contact_rows"] <= m["sent"]
            assert (m["sent_bytes"] > 0) == (m["sent"] > 0)


def test_ghost_exchange_time_is_split_into_its_parts(slowed):
    """balance.json's ghost_exchange_s splits each rank's ghost-exchange time: its rebuilds
    and its step refreshes, timed inside the stage, make up the stage's timer, which wraps
    them: never more than it, and less by at most the wrapping's overhead, bounded here by
    100 us a step (its own cost is a few us; 4 ranks on 2 cores may be descheduled between
    the two clocks); and the refreshes' collective, waits included, is part of the
    refreshes."""
    data, _ = slowed
    steps = steady(True)["time"]["steps"]
    for stages, parts in zip(data["seconds_per_stage"], data["ghost_exchange_s"]):
        total = stages["ghost_exchange"]
        inside = parts["rebuilds"] + parts["refreshes"]
        assert parts["rebuilds"] > 0 and parts["refreshes"] > 0, parts
        assert inside <= total + 1e-9 and total - inside <= steps * 1e-4, (total, parts)
        assert 0 < parts["refresh_collective"] <= parts["refreshes"], parts


def test_first_check_comes_early(slowed):
    """The initial partition knows nothing of the speeds: the first imbalance check comes
    first_check (default 5) steps after the start, not check_every (40) steps, and the
    others on the multiples of check_every."""
    steps = [c["step"] for c in slowed[0]["checks"]]
    assert steps[0] == 5 and slowed[0]["repartitions"][0]["step"] == 5, steps
    assert all(s % 40 == 0 for s in steps[1:]), steps


def test_affine_cost_model_balances_proportional_work(tmp_path):
    """The affine cost model on the same ranks under the work clock, whose load has no fixed
    part (rows and entries visited, times the slow factor): its fit must find that and give
    the proportional shares 4/11, 4/11, 2/11, 1/11 (to the 5 % imbalance asked for), with
    lambda below 5 % after the first repartitions, every rank deciding alike."""
    d = steady(True, {2: 2.0, 3: 4.0}, clock="work")
    # repartitions by period too: windows of different shares, which the fit needs
    d["parallel"]["repartition"].update(cost_model="affine", period=80)
    scene = write_scene(tmp_path / "s.yaml", d)
    res = mpiexec(4, "run", scene, "--out", tmp_path / "o", "--quiet", timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads((tmp_path / "o" / "balance.json").read_text())
    reps = data["repartitions"]
    assert len(reps) >= 3 and reps[0]["lambda"] > 0.3
    third = reps[min(2, len(reps) - 1)]["step"]
    after = [c["lambda"] for c in data["checks"] if c["step"] > third]
    assert after and max(after) < 0.05, after
    w = np.array(data["weights"])
    assert np.allclose(w, np.array([4, 4, 2, 1]) / 11, rtol=0.05), w


def _ordered(data):
    w = data["weights"]
    return w[3] < w[2] < min(w[0], w[1])


def test_measured_times_drive_the_weights(tmp_path):
    """The same ranks with the load measured as kernel CPU time: the slower a rank, the
    smaller its weight. 4 ranks share 2 cores here, and a busy neighbour on the machine
    disturbs the measured times, so the run is repeated (up to five times) when it misses;
    a balancer that ignores the measured times misses every time."""
    for attempt in range(5):
        scene = write_scene(tmp_path / f"s{attempt}.yaml", steady(True, {2: 2.0, 3: 4.0},
                                                                  steps=240))
        res = mpiexec(4, "run", scene, "--out", tmp_path / f"o{attempt}", "--quiet",
                      timeout=400)
        assert res.returncode == 0, res.stderr[-3000:]
        data = json.loads((tmp_path / f"o{attempt}" / "balance.json").read_text())
        if _ordered(data):
            break
    assert data["repartitions"] and data["repartitions"][0]["lambda"] > 0.3
    assert _ordered(data), data["weights"]


def test_unweighted_mode_keeps_equal_counts(tmp_path):
    scene = write_scene(tmp_path / "s.yaml", steady(False, {3: 3.0}, steps=120))
    res = mpiexec(4, "run", scene, "--out", tmp_path / "o", "--quiet", timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads((tmp_path / "o" / "balance.json").read_text())
    # rank 3 is slowed 3x, so lambda is far above the threshold; equal shares cannot change,
    # so an unweighted run does not repartition for it (no period is set)
    assert max(c["lambda"] for c in data["checks"]) > 0.3
    assert data["repartitions"] == []
    counts = np.array(data["owned"])
    assert np.all(np.abs(counts - counts.mean()) <= 1e-3 * counts.sum())
    assert data["weights"] == [0.25] * 4


def test_exception_on_one_rank_ends_the_job(tmp_path):
    t0 = time.perf_counter()
    res = mpi_python(4, SCRIPTS / "fail_on_rank.py", 2, timeout=60)
    elapsed = time.perf_counter() - t0
    assert res.returncode != 0
    assert elapsed < 10.0
    assert "rank 2" in res.stderr and "deliberate failure" in res.stderr


@pytest.mark.parametrize("output", ["rerun", "snapshots"])
def test_a_failure_on_one_rank_ends_the_run_with_collective_outputs(tmp_path, output):
    """``demflow run`` on three ranks, rank 1 failing at step 5, with an output whose
    teardown is collective (the rerun recording's merge; snapshots, collective under a
    parallel h5py): the job ends within seconds with the failing rank's message, instead of
    that rank waiting in the teardown for ranks that wait in the step."""
    from test_decomposition import SCENE

    d = json.loads(json.dumps(SCENE))
    d["time"]["steps"] = 100_000
    d["output"] = ({"rerun": {"every": 50, "ranks": "merge"}} if output == "rerun"
                   else {"snapshots": {"every": 50}})
    scene = write_scene(tmp_path / "s.yaml", d)
    t0 = time.perf_counter()
    res = mpi_python(3, SCRIPTS / "fail_in_cli_run.py", 1, scene, tmp_path / "o", timeout=120)
    assert res.returncode != 0
    assert time.perf_counter() - t0 < 60
    assert "rank 1" in res.stderr and "deliberate failure" in res.stderr, res.stderr[-2000:]


def test_more_ranks_than_occupied_regions(tmp_path):
    """Three particles on four ranks: at least one rank owns nothing; same bits as 1 rank."""
    from mpirun import last_snapshot

    d = {"name": "few", "domain": {"lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1]},
         "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
         "contact": {"friction": 0.5}, "walls": {"box": True},
         "time": {"dt": 2e-5, "steps": 300},
         "particles": [{"list": [
             {"position": [0.02, 0.05, 0.01], "radius": 0.008, "material": "m",
              "velocity": [0.5, 0, 0]},
             {"position": [0.05, 0.05, 0.01], "radius": 0.008, "material": "m"},
             {"position": [0.08, 0.05, 0.02], "radius": 0.008, "material": "m",
              "velocity": [-0.3, 0, -0.2]}]}],
         "output": {"snapshots": {"every": 300}},
         "parallel": {"repartition": {"period": 50}}}
    scene = write_scene(tmp_path / "few.yaml", d)
    snaps = {}
    for n in (1, 4):
        res = mpiexec(n, "run", scene, "--out", tmp_path / f"o{n}", "--quiet")
        assert res.returncode == 0, res.stderr[-3000:]
        snaps[n] = last_snapshot(tmp_path / f"o{n}")
    data = json.loads((tmp_path / "o4" / "balance.json").read_text())
    assert 0 in data["owned"]
    for k in ("x", "v", "omega"):
        assert snaps[1][0][k].tobytes() == snaps[4][0][k].tobytes()


def assert_ends_as_one_rank(tmp_path, d, out):
    """The scene ``d`` run on one rank (no parallel settings) ends bit for bit where the
    run in ``out`` ended."""
    from mpirun import last_snapshot

    one = write_scene(tmp_path / "one.yaml", {**d, "parallel": {}})
    res1 = mpiexec(1, "run", one, "--out", tmp_path / "o1", "--quiet")
    assert res1.returncode == 0, res1.stderr[-3000:]
    a, b = last_snapshot(out)[0], last_snapshot(tmp_path / "o1")[0]
    for k in ("x", "v", "omega"):
        assert a[k].tobytes() == b[k].tobytes(), k


def test_fastest_alone_take_moves_everything_to_the_fast_rank(tmp_path):
    """Three real ranks, the third slowed 20x (sleeping): the mix's step lasts the slow
    rank's, several times what either fast rank would take alone for every particle. With
    ``fastest_alone: take`` the first check (step 20) finds it, and from that repartition on
    one fast rank owns every particle, the others none; the run ends bit for bit where one
    rank's run ends (decomposition invariance with empty ranks). The period's repartitions
    after it, which could move nothing, are not made."""
    from test_decomposition import SCENE

    d = json.loads(json.dumps(SCENE))
    d["parallel"] = {"repartition": {"period": 100, "check_every": 20, "first_check": 0,
                                     "fastest_alone": "take"},
                     "slow": {2: 20.0}}
    scene = write_scene(tmp_path / "s.yaml", d)
    res = mpiexec(3, "run", scene, "--out", tmp_path / "o3", timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads((tmp_path / "o3" / "balance.json").read_text())
    advice = data["fastest_alone"]
    assert advice is not None and advice["taken"] and advice["step"] == 20, advice
    assert advice["rank"] in (0, 1) and advice["alone_step_s"] < advice["mix_step_s"]
    owned = data["owned"]
    assert owned[advice["rank"]] == sum(owned) and sum(owned) == 16 * 16 * 10, owned
    # the period's repartitions (steps 100, 200, 300) would move nothing: none is made
    assert [r["step"] for r in data["repartitions"]] == [20], data["repartitions"]
    assert f"rank {advice['rank']} alone would take" in res.stdout + res.stderr
    assert_ends_as_one_rank(tmp_path, d, tmp_path / "o3")


@pytest.mark.parametrize("slow, kept", [({2: 20.0}, True), ({0: 20.0, 1: 20.0}, False)],
                         ids=["faster-alone", "slower-alone"])
def test_fastest_alone_try_measures_the_rank_alone(tmp_path, slow, kept):
    """``fastest_alone: try`` on real ranks. Three ranks, the third slowed 20x: the first
    check (step 20) tries a fast rank alone, which then runs far faster than the mix's slow
    step and keeps every particle. Two ranks both slowed 20x (sleeping, so their kernel time
    dominates a step): either rank's estimate alone is twice the mix's step, within
    try_factor (8), so one is tried; alone it takes about twice the mix's step, and at step
    40 the mix is restored (both ranks own particles again). Either way every rank decides
    alike, and the run ends bit for bit where one rank's run ends (two migrations of nearly
    every particle in the second case)."""
    from test_decomposition import SCENE

    d = json.loads(json.dumps(SCENE))
    d["parallel"] = {"repartition": {"period": 0, "check_every": 20, "first_check": 0,
                                     "fastest_alone": "try"},
                     "slow": slow}
    scene = write_scene(tmp_path / "s.yaml", d)
    n = 3 if kept else 2
    res = mpiexec(n, "run", scene, "--out", tmp_path / "o", timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads((tmp_path / "o" / "balance.json").read_text())
    a = data["fastest_alone"]
    assert a is not None and a["trial"] and a["step"] == 20 and a["trial_end"] == 40, a
    assert a["kept"] == kept, a
    owned, steps = data["owned"], [r["step"] for r in data["repartitions"]]
    if kept:
        assert owned[a["rank"]] == sum(owned) == 16 * 16 * 10, owned
        assert a["trial_step_s"] < a["mix_step_s"] and steps == [20], (a, steps)
    else:
        assert min(owned) > 0 and sum(owned) == 16 * 16 * 10, owned
        assert a["trial_step_s"] > a["mix_step_s"] and steps[:2] == [20, 40], (a, steps)
        assert data["repartitions"][0]["weights"][a["rank"]] == 1.0
        assert min(data["repartitions"][1]["weights"]) > 0.3
    assert "to measure it alone" in res.stdout + res.stderr
    assert_ends_as_one_rank(tmp_path, d, tmp_path / "o")


def test_pinned_ranks_hold_disjoint_cores(tmp_path):
    """``parallel.pin`` on two ranks of one thread each: the layout line names a core for
    each, the two different, and the run ends where the unpinned one does. Asking for one
    thread more than the node's cores leaves the ranks unpinned and says why."""
    import os
    import re

    from mpirun import last_snapshot
    from test_decomposition import SCENE

    cores = len(os.sched_getaffinity(0))
    d = json.loads(json.dumps(SCENE))
    d["time"]["steps"] = 60
    d["output"] = {"snapshots": {"every": 60}}
    d["parallel"] = {"threads": [1, 1], "pin": True}
    res = mpiexec(2, "run", write_scene(tmp_path / "s.yaml", d), "--out", tmp_path / "o")
    assert res.returncode == 0, res.stderr[-3000:]
    m = re.search(r"pinned to cores 0: (\d+), 1: (\d+)", res.stderr)
    if cores >= 2:
        assert m and m.group(1) != m.group(2), res.stderr[-2000:]
    d["parallel"] = {"threads": [1, cores], "pin": True}
    res = mpiexec(2, "run", write_scene(tmp_path / "t.yaml", d), "--out", tmp_path / "p",
                  NUMBA_NUM_THREADS=str(cores))
    assert res.returncode == 0, res.stderr[-3000:]
    assert (f"not pinned: the node's ranks ask for {cores + 1} threads and may run on "
            f"{cores} cores") in res.stderr
    a, b = last_snapshot(tmp_path / "o")[0], last_snapshot(tmp_path / "p")[0]
    for k in ("x", "v", "omega"):
        assert a[k].tobytes() == b[k].tobytes(), k
