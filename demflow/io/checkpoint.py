"""Checkpoints: the whole state in one HDF5 file, written so that a crash never leaves half a
checkpoint, read back on any number of ranks.

Layout (schema 1, SI units; particle rows ordered by global id)::

    /                   attrs schema_version, demflow_version, step, time, dt, scene (YAML),
                        weights (the MPI rank weights), n_ranks, random_state, particle_count,
                        id_sum, id_xor
    /particles/         id, x, v, omega, force, torque, radius, material, wall_spring,
                        wall_touch
    /contacts/          owner (id), partner (id), spring (M, 3): the tangential history

Forces and torques are part of the state: velocity Verlet's first half-step uses the forces
of the previous step, and recomputing them from the saved velocities would not reproduce them.
Two back ends, one layout: with several ranks and an h5py built with MPI, every rank writes
its slab collectively (``mpio``); otherwise the rows are gathered to rank 0. Either way the
file is written under a temporary name in the same folder, flushed, fsynced and renamed, and
the last ``keep`` checkpoints are kept.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from ..errors import ConfigError
from .slabs import backend, by_id_range, id_slab

SCHEMA_VERSION = 1
PARTICLE_KEYS = ("id", "x", "v", "omega", "force", "torque", "radius", "material",
                 "wall_spring", "wall_touch")
# a test hook, "STEP:SECONDS": pause with the temporary file of that step half written
PAUSE_ENV = "DEMFLOW_TEST_CHECKPOINT_PAUSE"


def _version_tuple(v: str):
    return tuple(int(x) for x in v.split(".")[:3] if x.isdigit())


def local_rows(state, ctx):
    """This rank's part of the checkpoint: particle columns and history entries."""
    p = state.particles
    n = p.n_owned
    cols = {"id": p.gid[:n], "x": p.x[:n], "v": p.v[:n], "omega": p.omega[:n],
            "force": p.force[:n], "torque": p.torque[:n], "radius": p.radius[:n],
            "material": p.material[:n], "wall_spring": p.wall_spring[:n],
            "wall_touch": p.wall_touch[:n]}
    from ..parallel.migrate import stored_springs

    nl = state.neighbours
    if ctx.history and nl is not None and nl.spring.shape[0]:
        owner, partner, spring = stored_springs(nl)
        hist = (p.gid[owner], partner, spring)
    else:
        hist = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3), p.real))
    return cols, hist


def write_checkpoint(path: Path, state, ctx) -> Path | None:
    """Collective over ranks: write ``path`` atomically, with the mpio or the gather back end."""
    cols, hist = local_rows(state, ctx)
    if backend(ctx) == "mpio":
        return _write_mpio(Path(path), state, ctx, cols, hist)
    if ctx.size > 1:
        parts = ctx.comm.gather((cols, hist), root=0)
        if ctx.rank != 0:
            return None
        cols = {k: np.concatenate([c[k] for c, _ in parts]) for k in PARTICLE_KEYS}
        hist = tuple(np.concatenate([h[i] for _, h in parts]) for i in range(3))
    order = np.argsort(cols["id"], kind="stable")
    hist_order = np.lexsort((hist[1], hist[0]))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            ids = cols["id"].astype(np.int64)
            _attributes(f, state, ctx, (ids.shape[0], int(ids.sum()),
                                        int(np.bitwise_xor.reduce(ids)) if ids.size else 0))
            g = f.create_group("particles")
            for k in PARTICLE_KEYS:
                g.create_dataset(k, data=cols[k][order])
                if k == "x":
                    _test_pause(f, state)
            c = f.create_group("contacts")
            c.create_dataset("owner", data=hist[0][hist_order])
            c.create_dataset("partner", data=hist[1][hist_order])
            c.create_dataset("spring", data=hist[2][hist_order])
            f.attrs["complete"] = True
            f.flush()
        _commit(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _test_pause(f, state) -> None:
    """The test hook: stop for a while with this file half written."""
    if os.environ.get(PAUSE_ENV):
        at, seconds = os.environ[PAUSE_ENV].split(":")
        if int(at) == state.step:
            f.flush()
            time.sleep(float(seconds))


def _attributes(f, state, ctx, checksum) -> None:
    a = f.attrs
    a["schema_version"] = SCHEMA_VERSION
    a["demflow_version"] = __version__
    a["step"] = state.step
    a["time"] = state.time
    a["dt"] = state.dt
    a["scene"] = ctx.scene_text
    a["scene_path"] = str(ctx.scene_path)
    a["weights"] = np.asarray(ctx.weights, dtype=np.float64)
    a["n_ranks"] = ctx.size
    a["random_state"] = "none: random numbers are drawn only by the initial lattice"
    a["particle_count"], a["id_sum"], a["id_xor"] = checksum


def _commit(tmp: Path, path: Path) -> None:
    """fsync the file, rename it over the final name, fsync the folder."""
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _write_mpio(path: Path, state, ctx, cols, hist) -> Path:
    """Collective parallel write: rows are first sent to the rank that owns their id range,
    so that each rank writes one contiguous slab, at the exclusive scan of the counts, in the
    same layout as the gathered writer."""
    from ..parallel.comm import id_checksum

    comm = ctx.comm
    rank = comm.rank
    checksum = id_checksum(comm, cols["id"].astype(np.int64))
    mine, start, n_total = id_slab(comm, {k: cols[k] for k in PARTICLE_KEYS})
    h_owner, h_partner, h_spring = by_id_range(comm, list(hist), hist[0].astype(np.int64),
                                               n_total)
    h_order = np.lexsort((h_partner, h_owner))
    h_owner, h_partner, h_spring = h_owner[h_order], h_partner[h_order], h_spring[h_order]
    m_local = h_owner.shape[0]
    m_start = comm.exscan(m_local)      # collective on every rank; None on rank 0
    m_start = 0 if rank == 0 else int(m_start)
    m_total = comm.allreduce(m_local)
    n_local = mine["id"].shape[0]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{comm.bcast(os.getpid(), root=0)}")
    try:
        with h5py.File(tmp, "w", driver="mpio", comm=comm) as f:
            _attributes(f, state, ctx, checksum)
            g = f.create_group("particles")
            for k in PARTICLE_KEYS:
                arr = mine[k]
                ds = g.create_dataset(k, shape=(n_total,) + arr.shape[1:], dtype=arr.dtype)
                with ds.collective:
                    ds[start:start + n_local] = arr
                if k == "x":
                    _test_pause(f, state)
            c = f.create_group("contacts")
            for name, arr in (("owner", h_owner), ("partner", h_partner), ("spring", h_spring)):
                ds = c.create_dataset(name, shape=(m_total,) + arr.shape[1:], dtype=arr.dtype)
                with ds.collective:
                    ds[m_start:m_start + m_local] = arr
            f.attrs["complete"] = True
        comm.Barrier()
        if rank == 0:
            _commit(tmp, path)
        comm.Barrier()
    finally:
        if rank == 0 and tmp.exists():
            tmp.unlink()
    return path if rank == 0 else None


def prune(folder: Path, keep: int) -> None:
    """Keep the newest ``keep`` step_*.h5 checkpoints of a folder."""
    files = sorted(Path(folder).glob("step_*.h5"))
    for old in files[:-keep] if keep > 0 else []:
        old.unlink()


@dataclass
class Checkpoint:
    path: Path
    step: int
    time: float
    dt: float
    scene_text: str
    scene_path: str
    weights: np.ndarray
    n_ranks: int
    particles: dict
    contacts: tuple


def read_checkpoint(path) -> Checkpoint:
    """Read and verify a checkpoint; every problem is a ConfigError naming the file."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: checkpoint file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ConfigError(f"{path}: not a readable HDF5 checkpoint (truncated or corrupted?): "
                          f"{exc}") from None
    try:
        with f:
            a = f.attrs
            if "schema_version" not in a:
                raise ConfigError(f"{path}: not a demflow checkpoint (no schema_version)")
            schema = int(a["schema_version"])
            if schema != SCHEMA_VERSION:
                raise ConfigError(f"{path}: checkpoint schema version {schema}; this demflow "
                                  f"{__version__} reads schema {SCHEMA_VERSION}")
            written_by = str(a.get("demflow_version", "0"))
            if _version_tuple(written_by) > _version_tuple(__version__):
                raise ConfigError(f"{path}: written by demflow {written_by}, newer than this "
                                  f"demflow {__version__}; upgrade demflow to resume it")
            if not a.get("complete", False):
                raise ConfigError(f"{path}: the checkpoint is incomplete")
            try:
                parts = {k: f["particles"][k][()] for k in PARTICLE_KEYS}
                contacts = (f["contacts/owner"][()], f["contacts/partner"][()],
                            f["contacts/spring"][()])
            except (KeyError, OSError) as exc:
                raise ConfigError(f"{path}: the checkpoint is damaged ({exc})") from None
            ids = parts["id"].astype(np.int64)
            found = (ids.shape[0], int(ids.sum()),
                     int(np.bitwise_xor.reduce(ids)) if ids.size else 0)
            expected = (int(a["particle_count"]), int(a["id_sum"]), int(a["id_xor"]))
            if found != expected:
                raise ConfigError(f"{path}: particle count/id checksum {found} does not match "
                                  f"the recorded {expected}: the file is corrupted")
            return Checkpoint(path, int(a["step"]), float(a["time"]), float(a["dt"]),
                              str(a["scene"]), str(a.get("scene_path", "<checkpoint>")),
                              np.asarray(a["weights"], dtype=np.float64), int(a["n_ranks"]),
                              parts, contacts)
    except ConfigError:
        raise
    except Exception as exc:      # h5py raises many kinds on damaged files
        raise ConfigError(f"{path}: the checkpoint cannot be read ({type(exc).__name__}: "
                          f"{exc})") from None
