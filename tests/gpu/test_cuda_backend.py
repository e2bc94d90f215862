"""The CUDA backend against the CPU backend.

Without a GPU (CI) the CUDA kernels run under numba's CUDA simulator; on a GPU machine they run
for real (``DEMFLOW_CUDASIM=1`` forces the simulator). Each case runs in a child process
(numba chooses its CUDA target at import).

Tolerances. float64: bit identity is not expected across devices (the GPU contracts
a*b + c into fused multiply-adds, ~1 ulp per operation), and 40 steps of a contact network
amplify such differences by orders of magnitude at most; 1e-9 of each field's largest value
is far above that and far below any physical difference. float32 (against the float64 CPU
run): positions carry float32's 6e-8 relative rounding per step, 1e-5 allows 40 steps of it
with margin; contact forces depend on overlaps ~1e-3 of the coordinates, so their float32
precision is ~6e-8 / 1e-3 = 6e-5 per evaluation, and 1e-2 bounds 40 steps of it for forces,
velocities and spins.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

CASES = Path(__file__).with_name("cases.py")


def real_gpu() -> bool:
    if os.environ.get("DEMFLOW_CUDASIM") == "1" or not shutil.which("nvidia-smi"):
        return False
    return subprocess.run(["nvidia-smi", "-L"], capture_output=True).returncode == 0


REAL = real_gpu()


def gpu_env():
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    if not REAL:
        env["NUMBA_ENABLE_CUDASIM"] = "1"
    return env


def case(name, timeout=900):
    pytest.importorskip("numba.cuda")
    res = subprocess.run([sys.executable, str(CASES), name], env=gpu_env(), capture_output=True,
                         text=True, timeout=timeout)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def compare():
    return case("compare")


def test_device_prefix_sum_equals_numpy():
    assert all(case("scan").values())


def test_every_thread_of_a_block_sees_one_shared_array():
    r = case("shared")
    assert r["wrong"] == 0, r
    if r["simulator"]:
        assert r["locked"], "the simulator's shared-array look-up is not locked (cudasim.py)"
        # the interpreter keeps the interval in microseconds: 1e-4 s reads back as 9.99...e-05
        assert r["interval"] == pytest.approx(r["expected_interval"], rel=1e-6)


def test_block_reductions_equal_numpy():
    r = case("reductions")
    assert all(r.values()), [k for k, ok in r.items() if not ok]


def test_coincident_centres_on_the_device_stop_the_step_before_its_output():
    """The contact kernel's status travels back without a wait and is read at the end of the
    step's force evaluation: the error is the CPU backend's (step, particle), and the step's
    thermo line is never written."""
    r = case("coincident")
    assert r["raised"], r
    assert "coincident centres" in r["message"] and "particle id 0" in r["message"]
    assert f"step {r['step']}" in r["message"] and r["step"] == 2
    assert r["thermo_lines"] == [] and r["finite"] and not r["status_due"]


def test_thermo_terms_on_the_device_equal_the_host_terms():
    """Tolerance: the device sums the energies in another order (and fuses multiply-adds):
    a few ulps of each of ~50 terms, far below 1e-12 of the sum; counts and maxima exact
    on the simulator, to the law's rounding (1e-12) on a GPU."""
    r = case("thermo")
    assert r["stage"] == "CudaThermo"
    (ht, hr, hc, hw), (dt, dr, dc, dw) = r["host"], r["device"]
    assert hc > 10, "the bed must be in contact for the count to mean something"
    assert dc == hc
    assert abs(dt - ht) <= 1e-12 * ht and abs(dr - hr) <= 1e-12 * max(hr, 1e-300)
    assert hw > 0 and abs(dw - hw) <= 1e-12 * hw


def test_setup_compiles_the_loop_kernels_and_changes_nothing():
    """The first step, guard scan and thermo line of a GPU run carry no compilation (on a
    GPU: each loop kernel has a compiled overload after the set-up; the simulator compiles
    nothing), and warming the stages changes no device array."""
    r = case("warm")
    assert "CudaThermo" in r["stages"] and "CudaGuards" in r["stages"]
    assert r["unchanged"]
    if REAL:
        assert r["compiled"] and all(r["compiled"].values()), r["compiled"]


def test_device_stages_book_their_time_once_a_step():
    """A GPU rank's device stages end without a synchronisation and are timed from events
    (demflow.stage_clock): each is booked once per run (the list build once per build), with
    a positive time, and together they take no more than the loop does (an event time read
    in ms and booked as s, or a stage booked twice, breaks it)."""
    r = case("stage_times")
    calls, seconds = r["calls"], r["seconds"]
    for key in ("integrate_first", "contact_forces", "walls", "integrate_final"):
        assert key in r["device_keys"], key
        assert calls[key] == r["steps"], (key, calls[key])
    # the priming evaluation's build is booked in "setup", not in the stage's bucket
    assert calls["contact_search"] == r["builds"] - 1 >= 1
    assert all(s > 0.0 for s in seconds.values()), seconds
    assert sum(seconds.values()) <= r["loop"], (sum(seconds.values()), r["loop"])


def test_device_neighbour_list_equals_brute_force():
    r = case("neighbours")
    assert r["entries"] > 60, "the case must have neighbours to compare"
    assert r["equal"] and r["sorted_rows"] and r["mirrors"]


@pytest.mark.parametrize("kernel", ["two_pass", "gather"])
def test_cuda_float64_agrees_with_cpu(compare, kernel, report):
    r = compare[kernel]
    assert compare["builds"] >= 2 and compare["contacts"] > 0, "the case must rebuild and touch"
    assert r["ids"]
    for k in ("x", "v", "omega", "force"):
        report(f"cuda {kernel} float64 against cpu: {k} (rel. to max)", r[k], 0.0, 1e-9)
        assert r[k] <= 1e-9, (k, r[k])


def test_cuda_float32_error_within_float32_precision(compare, report):
    r = compare["float32"]
    assert r["ids"]
    assert r["x"] <= 1e-5
    for k in ("v", "omega", "force"):
        assert r[k] <= 1e-2, (k, r[k])
    for k in ("x", "v", "omega", "force"):
        report(f"cuda float32 against cpu float64: {k} (rel. to max)", r[k], 0.0,
               1e-5 if k == "x" else 1e-2)
        # the two backends' float32 runs share their error to within the same bounds
        assert abs(r[k] - compare["cpu_float32"][k]) <= (1e-5 if k == "x" else 1e-2)


def test_checkpoint_and_resume_on_the_gpu_are_exact(tmp_path):
    """A GPU run checkpointed halfway and resumed on the GPU ends where the uninterrupted GPU
    run ends, bit for bit: the checkpoint takes the state from the device, the resumed run
    puts it back (same device, same kernels, same order of operations)."""
    pytest.importorskip("numba.cuda")
    import yaml

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "mpi"))
    from mpirun import last_snapshot

    sys.path.insert(0, str(CASES.parent))
    from cases import scene

    d = scene()
    d["time"] = {"dt": 2e-5, "steps": 30}
    d["output"] = {"snapshots": {"every": 30}, "checkpoints": {"every": 15}}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(d))

    def demflow(*args):
        res = subprocess.run([sys.executable, "-m", "demflow", *map(str, args), "--device",
                              "cuda", "--quiet"], env=gpu_env(), capture_output=True,
                             text=True, timeout=600)
        assert res.returncode == 0, res.stderr[-3000:]

    demflow("run", path, "--out", tmp_path / "whole")
    demflow("run", path, "--out", tmp_path / "half", "--steps", 15)
    demflow("resume", tmp_path / "half" / "ckpt" / "step_0000000015.h5")
    (a, sa), (b, sb) = last_snapshot(tmp_path / "whole"), last_snapshot(tmp_path / "half")
    assert sa["step"] == sb["step"] == 30
    for k in ("id", "x", "v", "omega"):
        assert a[k].tobytes() == b[k].tobytes(), k


def test_device_rows_match_the_host_rows():
    """Migration and the ghost rebuild work on a GPU rank's rows where they live; each
    operation must leave exactly (bit for bit) what the host operation leaves, also where
    a resize or a compaction (a migration sending no row) works in place, in the room a
    reallocation left (which both backends did, as the storage they kept shows)."""
    res = case("rows")
    assert res["pack"]
    # some rows touch the floor, most do not: both kinds of flag are compared
    assert 0 < res["flags"][0] < res["flags"][1] and res["flags_equal"], res["flags"]
    assert res["springs"] > 0 and res["springs_equal"]
    assert res["sizes"][:2] == res["sizes"][2:]
    assert all(res["arrays_equal"].values()), res["arrays_equal"]
    assert res["in_place"] == [True, True], res["in_place"]


def test_device_ghost_selection_equals_the_host_selection():
    """A GPU rank chooses its ghosts on the device, so that only the chosen rows' indices
    cross: the same rows, order and image shifts as the host's selection, box by box, for
    float64 and float32 positions, open and periodic; the owned bounds to the bit. Random
    positions do not lie within rounding of the 4 mm halo, where a contracted multiply-add
    could flip a point (and where it would enter no pair)."""
    r = case("ghost_selection")
    assert all(r["equal"].values()), r["equal"]
    for key, counts in r["chosen"].items():
        # boxes 3 and 4 far off or empty: none; the others take part of the 120 points;
        # box 0 is the rank's own: its images only; periodic images add rows to box 2
        assert counts[3] == counts[4] == 0, (key, counts)
        assert 0 < counts[1] < 120 and 0 < counts[5] < 120, (key, counts)
    for precision in ("float64", "float32"):
        open_, periodic = r["chosen"][precision + " open"], r["chosen"][precision + " periodic"]
        assert open_[0] == 0 < periodic[0], (open_, periodic)
        assert 0 < open_[2] < periodic[2], (open_, periodic)


def test_device_mesh_candidates_equal_the_host_candidates():
    """A list build's candidate triangles found on the device (the CPU's grid and row
    function): the host's lists exactly (the same triangles, in ascending id), for a mesh at
    rest and one that turned about a tilted axis and drifted, for float64 and float32
    positions; a rounding difference could only flip a triangle at exactly R + skin, which
    random centres do not meet."""
    r = case("mesh_candidates")
    assert all(r["equal"].values()), r["equal"]
    assert r["drum_entries"] > 100 and r["plate_entries"] > 100, r
    assert r["none"] == [0]


def test_cuda_walls_agree_with_cpu(report):
    """Moving planes, a turning cylinder and a moving mesh: the CUDA wall kernel (the same
    wall row as the CPU's) gives the CPU's trajectory, wall loads and mesh history to
    rounding (float64; 1e-9 of the largest value, as for the pair kernels)."""
    r = case("walls")
    assert r["ids"] and r["builds"] >= 2
    assert all(t > 0 for t in r["touched"]), "every kind of wall must be touched"
    for k in ("x", "v", "omega", "force", "mesh_hist", "loads"):
        report(f"cuda walls against cpu: {k} (rel. to max)", r[k], 0.0, 1e-9)
        assert 0.0 <= r[k] <= 1e-9, (k, r[k])


def test_cuda_periodic_agrees_with_cpu(report):
    """Periodic along x and y on one GPU rank: the device refreshes its own images (shifted
    by the period), wraps at rebuilds and drifts on the periodic quantum, and gives the
    CPU's trajectory to rounding (float64; 1e-9 of the largest value)."""
    r = case("periodic")
    assert r["ids"] and r["builds"] >= 2 and r["ghosts"] > 0
    assert r["crossed"] > 0, "some sphere must cross a periodic face"
    for k in ("x", "v", "omega", "force"):
        report(f"cuda periodic against cpu: {k} (rel. to max)", r[k], 0.0, 1e-9)
        assert 0.0 <= r[k] <= 1e-9, (k, r[k])


def test_cuda_flows_agree_with_cpu(report):
    """Insertion and outlets on one GPU rank: the same spheres inserted and removed (ids,
    counts and masses exactly equal: both use the same candidates and the same row test),
    the CPU's trajectories to rounding (float64; 1e-9 of the largest value), and the state
    downloaded only at the steps that insert or remove, not at every step."""
    r = case("flows")
    t = r["totals"]
    assert r["ids"] and r["totals_equal"], r
    assert t["inserted"] > 0 and t["removed"] > 0, t
    # 40 steps, an insertion every 5 (8) and the removal steps (at most one per removal)
    assert r["downloads"] <= 8 + t["removed"] < 40, r
    for k in ("x", "v", "omega", "force"):
        report(f"cuda flows against cpu: {k} (rel. to max)", r[k], 0.0, 1e-9)
        assert 0.0 <= r[k] <= 1e-9, (k, r[k])
