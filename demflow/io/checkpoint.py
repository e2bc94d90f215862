"""Checkpoints: the whole state in one HDF5 file, written so that a crash never leaves half a
checkpoint, read back on any number of ranks.

Layout (schema 2, SI units; particle rows ordered by global id)::

    /                   attrs schema_version, demflow_version, run_id, step, time, dt, scene
                        (YAML), weights (the MPI rank weights), n_ranks, random_state,
                        particle_count, id_sum, id_xor
    /particles/         id, x, v, omega, force, torque, radius, material, fixed, wall_spring,
                        wall_touch, mesh_hist, mesh_tag (fixed and the mesh datasets absent in
                        older files)
    /contacts/          owner (id), partner (id), spring (M, 3): the tangential history
    /walls/mesh_K       (T, 3, 3): mesh K's triangles in its reference pose (m), so that a
                        resumed run needs no STL file

Every dataset carries ``checksum`` (:mod:`demflow.io.checksum`) and ``units``; a file whose
data no longer match their checksums is refused, as is any dataset of the wrong type or
shape, a link to another file, or a value no run could have written (:func:`read_checkpoint`
and :func:`demflow.resume.resume`). Schema 1 files (no run id, no checksums) are still read.

Forces and torques are part of the state: velocity Verlet's first half-step uses the forces
of the previous step, and recomputing them from the saved velocities would not reproduce them.
Two back ends, one layout: with several ranks and an h5py built with MPI, every rank writes
its slab collectively (``mpio``); otherwise the rows are gathered to rank 0. Either way the
file is written under a temporary name in the same folder, flushed, fsynced and renamed, and
the last ``keep`` checkpoints are kept.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from ..errors import ConfigError, OutputError
from .checksum import combine, slab_checksum
from .slabs import backend, by_id_range, every_rank_has_rows, id_slab, write_slab
from .space import ensure_room, shortfall

SCHEMA_VERSION = 2
READABLE_SCHEMAS = (1, 2)
PARTICLE_KEYS = ("id", "x", "v", "omega", "force", "torque", "radius", "material",
                 "wall_spring", "wall_touch", "mesh_hist", "mesh_tag", "fixed")
# datasets that files written before meshes (fixed particles) existed lack: read as no mesh
# slots (no particle fixed)
OPTIONAL_KEYS = {"mesh_hist": ((0, 6), "f"), "mesh_tag": ((0,), "i"), "fixed": ((), "i")}
CONTACT_KEYS = ("owner", "partner", "spring")
# dtype kind and trailing shape of every dataset (None: any length, checked by resume)
LAYOUT = {"particles/id": ("i", ()), "particles/x": ("f", (3,)), "particles/v": ("f", (3,)),
          "particles/omega": ("f", (3,)), "particles/force": ("f", (3,)),
          "particles/torque": ("f", (3,)), "particles/radius": ("f", ()),
          "particles/material": ("i", ()), "particles/wall_spring": ("f", (None, 3)),
          "particles/wall_touch": ("i", ()), "particles/mesh_hist": ("f", (None, 6)),
          "particles/mesh_tag": ("i", (None,)), "particles/fixed": ("i", ()),
          "contacts/owner": ("i", ()),
          "contacts/partner": ("i", ()), "contacts/spring": ("f", (3,))}
UNITS = {"id": "1", "x": "m", "v": "m/s", "omega": "rad/s", "force": "N", "torque": "N m",
         "radius": "m", "material": "1 (index into the scene's materials)",
         "wall_spring": "m", "wall_touch": "1 (bit q: touching wall q)",
         "mesh_hist": "m (spring, then contact point, per mesh contact slot)",
         "mesh_tag": "1 (mesh index + 1 of each mesh contact slot; 0: free)",
         "fixed": "1 (1: the particle never moves)",
         "mesh": "m (triangles in the reference pose)",
         "owner": "1 (particle id)", "partner": "1 (particle id)", "spring": "m"}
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
            "wall_touch": p.wall_touch[:n], "mesh_hist": p.mesh_hist[:n],
            "mesh_tag": p.mesh_tag[:n], "fixed": p.fixed.astype(np.int64)}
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
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ensure_room(path.parent, _data_bytes(cols, hist), "the checkpoint",
                extra=len(ctx.scene_text.encode()))
    order = np.argsort(cols["id"], kind="stable")
    hist_order = np.lexsort((hist[1], hist[0]))
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            ids = cols["id"].astype(np.int64)
            _attributes(f, state, ctx, (ids.shape[0], int(ids.sum()),
                                        int(np.bitwise_xor.reduce(ids)) if ids.size else 0))
            g = f.create_group("particles")
            for k in PARTICLE_KEYS:
                data = cols[k][order]
                _dataset(g, k, data, slab_checksum(data))
                if k == "x":
                    _test_pause(f, state)
            c = f.create_group("contacts")
            for k, arr in zip(CONTACT_KEYS, hist):
                data = arr[hist_order]
                _dataset(c, k, data, slab_checksum(data))
            _write_meshes(f, ctx, collective=False)
            f.attrs["complete"] = True
            f.flush()
        _commit(tmp, path)
    except OSError as exc:
        raise OutputError.from_os("write the checkpoint", path, exc) from None
    finally:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
    return path


def _write_meshes(f, ctx, collective: bool) -> None:
    """The meshes' reference triangles (every rank holds the same; rank 0 writes them)."""
    walls = getattr(ctx, "walls", None)
    if walls is None or walls.mesh is None:
        return
    g = f.create_group("walls")
    for k, tri in enumerate(walls.mesh_triangles):
        tri = np.ascontiguousarray(tri, dtype=np.float64)
        ds = g.create_dataset(f"mesh_{k}", shape=tri.shape, dtype=tri.dtype)
        ds.attrs["checksum"] = np.uint64(slab_checksum(tri))
        ds.attrs["units"] = UNITS["mesh"]
        # under mpio rank 0 writes alone, with independent I/O: h5py skips a write that
        # selects nothing, so a collective write with empty selections would wait forever
        if not collective or ctx.rank == 0:
            ds[...] = tri


def read_meshes(path, f, verify: bool) -> list:
    """The stored meshes' triangles, in order (an empty list without meshes)."""
    if "walls" not in f:
        return []
    out = []
    k = 0
    while f"mesh_{k}" in f["walls"]:
        name = f"walls/mesh_{k}"
        ds = f[name]
        if not isinstance(ds, h5py.Dataset) or ds.ndim != 3 or ds.shape[1:] != (3, 3) \
                or ds.dtype.kind != "f":
            _refuse(path, f"dataset '{name}' is not a (T, 3, 3) array of triangles")
        data = ds[()]
        if verify and int(ds.attrs.get("checksum", -1)) != slab_checksum(data):
            _refuse(path, f"dataset '{name}' does not match its checksum: the file was damaged")
        if not np.isfinite(data).all():
            _refuse(path, f"dataset '{name}' holds a non-finite vertex")
        out.append(data)
        k += 1
    return out


def _dataset(group, name, data, checksum, shape=None):
    """A dataset with its checksum and units; with ``shape`` only created (collective)."""
    if shape is None:
        ds = group.create_dataset(name, data=data)
    else:
        ds = group.create_dataset(name, shape=shape, dtype=data.dtype)
    ds.attrs["checksum"] = np.uint64(checksum)
    ds.attrs["units"] = UNITS[name]
    return ds


def _data_bytes(cols: dict, hist) -> int:
    return sum(np.asarray(a).nbytes for a in cols.values()) + sum(np.asarray(a).nbytes
                                                                for a in hist)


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
    a["run_id"] = str(getattr(ctx, "run_id", "") or "")
    a["step"] = state.step
    a["time"] = state.time
    a["dt"] = state.dt
    a["scene"] = ctx.scene_text
    a["scene_path"] = str(ctx.scene_path)
    a["weights"] = np.asarray(ctx.weights, dtype=np.float64)
    a["n_ranks"] = ctx.size
    a["random_state"] = ("counter-based: the lattices draw from their seeds, insertion k of a "
                         "source from (seed, 2, k); no generator state to keep")
    if getattr(ctx, "flows", None) is not None:
        a["flows"] = json.dumps(ctx.flows.as_dict())
    a["particle_count"], a["id_sum"], a["id_xor"] = checksum
    a["attributes_checksum"] = np.uint64(attributes_checksum(
        a["run_id"], state.step, state.time, state.dt, ctx.scene_text, a["weights"], ctx.size))


def attributes_checksum(run_id, step, time_, dt, scene, weights, n_ranks) -> int:
    """The checksum of the attributes that a resumed run uses (the scene text above all:
    a flipped bit there could change a material silently)."""
    text = json.dumps([str(run_id), int(step), float(time_).hex(), float(dt).hex(), str(scene),
                       [float(w).hex() for w in np.asarray(weights).ravel()], int(n_ranks)])
    raw = text.encode("utf-8")
    raw += b"\0" * (-len(raw) % 4)
    return slab_checksum(np.frombuffer(raw, dtype=np.uint8).reshape(-1, 4))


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
    mine, start, n_total, end = id_slab(comm, {k: cols[k] for k in PARTICLE_KEYS})
    h_owner, h_partner, h_spring = by_id_range(comm, list(hist), hist[0].astype(np.int64),
                                               end)
    h_order = np.lexsort((h_partner, h_owner))
    h_owner, h_partner, h_spring = h_owner[h_order], h_partner[h_order], h_spring[h_order]
    m_local = h_owner.shape[0]
    m_start = comm.exscan(m_local)      # collective on every rank; None on rank 0
    m_start = 0 if rank == 0 else int(m_start)
    m_total = comm.allreduce(m_local)
    n_local = mine["id"].shape[0]
    # every rank adds its slab's terms: the attribute (collective metadata) is the same on all
    parts = comm.allgather([slab_checksum(mine[k], start) for k in PARTICLE_KEYS]
                           + [slab_checksum(a, m_start) for a in (h_owner, h_partner, h_spring)])
    sums = [combine(column) for column in zip(*parts)]
    total_bytes = comm.allreduce(_data_bytes(mine, (h_owner, h_partner, h_spring)))
    if rank == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
    short = comm.bcast(shortfall(path.parent, total_bytes, len(ctx.scene_text.encode()))
                       if rank == 0 else None, root=0)
    if short is not None:
        raise OutputError(f"cannot write the checkpoint in '{path.parent}': {short}")
    tmp = path.with_name(f".{path.name}.tmp-{comm.bcast(os.getpid(), root=0)}")
    try:
        with h5py.File(tmp, "w", driver="mpio", comm=comm) as f:
            _attributes(f, state, ctx, checksum)
            g = f.create_group("particles")
            rows_everywhere = every_rank_has_rows(comm, n_local)
            for k, total in zip(PARTICLE_KEYS, sums):
                arr = mine[k]
                ds = _dataset(g, k, arr, total, shape=(n_total,) + arr.shape[1:])
                write_slab(ds, arr, start, rows_everywhere)
                if k == "x":
                    _test_pause(f, state)
            c = f.create_group("contacts")
            contacts_everywhere = every_rank_has_rows(comm, m_local)
            for name, arr, total in zip(CONTACT_KEYS, (h_owner, h_partner, h_spring),
                                        sums[len(PARTICLE_KEYS):]):
                ds = _dataset(c, name, arr, total, shape=(m_total,) + arr.shape[1:])
                write_slab(ds, arr, m_start, contacts_everywhere)
            _write_meshes(f, ctx, collective=True)
            f.attrs["complete"] = True
        comm.Barrier()
        if rank == 0:
            _commit(tmp, path)
        comm.Barrier()
    except OSError as exc:
        raise OutputError.from_os("write the checkpoint", path, exc) from None
    finally:
        if rank == 0 and tmp.exists():
            tmp.unlink()
    return path if rank == 0 else None


def prune(files: list, keep: int) -> list:
    """Delete all but the last ``keep`` of ``files`` (this run's checkpoints, oldest first);
    return those kept. Files of other runs are never in the list."""
    drop, kept = (files[:-keep], files[-keep:]) if keep > 0 else ([], files)
    for old in drop:
        try:
            Path(old).unlink()
        except FileNotFoundError:
            pass
    return list(kept)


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
    run_id: str = ""
    meshes: list = None
    flows: dict = None          # the insertion and outlet counters (stages.flows.FlowState)


def _refuse(path, what):
    raise ConfigError(f"{path}: {what}")


def _flows(path, a) -> dict:
    """The attribute 'flows' (JSON: next_gid, inserted [[count, kg], ..], removed, removed_mass),
    checked."""
    text = _attr(path, a, "flows", str)
    try:
        d = json.loads(text)
        ok = (isinstance(d["next_gid"], int) and d["next_gid"] >= 0
              and isinstance(d["removed"], int) and d["removed"] >= 0
              and float(d["removed_mass"]) >= 0.0
              and all(int(c) >= 0 and float(m) >= 0.0 for c, m in d["inserted"]))
    except (ValueError, KeyError, TypeError):
        ok = False
    if not ok:
        _refuse(path, f"attribute 'flows' = {text[:200]!r}; expected the insertion and outlet "
                      f"counters (JSON): the file is damaged")
    return d


def _attr(path, a, name, kind):
    """Root attribute ``name`` as a Python value of ``kind`` (int, float, str), checked."""
    if name not in a:
        _refuse(path, f"attribute '{name}' is missing: the file is damaged")
    v = a[name]
    if isinstance(v, np.ndarray):
        if v.shape != ():
            _refuse(path, f"attribute '{name}' has shape {v.shape}; expected a single value")
        v = v[()]
    if kind is str:
        if isinstance(v, bytes):
            try:
                v = v.decode("utf-8")
            except UnicodeDecodeError:
                _refuse(path, f"attribute '{name}' is not UTF-8 text")
        if not isinstance(v, str):
            _refuse(path, f"attribute '{name}' is {type(v).__name__}; expected text")
        return v
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                             np.floating)):
        _refuse(path, f"attribute '{name}' = {v!r}; expected a number")
    if kind is int:
        if not isinstance(v, (int, np.integer)):
            _refuse(path, f"attribute '{name}' = {v!r}; expected a whole number")
        return int(v)
    v = float(v)
    if not np.isfinite(v):
        _refuse(path, f"attribute '{name}' = {v!r}; expected a finite number")
    return v


def _read_dataset(path, f, name, n_rows, verify):
    """Dataset ``name`` (LAYOUT's kind and shape, ``n_rows`` rows), read and checked."""
    kind, tail = LAYOUT[name]
    group, _, leaf = name.partition("/")
    link = f[group].get(leaf, getlink=True) if group in f else None
    if link is None:
        _refuse(path, f"dataset '{name}' is missing: the file is damaged")
    if not isinstance(link, h5py.HardLink):
        _refuse(path, f"'{name}' is a {type(link).__name__}; a checkpoint holds its data "
                      f"itself (links to other files are refused)")
    ds = f[name]
    if not isinstance(ds, h5py.Dataset):
        _refuse(path, f"'{name}' is not a dataset")
    if ds.is_virtual or ds.external:
        _refuse(path, f"dataset '{name}' keeps its data outside the file; refused")
    if ds.dtype.names is not None or ds.dtype.kind != kind or ds.dtype.itemsize not in (4, 8):
        want = "integers" if kind == "i" else "floating-point numbers"
        _refuse(path, f"dataset '{name}' has type {ds.dtype}; expected {want}")
    shape = ds.shape
    ok = len(shape) == 1 + len(tail) and (n_rows is None or shape[0] == n_rows) and all(
        t is None or t == s for t, s in zip(tail, shape[1:]))
    if not ok:
        want = "(" + ", ".join(["N" if n_rows is None else str(n_rows)]
                               + ["W" if t is None else str(t) for t in tail]) + ("," if not tail else "") + ")"
        _refuse(path, f"dataset '{name}' has shape {shape}; expected {want}")
    data = ds[()]
    if verify:
        if "checksum" not in ds.attrs:
            _refuse(path, f"dataset '{name}' has no checksum")
        if int(ds.attrs["checksum"]) != slab_checksum(data):
            _refuse(path, f"dataset '{name}' does not match its checksum: the file was "
                          f"damaged after it was written (flipped bits?); resume from an "
                          f"earlier checkpoint")
    if kind == "f" and not np.isfinite(data).all():
        bad = int(np.argwhere(~np.isfinite(data.reshape(data.shape[0], -1)))[0][0])
        _refuse(path, f"dataset '{name}' holds a non-finite value (row {bad})")
    return data


def read_checkpoint(path) -> Checkpoint:
    """Read and verify a checkpoint; every problem is a ConfigError naming the file and the
    dataset or attribute."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: checkpoint file not found")
    if path.is_dir():
        found = sorted((path / "ckpt").glob("step_*.h5")) if (path / "ckpt").is_dir() else []
        hint = (f"; resume from one of its checkpoints, the latest being {found[-1]}" if found
                else "; give a checkpoint file (a run folder keeps them in ckpt/)")
        raise ConfigError(f"{path}: is a folder, not a checkpoint file{hint}")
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
            schema = _attr(path, a, "schema_version", int)
            if schema not in READABLE_SCHEMAS:
                raise ConfigError(f"{path}: checkpoint schema version {schema}; this demflow "
                                  f"{__version__} reads schemas {READABLE_SCHEMAS}")
            written_by = _attr(path, a, "demflow_version", str)
            if _version_tuple(written_by) > _version_tuple(__version__):
                raise ConfigError(f"{path}: written by demflow {written_by}, newer than this "
                                  f"demflow {__version__}; upgrade demflow to resume it")
            if a.get("complete", False) is not True and not (
                    isinstance(a.get("complete"), np.bool_) and a.get("complete")):
                raise ConfigError(f"{path}: the checkpoint is incomplete")
            for group in ("particles", "contacts"):
                link = f.get(group, getlink=True)
                if not isinstance(link, h5py.HardLink) or not isinstance(f[group], h5py.Group):
                    _refuse(path, f"group '{group}' is missing or not stored in the file")
            verify = schema >= 2
            n = f["particles/id"].shape[0] if isinstance(f["particles"].get("id"),
                                                         h5py.Dataset) and f["particles/id"].ndim else None
            parts = {}
            for k in PARTICLE_KEYS:
                if k in OPTIONAL_KEYS and k not in f["particles"]:
                    tail, kind = OPTIONAL_KEYS[k]
                    parts[k] = np.zeros((n or 0,) + tail, dtype=np.float64 if kind == "f"
                                        else np.int64)
                    continue
                parts[k] = _read_dataset(path, f, f"particles/{k}", n, verify)
            meshes = read_meshes(path, f, verify)
            m = f["contacts/owner"].shape[0] if isinstance(f["contacts"].get("owner"),
                                                           h5py.Dataset) and f["contacts/owner"].ndim else None
            contacts = tuple(_read_dataset(path, f, f"contacts/{k}", m, verify)
                             for k in CONTACT_KEYS)
            ids = parts["id"].astype(np.int64)
            found = (ids.shape[0], int(ids.sum()),
                     int(np.bitwise_xor.reduce(ids)) if ids.size else 0)
            expected = tuple(_attr(path, a, k, int) for k in ("particle_count", "id_sum", "id_xor"))
            if found != expected:
                raise ConfigError(f"{path}: particle count/id checksum {found} does not match "
                                  f"the recorded {expected}: the file is corrupted")
            step = _attr(path, a, "step", int)
            time_ = _attr(path, a, "time", float)
            dt = _attr(path, a, "dt", float)
            n_ranks = _attr(path, a, "n_ranks", int)
            if step < 0:
                _refuse(path, f"attribute 'step' = {step}; expected a step >= 0")
            if not dt > 0.0:
                _refuse(path, f"attribute 'dt' = {dt!r} s; expected dt > 0")
            if time_ < 0.0:
                _refuse(path, f"attribute 'time' = {time_!r} s; expected a time >= 0")
            if n_ranks < 1:
                _refuse(path, f"attribute 'n_ranks' = {n_ranks}; expected at least 1")
            weights = np.asarray(a.get("weights", np.zeros(0)))
            if (weights.dtype.kind not in "fiu" or weights.shape != (n_ranks,)
                    or not np.isfinite(weights).all() or not (weights >= 0).all()
                    or not weights.sum() > 0):
                # (a rank given every particle by fastest_alone: take leaves the others 0)
                _refuse(path, f"attribute 'weights' = {weights!r}; expected {n_ranks} "
                              f"numbers >= 0, one per rank, at least one positive")
            scene = _attr(path, a, "scene", str)
            run_id = _attr(path, a, "run_id", str) if "run_id" in a else ""
            if verify and (_attr(path, a, "attributes_checksum", int) != attributes_checksum(
                    run_id, step, time_, dt, scene, weights, n_ranks)):
                _refuse(path, "the attributes (scene, step, time, dt, weights) do not match "
                              "their checksum 'attributes_checksum': the file was damaged "
                              "after it was written")
            flows = _flows(path, a) if "flows" in a else None
            return Checkpoint(path, step, time_, dt, scene,
                              _attr(path, a, "scene_path", str) if "scene_path" in a
                              else "<checkpoint>", weights.astype(np.float64), n_ranks,
                              parts, contacts, run_id, meshes, flows)
    except ConfigError:
        raise
    except Exception as exc:      # h5py raises many kinds on damaged files
        raise ConfigError(f"{path}: the checkpoint cannot be read ({type(exc).__name__}: "
                          f"{exc})") from None
