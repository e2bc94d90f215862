"""HDF5 snapshots with an XDMF sidecar that ParaView opens.

Layout of ``snapshots.h5`` (SI units; rows ordered by global id):

    /                      attrs: demflow_version, units, scene (YAML text), writer (the
                           back end: mpio or gather)
    /snapshots/<step>      datasets id (N,), x, v, omega (N, 3), radius (N,)
                           attrs step, time, ke_trans, ke_rot, pe_grav, pe_elastic, contacts
    /totals/<name>         one row per snapshot: step, time and every total above

The file is flushed after every snapshot, so a crash loses at most the snapshot in progress.
Two back ends, one layout, as for checkpoints (``slabs.backend``): with several ranks and an
h5py built with MPI, every rank holds the file open and writes its slab of each snapshot
collectively (``mpio``); otherwise the rows are gathered to rank 0, which writes alone.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from .slabs import id_slab

MDC_BYTES = 2 * 2**20       # the metadata cache of the snapshot file, at most
TOTAL_KEYS = ("step", "time", "ke_trans", "ke_rot", "pe_grav", "pe_elastic", "contacts",
              "wall_contacts")


class SnapshotWriter:
    """Writes snapshots; with ``from_step`` (a resumed run) an existing file is continued:
    snapshots from that step on, left by the run that stopped, are replaced.

    With ``comm`` (the mpio back end) every rank of ``comm`` constructs the writer and calls
    each method with the same arguments apart from its own rows: every call is collective.
    """

    def __init__(self, path: Path, scene_text: str, from_step: int | None = None, comm=None):
        self.path = Path(path)
        self.xdmf = self.path.with_suffix(".xdmf")
        self.comm = comm
        self.entries: list[tuple[str, float, int]] = []
        self._xdmf_end = None      # byte offset of the XDMF file's closing tags
        exists = self.path.exists()
        if comm is not None:      # every rank must take the same branch
            exists = comm.bcast(exists, root=0)
        if from_step is not None and exists:
            # the file is trimmed by one process first: parallel HDF5 has hung in a later
            # collective flush when space freed by deletions in the same session was reused
            if comm is None or comm.rank == 0:
                with h5py.File(self.path, "a") as f:
                    _trim(f, from_step)
            if comm is not None:
                comm.Barrier()
            self.file = self._open("a")
            snaps = self.file["snapshots"]
            self.entries = [(name, float(snaps[name].attrs["time"]),
                             int(snaps[name]["id"].shape[0])) for name in sorted(snaps)]
            return
        self.file = self._open("w")
        self.file.attrs["demflow_version"] = __version__
        self.file.attrs["units"] = "SI: m, kg, s, N, J"
        self.file.attrs["scene"] = scene_text
        self.file.attrs["writer"] = "gather" if comm is None else "mpio"
        self.file.create_group("snapshots")
        g = self.file.create_group("totals")
        for k in TOTAL_KEYS:
            g.create_dataset(k, shape=(0,), maxshape=(None,),
                             dtype=np.int64 if k in ("step", "contacts", "wall_contacts")
                             else np.float64)

    def _open(self, mode: str):
        if self.comm is None:
            f = h5py.File(self.path, mode)
        else:
            f = h5py.File(self.path, mode, driver="mpio", comm=self.comm)
        # HDF5's metadata cache grows with the objects written (one group per snapshot) up
        # to 32 MiB by default: a long run's memory then grows with its snapshot count
        cfg = f.id.get_mdc_config()
        cfg.set_initial_size = True
        cfg.initial_size = MDC_BYTES // 2
        cfg.min_size = MDC_BYTES // 4
        cfg.max_size = MDC_BYTES
        f.id.set_mdc_config(cfg)
        return f

    @property
    def writes_sidecar(self) -> bool:
        return self.comm is None or self.comm.rank == 0

    def write(self, step: int, time: float, gid, x, v, omega, radius, totals: dict) -> None:
        """One snapshot: this process's rows (all of them, gathered, or with ``comm`` this
        rank's own) and the global totals."""
        name = f"{step:010d}"
        self._ensure_room(gid, x, v, omega, radius)
        g = self.file["snapshots"].create_group(name)
        columns = {"id": gid, "x": x, "v": v, "omega": omega, "radius": radius}
        if self.comm is None:
            order = np.argsort(gid, kind="stable")
            for k, arr in columns.items():
                g.create_dataset(k, data=arr[order])
            n_total = int(gid.shape[0])
        else:
            mine, start, n_total = id_slab(self.comm, columns)
            n_local = mine["id"].shape[0]
            for k, arr in mine.items():
                ds = g.create_dataset(k, shape=(n_total,) + arr.shape[1:], dtype=arr.dtype)
                with ds.collective:
                    ds[start:start + n_local] = arr
        g.attrs["step"] = step
        g.attrs["time"] = time
        row = dict(totals, step=step, time=time)
        for k in TOTAL_KEYS:
            g.attrs[k] = row[k]
            ds = self.file["totals"][k]
            ds.resize((ds.shape[0] + 1,))
            if self.writes_sidecar:       # one writer for the one new element
                ds[-1] = row[k]
        self.file.flush()
        if self.writes_sidecar:
            self.entries.append((name, time, n_total))
        if self.writes_sidecar:
            self._write_xdmf(x.dtype.itemsize)

    def _ensure_room(self, *columns) -> None:
        """Refuse the snapshot before HDF5 touches the file when the disk cannot hold it
        (:mod:`demflow.io.space`); with ``comm``, rank 0 decides for all."""
        from .space import shortfall

        data = sum(np.asarray(c).nbytes for c in columns) + 2048    # the XDMF grid
        if self.comm is not None:
            data = self.comm.allreduce(data)
        short = shortfall(self.path.parent, data) if self.writes_sidecar else None
        if self.comm is not None:
            short = self.comm.bcast(short, root=0)
        if short is not None:
            from ..errors import OutputError

            raise OutputError(f"cannot write the next snapshot into '{self.path}': {short}")

    def _grid(self, name: str, time: float, n: int, precision: int) -> str:
        base = f"{self.path.name}:/snapshots/{name}"
        return f"""      <Grid Name="step {int(name)}" GridType="Uniform">
        <Time Value="{time!r}"/>
        <Topology TopologyType="Polyvertex" NumberOfElements="{n}"/>
        <Geometry GeometryType="XYZ">
          <DataItem Dimensions="{n} 3" NumberType="Float" Precision="{precision}" Format="HDF">{base}/x</DataItem>
        </Geometry>
        <Attribute Name="radius" AttributeType="Scalar" Center="Node">
          <DataItem Dimensions="{n}" NumberType="Float" Precision="{precision}" Format="HDF">{base}/radius</DataItem>
        </Attribute>
        <Attribute Name="id" AttributeType="Scalar" Center="Node">
          <DataItem Dimensions="{n}" NumberType="Int" Precision="8" Format="HDF">{base}/id</DataItem>
        </Attribute>
        <Attribute Name="velocity" AttributeType="Vector" Center="Node">
          <DataItem Dimensions="{n} 3" NumberType="Float" Precision="{precision}" Format="HDF">{base}/v</DataItem>
        </Attribute>
        <Attribute Name="angular_velocity" AttributeType="Vector" Center="Node">
          <DataItem Dimensions="{n} 3" NumberType="Float" Precision="{precision}" Format="HDF">{base}/omega</DataItem>
        </Attribute>
      </Grid>
"""

    _XDMF_HEAD = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n  <Domain>\n'
                  '    <Grid Name="particles" GridType="Collection" CollectionType="Temporal">\n')
    _XDMF_TAIL = "    </Grid>\n  </Domain>\n</Xdmf>\n"

    def _write_xdmf(self, precision: int) -> None:
        """Append the newest snapshot's grid: the file's closing tags are overwritten by the
        new grid and written again after it, so each snapshot costs the same whatever the
        count before it. The whole file is written (under a temporary name, then renamed)
        only for the first snapshot of this writer."""
        tail = self._XDMF_TAIL.encode()
        if self._xdmf_end is None:
            body = "".join(self._grid(name, t, n, precision) for name, t, n in self.entries)
            head = (self._XDMF_HEAD + body).encode()
            tmp = self.xdmf.with_suffix(".xdmf.tmp")
            with open(tmp, "wb") as fh:
                fh.write(head + tail)
            os.replace(tmp, self.xdmf)
            self._xdmf_end = len(head)
            del self.entries[:-1]        # the file holds them; only the newest is kept
            return
        name, t, n = self.entries.pop()
        grid = self._grid(name, t, n, precision).encode()
        with open(self.xdmf, "r+b") as fh:
            fh.seek(self._xdmf_end)
            fh.write(grid + tail)
            fh.truncate()
        self._xdmf_end += len(grid)

    def close(self) -> None:
        if self.file:
            self.file.close()
            self.file = None


def _trim(f, from_step: int) -> None:
    """Remove the snapshots and totals rows from ``from_step`` on: a resumed run rewrites them."""
    snaps = f["snapshots"]
    for name in sorted(snaps):
        if int(name) >= from_step:
            del snaps[name]
    keep = int(np.sum(f["totals/step"][:] < from_step))
    for k in TOTAL_KEYS:
        f["totals"][k].resize((keep,))
