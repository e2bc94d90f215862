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
from .scenes import InitialParticles


def resume(path, comm=None, out_dir=None, steps: int | None = None, device=None) -> Simulation:
    ck = read_checkpoint(path)
    scene = parse_scene(ck.scene_text, f"{path} (its scene)")
    P = ck.particles
    ids = P["id"].astype(np.int64)
    if not np.array_equal(ids, np.arange(ids.shape[0])):
        raise ConfigError(f"{path}: particle ids are not 0 .. N-1 in order: the file is corrupted")
    n = ids.shape[0]
    init = InitialParticles(P["x"].astype(np.float64), P["v"].astype(np.float64),
                            P["omega"].astype(np.float64), P["radius"].astype(np.float64),
                            P["material"].astype(np.int64), np.zeros(n, np.int64),
                            np.arange(n))
    size = comm.size if comm is not None else 1
    out = Path(out_dir) if out_dir is not None else Path(path).resolve().parent.parent
    sim = build(scene, ck.scene_text, ck.scene_path, out_dir=out, init=init, comm=comm,
                weights=ck.weights if size == ck.n_ranks else None, device=device)
    if sim.state.dt != ck.dt:
        raise ConfigError(f"{path}: the scene gives dt = {sim.state.dt!r} s but the checkpoint "
                          f"was written with dt = {ck.dt!r} s")
    st, p, mine = sim.state, sim.state.particles, sim.mine
    st.step, st.time = ck.step, ck.time
    k = p.n_owned
    p.force[:k] = P["force"][mine]
    p.torque[:k] = P["torque"][mine]
    p.wall_spring[:k] = P["wall_spring"][mine]
    p.wall_touch[:k] = P["wall_touch"][mine]
    owner, partner, spring = ck.contacts
    keep = np.isin(owner, mine)
    hist = np.zeros((int(keep.sum()), HISTORY_WIDTH))
    hist[:, 0], hist[:, 1], hist[:, 2:] = owner[keep], partner[keep], spring[keep]
    st.neighbours = history_as_list(p.gid[:p.n_owned], p.real, hist, sim.ctx.history,
                                    sim.ctx.skin)
    total = sim.steps
    sim.steps = max(total - ck.step, 0) if steps is None else steps
    sim.resumed = True
    sim.ctx.resumed = True
    return sim
