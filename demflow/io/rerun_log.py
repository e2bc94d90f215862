"""The rerun recording of a run and the timing series behind ``demflow plot``.

Entity paths (all lengths in m, times in s):

* ``world/particles``            Points3D, radii, coloured by owning rank (or by speed)
* ``world/partitions/rank<r>``   Boxes3D: the RCB box of rank r, logged at each repartition
* ``world/walls/<wall>``         the domain box (Boxes3D), other planes' normals (Arrows3D),
                                 cylinders and meshes (Mesh3D); static, or logged at each
                                 log where the wall moves
* ``walls/<wall>/force_x`` ..    the force (N) and torque (N m) on each wall
                                 (``force_x .. force_z``, ``torque_x .. torque_z``)
* ``timing/rank<r>/<stage>``     seconds per step spent in each stage, over the last interval
* ``balance/load/rank<r>``       kernel seconds since the last repartition
* ``balance/weight/rank<r>``     the RCB weight (capacity) of rank r
* ``balance/lambda``             the imbalance (L_max - L_avg) / L_max
* ``comm/communication/rank<r>`` seconds per step exchanging ghosts and migrating
* ``comm/wait/rank<r>``          seconds per step in collective decisions and untimed work
* ``counts/owned/rank<r>``, ``counts/ghosts/rank<r>``
* ``global/kinetic_energy`` (J), ``global/contacts``

on the timelines ``step`` and ``sim_time``.
"""

from __future__ import annotations

import numpy as np

# ranks' colours (RGB), cycled
PALETTE = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40],
                    [148, 103, 189], [140, 86, 75], [227, 119, 194], [127, 127, 127],
                    [188, 189, 34], [23, 190, 207]], dtype=np.uint8)

# stages counted as communication, and as waiting (collective decisions)
COMM_STAGES = ("ghost_exchange", "rcb_migrate")
WAIT_STAGES = ("stop_check", "rebuild_check", "measure_load", "decide_repartition")

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def keep_mask(gid: np.ndarray, n_total: int, budget: int) -> np.ndarray:
    """The deterministic subsample: particle ids whose hash falls below budget / n_total.

    The decision depends only on the id and the totals, never on which rank holds the
    particle, so every decomposition shows the same particles (about ``budget`` of them).
    """
    if budget >= n_total:
        return np.ones(gid.shape[0], dtype=bool)
    h = (gid.astype(np.uint64) + np.uint64(1)) * _GOLDEN       # Fibonacci hashing, mod 2^64
    h ^= h >> np.uint64(29)
    threshold = np.uint64(int(budget / n_total * 2.0 ** 63)) * np.uint64(2)
    return h < threshold


def speed_colours(speed: np.ndarray, v_max: float) -> np.ndarray:
    """Blue (at rest) to red (v_max) RGB."""
    t = np.clip(speed / v_max if v_max > 0 else np.zeros_like(speed), 0.0, 1.0)
    return np.stack([255 * t, 60 + 80 * (1 - np.abs(2 * t - 1)), 255 * (1 - t)],
                    axis=1).astype(np.uint8)


def blueprint(ranks: int):
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="particles and partitions", origin="/world"),
            rrb.Vertical(
                rrb.TimeSeriesView(name="stage time per step (s)", origin="/timing"),
                # one unit per view: a count beside joules made the energy look flat
                rrb.TimeSeriesView(name="load since the last repartition (s)",
                                   origin="/balance/load"),
                rrb.TimeSeriesView(name="weights and lambda (1)", contents=[
                    "/balance/weight/**", "/balance/lambda"]),
                rrb.TimeSeriesView(name="communication and wait per step (s)", origin="/comm"),
                rrb.TimeSeriesView(name="owned and ghost particles (1)", origin="/counts"),
                rrb.TimeSeriesView(name="kinetic energy (J)",
                                   origin="/global/kinetic_energy"),
                rrb.TimeSeriesView(name="contacts (1)", origin="/global/contacts"),
            ),
            column_shares=[3, 2]),
        collapse_panels=True)


class RerunRecording:
    """One rank's stream: rank 0 (gather mode) or every rank (merge mode) saves a file."""

    def __init__(self, path, recording_id: str, app_id: str = "demflow", ranks: int = 1):
        import rerun as rr

        self.rr = rr
        self.stream = rr.RecordingStream(app_id, recording_id=recording_id)
        self.stream.save(str(path), default_blueprint=blueprint(ranks))
        self.path = path

    def at(self, step: int, time: float) -> None:
        self.stream.set_time("step", sequence=step)
        self.stream.set_time("sim_time", duration=time)

    def points(self, entity, x, radius, colours) -> None:
        self.stream.log(entity, self.rr.Points3D(x, radii=radius, colors=colours))

    def boxes(self, boxes: np.ndarray, ranks) -> None:
        for r in ranks:
            lo, hi = boxes[r]
            lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
            self.stream.log(f"world/partitions/rank{r}", self.rr.Boxes3D(
                centers=[(lo + hi) / 2], half_sizes=[(hi - lo) / 2], labels=[f"rank {r}"],
                colors=[PALETTE[r % len(PALETTE)]]))

    def walls(self, lo, hi, box: bool, surfaces, static: bool) -> None:
        """The walls of :func:`demflow.scenes.wall_mesh.wall_surfaces` that are ``static``
        (logged once) or moving (logged at each call): the domain box as a wire box, every
        other plane as an arrow along its normal from its point, cylinders and meshes as
        triangle meshes."""
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        if box and static:
            self.stream.log("world/walls/box", self.rr.Boxes3D(
                centers=[(lo + hi) / 2], half_sizes=[(hi - lo) / 2], colors=[[160, 160, 160]]),
                static=True)
        size = 0.1 * float(np.max(hi - lo))
        for name, verts, tris, moving, plane in surfaces:
            if moving == static or (plane and name.startswith("box")):
                continue
            entity = f"world/walls/{entity_name(name)}"
            if plane:
                if verts.shape[0] == 0:
                    continue
                point = verts.mean(axis=0)
                normal = np.cross(verts[1] - verts[0], verts[2] - verts[0])
                normal /= np.linalg.norm(normal)
                self.stream.log(entity, self.rr.Arrows3D(origins=[point], vectors=[normal * size]),
                                static=static)
            else:
                self.stream.log(entity, self.rr.Mesh3D(
                    vertex_positions=verts.astype(np.float32), triangle_indices=tris.astype(np.uint32),
                    albedo_factor=[150, 150, 170]), static=static)

    def scalar(self, entity: str, value: float) -> None:
        self.stream.log(entity, self.rr.Scalars(float(value)))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()


def entity_name(name: str) -> str:
    """A wall's name as one part of a rerun entity path ("mesh 0 (hopper.stl)" ->
    "mesh_0_hopper_stl")."""
    import re

    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")


def timing_units(name: str) -> str:
    """The unit of a timings.h5 dataset."""
    if name.startswith("stage/") or name in ("communication", "wait"):
        return "s per step"
    return {"time": "s", "load": "s (kernel time since the last repartition)",
            "step": "1", "lambda": "1", "weight": "1 (share of the particles' cost)",
            "owned": "1 (particles)", "ghosts": "1 (particles)",
            "wall_load": "N (force on each wall: columns 0-2), N m (torque about its reference "
                         "point: columns 3-5)",
            "flows": "1, kg, 1, kg (spheres inserted, their mass, particles removed, their "
                     "mass, so far)"}.get(name, "1")


class TimingFile:
    """``timings.h5``: one row per log step; (rows, ranks) tables, appended as they come."""

    def __init__(self, path, ranks: int, stages, scene_name: str = ""):
        import h5py

        self.f = h5py.File(path, "w")
        self.f.attrs["ranks"] = ranks
        self.f.attrs["scene_name"] = scene_name
        self.f.attrs["units"] = "seconds per step for stages, comm, wait; seconds for load"
        self.stages = list(stages)
        self.f.attrs["stages"] = self.stages
        self.n = 0

    def append(self, step, time, lam, table: dict, whole: dict | None = None) -> None:
        """One row: ``table`` maps names to one value per rank, ``whole`` to global arrays
        (the walls' loads, (walls, 6))."""
        rows = {"step": np.array([step]), "time": np.array([time]), "lambda": np.array([lam])}
        rows.update({k: np.asarray(v, dtype=float)[None, :] for k, v in table.items()})
        rows.update({k: np.asarray(v, dtype=float)[None] for k, v in (whole or {}).items()})
        for k, v in rows.items():
            if k not in self.f:
                d = self.f.create_dataset(k, data=v, maxshape=(None,) + v.shape[1:],
                                          chunks=True)
                d.attrs["units"] = timing_units(k)
            else:
                d = self.f[k]
                d.resize(self.n + 1, axis=0)
                d[self.n] = v[0]
        self.n += 1
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def rerun_executable() -> str:
    """rerun's command-line tool (viewer, ``rrd merge``), installed with rerun-sdk."""
    import shutil
    import sys
    from pathlib import Path

    from ..errors import ConfigError

    # rerun-sdk's binary itself: its `rerun` script is a Python launcher that runs the binary
    # as a child, which a signal to the launcher would leave running
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).parent / "rerun"
        if binary.exists():
            return str(binary)
    except ImportError:
        pass
    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    if not Path(exe).exists():
        raise ConfigError("the rerun viewer is not installed: pip install rerun-sdk")
    return exe


def merge(parts, out) -> None:
    """Merge per-rank recordings (one recording id) into one file with rerun's own tool."""
    import subprocess
    from pathlib import Path

    res = subprocess.run([rerun_executable(), "rrd", "merge", *map(str, parts), "-o", str(out)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"rerun rrd merge failed: {res.stderr[-2000:]}")
    for p in parts:
        Path(p).unlink()
