"""Resume a run from a checkpoint, on the same or another number of ranks.

The checkpoint's particles become the initial state; they are partitioned by RCB (with the
saved rank weights when the rank count matches), the neighbour list is rebuilt and the
contact history remapped onto it, and the saved forces are kept, so that the run continues
bit for bit as if it had never stopped (CPU backend).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .build import Simulation, build
from .config import parse_scene
from .errors import ConfigError
from .io.checkpoint import read_checkpoint
from .parallel.migrate import HISTORY_WIDTH, history_as_list
from .stages.flows import FlowState
from .scenes import InitialParticles


def run_folder_of(path, ck) -> Path:
    """Where a resumed run writes by default: the run folder that holds the checkpoint in its
    ``ckpt/``, when that folder's run.json names the checkpoint's run."""
    from .io.run_folder import CKPT_DIR, read_run_file

    here = Path(path).resolve().parent
    owner = read_run_file(here.parent) if here.name == CKPT_DIR else None
    if owner is not None and ck.run_id and owner.get("run_id") == ck.run_id:
        return here.parent
    raise ConfigError(f"{path}: this checkpoint does not lie in the ckpt/ folder of its own run "
                      f"(no run.json of run {ck.run_id[:8] or '?'} beside it); say where the "
                      f"resumed run writes with --out")


def _resumed_weights(scene, ck, size):
    """The checkpoint's rank weights where the rank count matches. Weights of 0 (the ranks
    left empty by fastest_alone: take or try) are kept only where the scene still asks for
    it, which the resumed balancer then continues (DecideRepartition.setup); else the ranks
    start equal, since a weight of 0 never grows back."""
    if size != ck.n_ranks:
        return None
    w = np.asarray(ck.weights, dtype=np.float64)
    if (w > 0).all() or scene.parallel.repartition.may_take:
        return w
    return None


def check_state(path, ck, scene) -> None:
    """Refuse particle data that no run of ``scene`` could have written (ConfigError naming
    the file and the dataset)."""
    from .physics import needs_history
    from .geometry.walls import MESH_SLOTS

    P = ck.particles
    n = P["id"].shape[0]

    def refuse(name, what, rows):
        k = int(np.nonzero(rows)[0][0])
        raise ConfigError(f"{path}: dataset '{name}': {what} (row {k}, particle id "
                          f"{int(P['id'][k])}); the file is damaged")

    ids = P["id"]
    # ascending ids; with insertion and outlets they need not be 0 .. N-1
    if n and (ids[0] < 0 or not (np.diff(ids) > 0).all()):
        raise ConfigError(f"{path}: dataset 'particles/id': particle ids are not distinct, "
                          f"ascending and >= 0: the file is corrupted")
    flows = ck.flows is not None
    if n == 0 and not any(src.insert is not None for src in scene.particles):
        raise ConfigError(f"{path}: the checkpoint holds no particle")
    if n and not flows and not np.array_equal(ids, np.arange(n)):
        raise ConfigError(f"{path}: dataset 'particles/id': particle ids are not 0 .. N-1 in "
                          f"order: the file is corrupted")
    if flows and n and ids[-1] >= ck.flows["next_gid"]:
        raise ConfigError(f"{path}: particle id {int(ids[-1])} is not below the next id "
                          f"{ck.flows['next_gid']} of attribute 'flows': the file is damaged")
    n_mat = len(scene.materials)
    bad = (P["material"] < 0) | (P["material"] >= n_mat)
    if bad.any():
        refuse("particles/material", f"a material index outside 0 .. {n_mat - 1}", bad)
    bad = ~(P["radius"] > 0.0)
    if bad.any():
        refuse("particles/radius", "a radius that is not > 0 m", bad)
    lo, hi = np.array(scene.domain.lo), np.array(scene.domain.hi)
    # along a periodic axis a position may lie outside until the next rebuild wraps it
    lo[list(scene.domain.periodic_axes)] = -np.inf
    hi[list(scene.domain.periodic_axes)] = np.inf
    bad = ((P["x"] < lo) | (P["x"] > hi)).any(axis=1)
    if bad.any():
        refuse("particles/x", f"a position outside the scene's domain [{list(lo)}, {list(hi)}]",
               bad)
    bad = (P["fixed"] != 0) & (P["fixed"] != 1)
    if bad.any():
        refuse("particles/fixed", "a value other than 0 and 1", bad)
    bad = (P["fixed"] == 1) & ((P["v"] != 0).any(axis=1) | (P["omega"] != 0).any(axis=1))
    if bad.any():
        refuse("particles/fixed", "a fixed particle that moves", bad)
    walls = scene.n_analytic_walls if needs_history(scene) else 0
    if P["wall_spring"].shape[1] != walls:
        raise ConfigError(f"{path}: dataset 'particles/wall_spring' has "
                          f"{P['wall_spring'].shape[1]} wall slots; the scene needs {walls}")
    slots = MESH_SLOTS if scene.walls.meshes else 0
    for name in ("mesh_hist", "mesh_tag"):
        if P[name].shape[1] != slots:
            raise ConfigError(f"{path}: dataset 'particles/{name}' has {P[name].shape[1]} mesh "
                              f"contact slots; the scene needs {slots}")
    bad = (P["mesh_tag"] < 0).any(axis=1) | (P["mesh_tag"] > len(scene.walls.meshes)).any(axis=1)
    if bad.any():
        refuse("particles/mesh_tag", "a mesh index outside the scene's meshes", bad)
    if ck.meshes and len(ck.meshes) != len(scene.walls.meshes):
        raise ConfigError(f"{path}: the file stores {len(ck.meshes)} meshes; its scene has "
                          f"{len(scene.walls.meshes)}: the file is damaged")
    owner, partner, _ = ck.contacts
    for name, ids in (("contacts/owner", owner), ("contacts/partner", partner)):
        bad = (ids < 0) | (ids >= n)
        if bad.any():
            k = int(np.nonzero(bad)[0][0])
            raise ConfigError(f"{path}: dataset '{name}': particle id {int(ids[k])} (entry {k}) "
                              f"does not exist (ids are 0 .. {n - 1}); the file is damaged")
    bad = owner == partner
    if bad.any():
        k = int(np.nonzero(bad)[0][0])
        raise ConfigError(f"{path}: dataset 'contacts/partner': entry {k} pairs particle "
                          f"{int(owner[k])} with itself; the file is damaged")
    if not np.isclose(ck.time, ck.step * ck.dt, rtol=1e-9, atol=0.0):
        raise ConfigError(f"{path}: attribute 'time' = {ck.time!r} s does not match step "
                          f"{ck.step} x dt {ck.dt!r} s; the file is damaged")


def resume(path, comm=None, out_dir=None, steps: int | None = None, device=None,
           checkpoint=None) -> Simulation:
    """The simulation of checkpoint ``path`` (already read: ``checkpoint``), ready to run."""
    ck = read_checkpoint(path) if checkpoint is None else checkpoint
    scene = parse_scene(ck.scene_text, f"{path} (its scene)")
    check_state(path, ck, scene)
    P = ck.particles
    n = P["id"].shape[0]
    init = InitialParticles(P["x"].astype(np.float64), P["v"].astype(np.float64),
                            P["omega"].astype(np.float64), P["radius"].astype(np.float64),
                            P["material"].astype(np.int64), np.zeros(n, np.int64),
                            np.arange(n), P["fixed"].astype(bool), P["id"].astype(np.int64))
    size = comm.size if comm is not None else 1
    out = Path(out_dir) if out_dir is not None else run_folder_of(path, ck)
    if isinstance(scene.time.dt, float) and scene.time.dt != ck.dt:
        raise ConfigError(f"{path}: the scene gives dt = {scene.time.dt!r} s but the "
                          f"checkpoint was written with dt = {ck.dt!r} s")
    sim = build(scene, ck.scene_text, ck.scene_path, out_dir=out, init=init, comm=comm,
                weights=_resumed_weights(scene, ck, size), device=device, dt=ck.dt,
                meshes=ck.meshes or None, resumed=True,
                flows=FlowState.from_dict(ck.flows) if ck.flows is not None else None)
    st, p, mine = sim.state, sim.state.particles, sim.mine
    st.step, st.time = ck.step, ck.time
    k = p.n_owned
    p.force[:k] = P["force"][mine]
    p.torque[:k] = P["torque"][mine]
    p.wall_spring[:k] = P["wall_spring"][mine]
    p.wall_touch[:k] = P["wall_touch"][mine]
    p.mesh_hist[:k] = P["mesh_hist"][mine]
    p.mesh_tag[:k] = P["mesh_tag"][mine]
    # the walls where they stand at the checkpoint's time (a function of time alone)
    sim.ctx.walls.pose(ck.time)
    sim.ctx.walls.mark_built()
    owner, partner, spring = ck.contacts
    keep = np.isin(owner, p.gid[:k])
    hist = np.zeros((int(keep.sum()), HISTORY_WIDTH))
    hist[:, 0], hist[:, 1], hist[:, 2:] = owner[keep], partner[keep], spring[keep]
    st.neighbours = history_as_list(p.gid[:p.n_owned], p.real, hist, sim.ctx.history,
                                    sim.ctx.skin)
    total = sim.steps
    sim.steps = max(total - ck.step, 0) if steps is None else steps
    sim.resumed = True
    sim.ctx.resumed = True
    sim.ctx.run_id = ck.run_id or sim.ctx.run_id
    sim.ctx.resumed_from = Path(path).resolve()
    return sim
