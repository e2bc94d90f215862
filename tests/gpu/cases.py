"""GPU backend cases, run in a child process so that the CUDA target (or numba's CUDA
simulator, ``NUMBA_ENABLE_CUDASIM=1``, which numba reads at import) is chosen before numba
loads. Each case prints one JSON object; ``test_cuda_backend.py`` asserts on it.

    python tests/gpu/cases.py compare|scan|coincident|neighbours|rows|ghost_selection|walls|periodic|flows|stage_times|shared
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from helpers import make_sim, scene_dict  # noqa: E402

STEPS = 40


def scene(kernel="two_pass", precision="float64", cells=(4, 4, 3)):
    """Frictional, rolling-resistant spheres in a closed box under gravity: every kernel and
    the contact history are exercised, and the list is rebuilt during the run."""
    return scene_dict(
        domain={"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.04]},
        materials={"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
        contact={"restitution": 0.5, "friction": 0.5, "rolling_friction": 0.02},
        walls={"box": True}, gravity=[0, 0, -9.81], precision=precision,
        time={"dt": 2e-5, "steps": STEPS}, neighbour={"skin": 0.0005, "kernel": kernel},
        particles=[{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.03]},
                                "cells": list(cells), "diameter_fraction": 0.98,
                                "speed": [0.2, 0.5], "seed": 3, "material": "m"}}])


def run(d, device):
    sim = make_sim(d, device=device)
    sim.run(STEPS)
    out = {k: v.astype(np.float64) for k, v in sim.owned_sorted().items()}
    out["builds"] = sim.state.n_builds
    nl = sim.state.neighbours
    out["contacts"] = int(nl.touching.sum())
    return out


def case_compare():
    from demflow.stages.neighbours import ContactSearch

    ref = run(scene(), "cpu")
    res = {"builds": ref["builds"], "contacts": ref["contacts"]}
    sort_every = ContactSearch.SORT_EVERY
    for label, kernel, precision in (("two_pass", "two_pass", "float64"),
                                     ("gather", "gather", "float64"),
                                     ("float32", "two_pass", "float32")):
        # two_pass: the rows sorted again at every build (the history remapped through the
        # permutation); the others keep their order after the first build's sort, as
        # SORT_EVERY does in runs of fewer steps than it
        ContactSearch.SORT_EVERY = 1 if label == "two_pass" else sort_every
        got = run(scene(kernel, precision), "cuda")
        res[label] = {k: float(np.abs(got[k] - ref[k]).max() / np.abs(ref[k]).max())
                      for k in ("x", "v", "omega", "force")}
        res[label]["ids"] = bool(np.array_equal(got["gid"], ref["gid"]))
        res[label]["contacts"] = got["contacts"]
    cpu32 = run(scene("two_pass", "float32"), "cpu")
    res["cpu_float32"] = {k: float(np.abs(cpu32[k] - ref[k]).max() / np.abs(ref[k]).max())
                          for k in ("x", "v", "omega", "force")}
    return res


def wall_scene(mesh_file):
    """72 spheres thrown at 0.3-0.8 m/s onto a moving mesh belt inside a turning drum with
    turning end plates: plane, cylinder and triangle contacts, each moving, from the start."""
    turning = {"rpm": 120, "axis": [0, 1, 0], "origin": [0, 0, 0]}
    d = scene()
    d.update(domain={"lo": [-0.03, -0.03, -0.03], "hi": [0.03, 0.03, 0.03]},
             walls={"cylinders": [{"point": [0, 0, 0], "axis": [0, 1, 0], "radius": 0.01837,
                                   "motion": {"rpm": 120}}],
                    "planes": [{"point": [0, -0.0081, 0], "normal": [0, 1, 0],
                                "motion": turning},
                               {"point": [0, 0.0081, 0], "normal": [0, -1, 0],
                                "motion": turning}],
                    "meshes": [{"file": mesh_file, "translate": [0, 0, -0.015],
                                "motion": {"velocity": [0.05, 0, 0]}}]})
    d["particles"][0]["lattice"].update(
        region={"lo": [-0.012, -0.008, -0.015], "hi": [0.012, 0.008, -0.003]},
        cells=[6, 4, 3])
    return d


def case_walls():
    """Moving planes, cylinders and meshes: the CUDA wall kernel against the CPU's, with the
    wall loads (taken from the device state) and the mesh contact history."""
    import tempfile

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "geometry"))
    from meshes import square, write_stl

    from demflow.diagnostics import wall_loads
    from helpers import steps

    def loads(sim):
        if sim.state.device is not None:
            sim.state.device.download(sim.state)
        return wall_loads(sim.state, sim.ctx)

    with tempfile.TemporaryDirectory() as tmp:
        belt = write_stl(Path(tmp) / "belt.stl", square(0.012))
        out = {}
        for device in ("cpu", "cuda"):
            sim = make_sim(wall_scene(belt), device=device)
            history = np.array(steps(sim, STEPS, loads))      # (steps, walls, 6)
            got = {k: v.astype(np.float64) for k, v in sim.owned_sorted().items()}
            p = sim.state.particles
            order = np.argsort(p.gid[:p.n_owned])
            got["mesh_hist"] = p.mesh_hist[:p.n_owned][order].astype(np.float64)
            got["loads"] = history
            got["builds"] = sim.state.n_builds
            out[device] = got
    ref, dev = out["cpu"], out["cuda"]
    # the steps at which each wall (plane, plane, cylinder, mesh) carried a load
    res = {"builds": ref["builds"],
           "touched": [int(np.count_nonzero(np.abs(ref["loads"][:, q, :3]).sum(axis=1)))
                       for q in range(4)]}
    for k in ("x", "v", "omega", "force", "mesh_hist", "loads"):
        scale = np.abs(ref[k]).max()
        res[k] = float(np.abs(dev[k] - ref[k]).max() / scale) if scale > 0 else -1.0
    res["ids"] = bool(np.array_equal(ref["gid"], dev["gid"]))
    return res


def case_periodic():
    """A frictional bed periodic along x and y on a rough base of fixed spheres, gravity
    tilted along x: images, their refresh on the device, wrapping at rebuilds, the drift on
    the quantum and fixed partners, with one GPU rank (which sends its images to itself)
    against the CPU."""
    d = scene()
    d.update(domain={"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.04], "periodic": ["x", "y"]},
             gravity=[4.3, 0.0, -8.8])
    bed = d["particles"][0]["lattice"]
    bed.update(speed=[1.0, 2.0], region={"lo": [0, 0, 0.0101], "hi": [0.04, 0.04, 0.0301]},
               cells=[4, 4, 2])
    d["particles"].insert(0, {"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.01]},
                                          "cells": [4, 4, 1], "diameter_fraction": 1.0,
                                          "material": "m"}, "fixed": True})
    out = {}
    for device in ("cpu", "cuda"):
        sim = make_sim(d, device=device)
        p = sim.state.particles
        # a row of spheres 0.1 mm short of the face x = 0.04 m: they cross it in the run
        p.x[:p.n_owned, 0] += 0.0049
        sim.ctx.periodic.snap(p.x, p.n_owned)
        p.x_ref[:] = p.x
        start = sim.owned_sorted()["x"]
        sim.run(STEPS)
        got = {k: v.astype(np.float64) for k, v in sim.owned_sorted().items()}
        got["builds"] = sim.state.n_builds
        got["ghosts"] = int(sim.state.particles.n_ghost)
        got["crossed"] = int((np.abs(got["x"] - start) > 0.02).any(axis=1).sum())
        out[device] = got
    ref, dev = out["cpu"], out["cuda"]
    res = {k: ref[k] for k in ("builds", "ghosts", "crossed")}
    for k in ("x", "v", "omega", "force"):
        res[k] = float(np.abs(dev[k] - ref[k]).max() / np.abs(ref[k]).max())
    res["ids"] = bool(np.array_equal(ref["gid"], dev["gid"]))
    return res


def flow_scene():
    """A bed of 32 spheres, and an insertion source above it that adds 4 spheres every 5
    steps (radii 0.8-1.2 mm, falling at 10 m/s) until 40; an outlet box between the two
    takes the falling spheres (an open face x-hi is declared too). One thermo line, at the
    end: each thermo line reads the state on the host."""
    d = scene()
    d["walls"] = {"box": True}
    d["outlets"] = {"faces": ["x-hi"],
                    "regions": [{"box": {"lo": [0.0, 0.0, 0.018], "hi": [0.04, 0.04, 0.026]}}]}
    d["output"] = {"thermo": STEPS}
    bed = d["particles"][0]["lattice"]
    bed.update(region={"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.015]}, cells=[4, 4, 2],
               diameter_fraction=0.9, speed=[1.0, 2.0])
    d["particles"].append({"insert": {
        "region": {"box": {"lo": [0.004, 0.004, 0.027], "hi": [0.036, 0.036, 0.035]}},
        "rate": 40000.0, "count": 40, "interval": 1.0e-4, "velocity": [0.0, 0.0, -10.0],
        "radius": {"kind": "uniform", "min": 0.0008, "max": 0.0012}, "material": "m",
        "seed": 4}})
    return d


def case_flows():
    """Insertion and outlets on one GPU rank against the CPU: the same spheres inserted and
    removed at the same steps (ids, counts, masses), the same trajectories to rounding, and
    the state crossing to the host only at the steps that insert or remove."""
    out = {}
    for device in ("cpu", "cuda"):
        sim = make_sim(flow_scene(), device=device)
        sim.run(STEPS)
        got = {k: v.astype(np.float64) for k, v in sim.owned_sorted().items()}
        got["totals"] = sim.ctx.flows.totals(sim.ctx.scene)
        got["downloads"] = sim.state.device.downloads if sim.state.device is not None else 0
        out[device] = got
    ref, dev = out["cpu"], out["cuda"]
    res = {"totals": ref["totals"], "totals_equal": ref["totals"] == dev["totals"],
           "n": int(len(ref["gid"])), "downloads": dev["downloads"],
           "ids": bool(np.array_equal(ref["gid"], dev["gid"]))}
    for k in ("x", "v", "omega", "force"):
        res[k] = float(np.abs(dev[k] - ref[k]).max() / np.abs(ref[k]).max())
    return res


def case_scan():
    from numba import cuda

    from demflow.kernels.cuda import SCAN_BLOCK, exclusive_scan

    rng = np.random.default_rng(1)
    sizes = [0, 1, SCAN_BLOCK - 1, SCAN_BLOCK, SCAN_BLOCK + 1, 3 * SCAN_BLOCK + 7]
    ok = {}
    for n in sizes:
        a = rng.integers(0, 40, size=max(n, 1)).astype(np.int64)
        got = exclusive_scan(cuda.to_device(a), n).copy_to_host()
        want = np.concatenate([[0], np.cumsum(a[:n])])
        ok[str(n)] = bool(np.array_equal(got, want))
    return ok


def case_coincident():
    """Two coincident centres on a GPU rank: the contact kernel's status is read behind the
    step's later kernels (DeviceMirror.read_status_later), yet the run stops in that step
    with the CPU backend's error, before its thermo line (thermo every step), with finite
    forces and velocities."""
    from demflow.errors import PhysicsError
    from helpers import particle, steps

    sim = make_sim(scene_dict(output={"thermo": 1},
                              particles=[{"list": [particle((-0.1, 0, 0), 0.05),
                                                   particle((0.1, 0, 0), 0.05)]}]),
                   device="cuda")
    lines = []
    steps(sim, 1)
    sim.ctx.echo = lines.append
    state, d = sim.state, sim.state.device
    sim.pipeline.sync_host(state)
    p = state.particles
    p.x[1] = p.x[0]
    d.upload(state)
    out = {"raised": False}
    try:
        steps(sim, 1)
    except PhysicsError as exc:
        out.update(raised=True, message=str(exc))
    sim.pipeline.sync_host(state)
    out["step"] = state.step
    out["thermo_lines"] = [ln for ln in lines if ln.split()[1:2] == [str(state.step)]]
    out["finite"] = bool(np.isfinite(p.force[:2]).all() and np.isfinite(p.v[:2]).all())
    out["status_due"] = d.status_due is not None
    return out


def case_thermo():
    """A thermo line's terms computed on the device (CudaThermo) against the host's, on one
    state (a frictional bed in contact after STEPS steps on the GPU): the energies to
    rounding, the contacts and the largest overlap."""
    sim = make_sim(scene(), device="cuda")
    sim.run(STEPS)                   # ends with the host arrays current
    state, ctx = sim.state, sim.ctx
    thermo = sim.pipeline["thermo"]
    host = thermo.local_terms(state, ctx)
    state.device.device_dirty = True     # the device holds the same state: its own terms
    dev = thermo.local_terms(state, ctx)
    return {"host": list(host), "device": list(dev), "stage": type(thermo).__name__}


def case_warm():
    """After the set-up on a GPU rank: whether each kernel of the time loop that the priming
    force evaluation does not launch is compiled already (on a GPU; the simulator compiles
    nothing), and whether warming every stage again leaves every device array unchanged."""
    from numba.core import config

    from demflow.kernels import cuda as k

    sim = make_sim(scene(), device="cuda")
    sim.start(STEPS)
    d = sim.state.device
    before = {name: a.copy_to_host() for name, a in d.arrays.items()}
    for s in sim.pipeline.stages:
        s.warm_device(sim.state, sim.ctx)
    same = all(bool(np.array_equal(a.copy_to_host(), before[name], equal_nan=True))
               for name, a in d.arrays.items())
    loop_kernels = ("verlet_first", "verlet_final", "guard_scan", "thermo_rows")
    compiled = None if config.ENABLE_CUDASIM else \
        {name: len(getattr(k, name).overloads) > 0 for name in loop_kernels}
    return {"unchanged": same, "compiled": compiled,
            "stages": [type(s).__name__ for s in sim.pipeline.stages]}


def case_stage_times():
    """The timers of a GPU run: each device stage's calls and seconds (booked from CUDA
    events on a GPU, from the host clock under the simulator) beside the loop's."""
    sim = make_sim(scene(), device="cuda")
    sim.run(STEPS)
    t = sim.ctx.timers
    device_keys = [s.key for s in sim.pipeline.stages if getattr(s, "on_device", False)]
    return {"steps": STEPS, "builds": sim.state.n_builds, "loop": t.seconds["loop"],
            "device_keys": device_keys,
            "calls": {k: t.calls[k] for k in device_keys},
            "seconds": {k: t.seconds[k] for k in device_keys}}


def case_reductions():
    """The kernels that reduce over particles (a tree in shared memory, then one atomic per
    block, or one value per block that the host reduces) against numpy: the bounds of the
    positions, the largest squared drift of the first Verlet half, for sizes around the
    block size (a partial last block)."""
    from numba import cuda

    from demflow.kernels import cuda as k

    rng = np.random.default_rng(3)
    res = {}
    for n in (1, k.THREADS - 1, k.THREADS, 2 * k.THREADS + 5):
        x = rng.uniform(-2.0, 3.0, size=(n, 3))
        box = cuda.to_device(np.array([np.inf] * 3 + [-np.inf] * 3))
        k.bounds[k.blocks(n), k.THREADS](n, cuda.to_device(x), box)
        want = np.concatenate([x.min(axis=0), x.max(axis=0)])
        res[f"bounds {n}"] = bool(np.array_equal(box.copy_to_host(), want))
        # v = F = 0, so that x stays put and the drift is x - x_ref exactly
        x_ref = x + rng.uniform(-0.1, 0.1, size=(n, 3))
        zeros = np.zeros((n, 3))
        moved = cuda.to_device(np.full(k.blocks(n), -1.0))
        k.verlet_first[k.blocks(n), k.THREADS](
            n, cuda.to_device(x), cuda.to_device(zeros), cuda.to_device(zeros),
            cuda.to_device(zeros), cuda.to_device(zeros), cuda.to_device(np.ones(n)),
            cuda.to_device(np.ones(n)), 1e-3, True, cuda.to_device(x_ref),
            cuda.to_device(np.zeros(3)), moved)
        e = x - x_ref
        d2 = (e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1]) + e[:, 2] * e[:, 2]
        res[f"drift {n}"] = bool(abs(moved.copy_to_host().max() - d2.max()) <= 1e-15 * d2.max())
    return res


# numba.cuda, bound by case_shared (numba is imported inside the cases, after the environment
# is set); a kernel must reach it as a module global, which the simulator swaps for its own
cuda = None


def _block_sum(out):
    """out[block, t] = the sum of the thread indices 0 .. 31 that the block's threads wrote
    to one shared array."""
    buf = cuda.shared.array(32, np.int64)
    t = cuda.threadIdx.x
    buf[t] = t
    cuda.syncthreads()
    s = 0
    for j in range(32):
        s += buf[j]
    out[cuda.blockIdx.x, t] = s


def case_shared():
    """Under the simulator (demflow.kernels.cudasim): every thread of a block sees the same
    shared array, with the interpreter switching threads every microsecond (the simulator's
    own look-up, unlocked, gave two arrays in two of three runs of 60 launches so); the
    switch interval that demflow sets. On a real GPU only the sums are checked."""
    import importlib

    from numba import config
    from numba import cuda as numba_cuda

    from demflow.kernels import cudasim

    importlib.import_module("demflow.kernels.cuda")     # applies cudasim under the simulator
    global cuda
    cuda = numba_cuda
    block_sum = cuda.jit(_block_sum)
    res = {"simulator": bool(config.ENABLE_CUDASIM), "interval": sys.getswitchinterval()}
    if config.ENABLE_CUDASIM:
        from numba.cuda.simulator.kernelapi import FakeCUDAShared

        res["locked"] = FakeCUDAShared.array.__module__ == cudasim.__name__
        sys.setswitchinterval(1e-6)
    out = np.zeros((4, 32), np.int64)
    wrong = 0
    for _ in range(200):
        block_sum[4, 32](out)
        wrong += int((out != 31 * 32 // 2).sum())
    res["wrong"] = wrong
    res["expected_interval"] = cudasim.SWITCH_INTERVAL
    return res


def case_mesh_candidates():
    """The device's candidate triangles (``DeviceMeshSearch``) against the host's, for a mesh
    at rest beside one that has turned and moved, at two poses of one grid, for float64 and
    float32 centres; and the host's against brute force."""
    from numba import cuda

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "kernels"))
    from test_mesh_search import brute_force, centres_around, resting_and_moving_meshes

    from demflow.stages.cuda import DeviceMeshSearch

    mesh = resting_and_moving_meshes()
    n = 1500
    x, radius = centres_around(n)
    reach = 0.002
    pad = float(radius.max()) + reach
    search = DeviceMeshSearch()
    res = {"equal": {}, "entries": {}, "drum_entries": 0, "plate_entries": 0}
    for t in (0.37, 0.87):
        mesh.pose(t)
        tri_f = cuda.to_device(mesh.tri_f)
        for real in (np.float64, np.float32):
            xs, rs = x.astype(real), radius.astype(real)
            want_off, want = mesh.candidates(n, xs, rs, reach, pad)
            off, got = search.candidates(mesh, n, cuda.to_device(xs), cuda.to_device(rs), reach,
                                         pad, tri_f)
            off = off.copy_to_host()
            got = got.copy_to_host()[:off[-1]]
            key = f"t={t} {real.__name__}"
            res["equal"][key] = bool(np.array_equal(off, want_off) and np.array_equal(got, want))
            res["entries"][key] = int(want_off[-1])
        rows = [want[want_off[i]:want_off[i + 1]].tolist() for i in range(n)]
        res["equal"][f"t={t} host, brute force"] = rows == brute_force(mesh, x, radius, reach)
        res["drum_entries"] += int(np.count_nonzero(want >= mesh.counts[0]))
        res["plate_entries"] += int(np.count_nonzero(want < mesh.counts[0]))
    # no rows: empty offsets, no launch
    off, _ = search.candidates(mesh, 0, cuda.to_device(x[:0]), cuda.to_device(radius[:0]),
                               reach, pad, tri_f)
    res["none"] = off.copy_to_host().tolist()
    return res


def case_neighbours():
    """The device neighbour list of a polydisperse packing against brute force."""
    from demflow.kernels.cells import brute_force_neighbours

    d = scene(cells=(5, 4, 3))
    d["particles"][0]["lattice"]["diameter_fraction"] = 1.0
    rng = np.random.default_rng(7)
    sim = make_sim(d, device="cuda")
    p = sim.state.particles
    p.radius[:] *= rng.uniform(0.9, 1.0, size=p.n_owned)
    p.set_mass_properties(sim.ctx.tables.density)
    sim.start(1)                     # uploads, builds the list on the device
    sim.state.device.download(sim.state)
    p, nl = sim.state.particles, sim.state.neighbours
    ref = brute_force_neighbours(p.x, p.radius, sim.ctx.skin, p.gid)
    rows = [[int(g) for g in nl.nbr_gid[nl.offsets[i]:nl.offsets[i + 1]]] for i in range(p.n_owned)]
    mirrors_ok = all(nl.nbr[nl.mirror[k]] == i for i in range(p.n_owned)
                     for k in range(nl.offsets[i], nl.offsets[i + 1]))
    return {"equal": rows == ref, "entries": int(nl.offsets[-1]), "mirrors": bool(mirrors_ok),
            "sorted_rows": all(r == sorted(r) for r in rows)}


def case_rows():
    """The row operations of a GPU rank (``DeviceRows``) against those of the host
    ``Particles`` on the same state: packed bytes, stored springs, compaction with arrivals,
    and a resize for ghosts with their rows unpacked."""
    import copy

    from demflow.device import DeviceRows
    from demflow.parallel.migrate import stored_springs
    from demflow.state import Particles

    sim = make_sim(scene(), device="cuda")
    sim.run(STEPS)                   # contacts, hence stored springs, and a rebuilt list
    state, d = sim.state, sim.state.device
    d.download(state)
    host = copy.deepcopy(state.particles)
    dev = DeviceRows(d, state.particles)
    n = host.n_owned
    rng = np.random.default_rng(5)
    res = {}
    rows = rng.permutation(n)[: n // 3]
    res["pack"] = bool(np.array_equal(dev.pack(rows, Particles.MIGRATING).view(np.int64),
                                      host.pack(rows, Particles.MIGRATING).view(np.int64)))
    want, got = stored_springs(state.neighbours), d.stored_springs()
    res["springs"] = len(want[0])
    res["springs_equal"] = all(bool(np.array_equal(a, b)) for a, b in zip(want, got))
    contact = Particles.CONTACT_STATE
    flags = host.rows_with_bits(rows, contact)
    res["flags"] = [int(flags.sum()), len(rows)]
    res["flags_equal"] = bool(np.array_equal(dev.rows_with_bits(rows, contact), flags))
    arrivals = host.pack(rng.permutation(n)[:7], Particles.MIGRATING_DENSE)
    touched = rows[flags][:5]
    states = host.pack(touched, contact)
    keep = np.sort(rng.permutation(n)[: n // 2])
    for r in (host, dev):
        r.compact(keep, len(keep) + 7)
        r.unpack_into(arrivals, len(keep), Particles.MIGRATING_DENSE)
        # a migration's sparse contact states, into arrivals out of order
        r.unpack_at(states, len(keep) + np.array([6, 0, 3, 5, 1])[:len(states)], contact)
    ghosts = host.pack(rng.permutation(host.n_owned)[:5], Particles.GHOST_FULL)
    for r in (host, dev):
        r.resize(r.n_owned, 5)
        r.unpack_into(ghosts, r.n_owned, Particles.GHOST_FULL)
    # in place from here on, in the room the resize left: fewer ghosts; a migration where
    # this rank sends nothing (its rows a prefix) and takes 4 rows in; ghosts again
    x_store, d_store = host.x, d.storage["x"][1]
    fewer = host.pack(rng.permutation(host.n_owned)[:3], Particles.GHOST_FULL)
    arrivals = host.pack(rng.permutation(host.n_owned)[:4], Particles.MIGRATING)
    prefix = np.arange(host.n_owned - 2)
    for r in (host, dev):
        r.resize(r.n_owned, 3)
        r.unpack_into(fewer, r.n_owned, Particles.GHOST_FULL)
        r.compact(prefix, len(prefix) + 4)
        r.unpack_into(arrivals, len(prefix), Particles.MIGRATING)
        r.resize(r.n_owned, 6)
        r.unpack_into(ghosts[:5], r.n_owned, Particles.GHOST_FULL)
    res["in_place"] = [bool(np.shares_memory(x_store, host.x)),
                       d.storage["x"][1] is d_store]
    d.download(state)
    p = state.particles
    res["sizes"] = [p.n_owned, p.n_ghost, host.n_owned, host.n_ghost]
    res["arrays_equal"] = {k: bool(np.array_equal(getattr(p, k), getattr(host, k)))
                           for k in host.per_particle_arrays()}
    return res


def case_ghost_selection():
    """A GPU rank's ghost selection on the device (``DeviceRows.select_ghosts`` and
    ``owned_bounds``) against the host's (``select_ghosts`` on the same positions): the same
    rows for every box in the same order, with the same shifts, for float64 and float32
    positions, with and without periodic shifts; boxes that overlap the rank's particles,
    one beside them, one far off and one with no particle (infinite bounds). The rows live
    in device arrays as a GPU rank's mirror holds them (its ``arrays``, ``n_owned``) and 8
    ghost rows follow the owned ones, which the selection must not read."""
    from types import SimpleNamespace

    from numba import cuda

    from demflow import device
    from demflow.device import DeviceRows
    from demflow.parallel.ghosts import _bounds_of, select_ghosts

    res = {"equal": {}, "chosen": {}}
    n = 120
    for precision in ("float64", "float32"):
        rng = np.random.default_rng(11)
        x_all = (rng.random((n + 8, 3)) * 0.04).astype(precision)
        x_all[n:] = 1.0                         # ghosts, inside every box: never chosen
        mirror = SimpleNamespace(cuda=cuda, n_owned=n, arrays={"x": cuda.to_device(x_all)})
        rows = DeviceRows(mirror, SimpleNamespace(real=np.dtype(precision)))
        x = x_all[:n].astype(np.float64)
        own = _bounds_of(x)
        res["equal"][precision + " bounds"] = bool(np.array_equal(rows.owned_bounds(), own))
        boxes = np.array([own,                                    # this rank's (skipped)
                          [[0, 0, 0], [0.02, 0.04, 0.015]],       # over a quarter of them
                          [[0.0402, 0, 0], [1.1, 1.1, 1.1]],      # beside them, and the ghosts
                          [[0.5, 0.5, 0.5], [0.6, 0.6, 0.6]],     # far off
                          [[np.inf] * 3, [-np.inf] * 3],          # a rank with no particle
                          [[0.01, 0.01, 0.01], [0.03, 0.03, 0.02]]])
        period = np.diag([0.04, 0.04, 0.0])
        shifts = np.array([[0, 0, 0], period[0], period[0] + period[1]])
        for name, sh, entries in (("open", None, None), ("periodic", shifts, None),
                                  ("periodic, 2 pairs a chunk", shifts, 2 * n)):
            want = select_ghosts(x, boxes, 0, 0.004, sh)
            if entries is not None:         # the pairs taken two at a time, not all at once
                device.SELECTION_ENTRIES, whole = entries, device.SELECTION_ENTRIES
            got = rows.select_ghosts(boxes, 0, 0.004, sh)
            if entries is not None:
                device.SELECTION_ENTRIES = whole
            key = f"{precision} {name}"
            res["equal"][key] = all(
                a.dtype == b.dtype and np.array_equal(a, b)
                for part in (0, 1) for a, b in zip(want[part], got[part]))
            res["chosen"][key] = [len(s) for s in want[0]]
    return res


if __name__ == "__main__":
    print(json.dumps(globals()["case_" + sys.argv[1]]()))
