"""HDF5 snapshots with an XDMF sidecar that ParaView opens.

Layout of ``snapshots.h5`` (SI units; rows ordered by global id):

    /                      attrs: demflow_version, units, scene (YAML text), writer (the
                           back end: mpio or gather)
    /snapshots/<step>      datasets id (N,), x, v, omega (N, 3), radius (N,)
                           attrs step, time, ke_trans, ke_rot, pe_grav, pe_elastic, contacts
    /totals/<name>         one row per snapshot: step, time and every total above
    /totals/wall_load      (snapshots, walls, 6): force (N) and torque (N m) on each wall,
                           named by the dataset's attribute ``walls`` (scenes with walls)
    /walls                 points (V, 3) m and triangles (T, 3): every wall as triangles,
                           in its pose at the start
    /snapshots/<step>/wall_points   (V, 3) m: the same points in the snapshot's pose, where
                           walls move (the XDMF's walls grid follows them)

The file is flushed after every snapshot, so a crash loses at most the snapshot in progress.
Two back ends, one layout, as for checkpoints (``slabs.backend``): with several ranks and an
h5py built with MPI, every rank holds the file open and writes its slab of each snapshot
collectively (``mpio``); otherwise the rows are gathered to rank 0, which writes alone.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from .append import AppendableDocument
from .slabs import every_rank_has_rows, id_slab, write_slab

MDC_BYTES = 2 * 2**20       # the metadata cache of the snapshot file, at most
# optional per-particle fields (output.snapshots.fields)
EXTRA_FIELDS = ("force", "torque", "contacts")
UNITS = {"id": "1", "x": "m", "v": "m/s", "omega": "rad/s", "radius": "m", "force": "N",
         "torque": "N m", "contacts": "1 (partners and walls touching)",
         "pair": "1 (particle ids, the lower first)", "normal_force": "N (> 0: compressive)",
         "tangential_force": "N (on the lower id)", "wall_points": "m",
         "wall_triangles": "1 (indices into points)", "step": "1", "time": "s",
         "ke_trans": "J", "ke_rot": "J", "pe_grav": "J", "pe_elastic": "J",
         "contacts_total": "1 (touching particle pairs)", "wall_contacts": "1",
         "wall_load": "N (force on the wall: columns 0-2), N m (torque about its reference "
                      "point: columns 3-5)"}
TOTAL_KEYS = ("step", "time", "ke_trans", "ke_rot", "pe_grav", "pe_elastic", "contacts",
              "wall_contacts")
# totals of scenes with insertion sources or outlets (cumulative since the run began)
FLOW_KEYS = ("inserted", "inserted_mass", "removed", "removed_mass")
UNITS.update({"inserted": "1 (spheres inserted so far)", "inserted_mass": "kg",
              "removed": "1 (particles removed by the outlets so far)", "removed_mass": "kg"})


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
        self.entries: list[tuple] = []     # (name, time, particles, extra fields, pairs)
        self._xdmf = None          # the XDMF document, once written
        self.n_wall_points = self.n_wall_triangles = 0
        self.trimmed = 0           # snapshots from the resumed step on, removed to be redone
        exists = self.path.exists()
        if comm is not None:      # every rank must take the same branch
            exists = comm.bcast(exists, root=0)
        if from_step is not None and exists:
            # the file is trimmed by one process first: parallel HDF5 has hung in a later
            # collective flush when space freed by deletions in the same session was reused
            if comm is None or comm.rank == 0:
                with h5py.File(self.path, "a") as f:
                    self.trimmed = _trim(f, from_step)
            if comm is not None:
                comm.Barrier()
            self.file = self._open("a")
            snaps = self.file["snapshots"]
            self.entries = [(name, float(snaps[name].attrs["time"]),
                             int(snaps[name]["id"].shape[0]),
                             tuple(k for k in EXTRA_FIELDS if k in snaps[name]),
                             int(snaps[name]["network/pair"].shape[0])
                             if "network" in snaps[name] else 0, "wall_points" in snaps[name])
                            for name in sorted(snaps)]
            if "walls" in self.file:
                self.n_wall_points = int(self.file["walls/points"].shape[0])
                self.n_wall_triangles = int(self.file["walls/triangles"].shape[0])
            return
        self.file = self._open("w")
        self.file.attrs["demflow_version"] = __version__
        self.file.attrs["units"] = "SI: m, kg, s, N, J"
        self.file.attrs["scene"] = scene_text
        self.file.attrs["writer"] = "gather" if comm is None else "mpio"
        self.file.create_group("snapshots")
        g = self.file.create_group("totals")
        for k in TOTAL_KEYS:
            ds = g.create_dataset(k, shape=(0,), maxshape=(None,),
                                  dtype=np.int64 if k in ("step", "contacts", "wall_contacts")
                                  else np.float64)
            ds.attrs["units"] = UNITS["contacts_total" if k == "contacts" else k]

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

    def write(self, step: int, time: float, gid, x, v, omega, radius, totals: dict,
              extra: dict | None = None, network=None, wall_load=None,
              wall_names=(), wall_points=None) -> None:
        """One snapshot: this process's rows (all of them, gathered, or with ``comm`` this
        rank's own), the global totals, optional per-particle ``extra`` columns (name ->
        rows in the order of ``gid``) and the contact ``network`` (pairs (M, 2) of ids,
        normal force (M,), tangential force (M, 3); every pair, sorted, on the process that
        writes the sidecar, none elsewhere); ``wall_points``: the walls' vertices in this
        snapshot's pose where walls move (the triangles of ``/walls`` over them)."""
        name = f"{step:010d}"
        extra = extra or {}
        self._ensure_room(gid, x, v, omega, radius, *extra.values(),
                          *(network if network is not None else ()))
        g = self.file["snapshots"].create_group(name)
        columns = {"id": gid, "x": x, "v": v, "omega": omega, "radius": radius, **extra}
        if self.comm is None:
            order = np.argsort(gid, kind="stable")
            for k, arr in columns.items():
                g.create_dataset(k, data=arr[order]).attrs["units"] = UNITS[k]
            n_total = int(gid.shape[0])
        else:
            mine, start, n_total, _ = id_slab(self.comm, columns)
            rows_everywhere = every_rank_has_rows(self.comm, mine["id"].shape[0])
            for k, arr in mine.items():
                ds = g.create_dataset(k, shape=(n_total,) + arr.shape[1:], dtype=arr.dtype)
                ds.attrs["units"] = UNITS[k]
                write_slab(ds, arr, start, rows_everywhere)
        m = 0
        if network is not None:
            m = self._network(g, network)
        if wall_points is not None:
            ds = g.create_dataset("wall_points", shape=wall_points.shape, dtype=np.float64)
            ds.attrs["units"] = UNITS["wall_points"]
            # one writer, with independent I/O under mpio (as for the totals): h5py skips a
            # write that selects nothing, which a collective write would wait for
            if self.writes_sidecar:
                ds[...] = wall_points
        g.attrs["step"] = step
        g.attrs["time"] = time
        row = dict(totals, step=step, time=time)
        for k in TOTAL_KEYS + tuple(k for k in FLOW_KEYS if k in row):
            g.attrs[k] = row[k]
            ds = self.file["totals"].get(k)
            if ds is None:          # a flow total: present from the first snapshot on
                ds = self.file["totals"].create_dataset(
                    k, shape=(0,), maxshape=(None,),
                    dtype=np.int64 if k in ("inserted", "removed") else np.float64)
                ds.attrs["units"] = UNITS[k]
            ds.resize((ds.shape[0] + 1,))
            if self.writes_sidecar:       # one writer for the one new element
                ds[-1] = row[k]
        if wall_load is not None:
            ds = self.file["totals"].get("wall_load")
            if ds is None:
                ds = self.file["totals"].create_dataset(
                    "wall_load", shape=(0,) + wall_load.shape, maxshape=(None,) + wall_load.shape,
                    dtype=np.float64)
                ds.attrs["units"] = UNITS["wall_load"]
                ds.attrs["walls"] = wall_names
            ds.resize((ds.shape[0] + 1,) + ds.shape[1:])
            if self.writes_sidecar:
                ds[-1] = wall_load
        self.file.flush()
        if self.writes_sidecar:
            self.entries.append((name, time, n_total, tuple(extra), m, wall_points is not None))
            self._write_xdmf(x.dtype.itemsize)

    def _network(self, g, network) -> int:
        """The contact network under ``network/`` (written whole by the sidecar's writer;
        collectively created on every rank of ``comm``)."""
        pairs, normal, tangential = network
        m = int(pairs.shape[0])
        if self.comm is not None:
            m = self.comm.bcast(m, root=0)
        c = g.create_group("network")
        for k, arr, shape in (("pair", pairs, (m, 2)), ("normal_force", normal, (m,)),
                              ("tangential_force", tangential, (m, 3))):
            ds = c.create_dataset(k, shape=shape, dtype=np.int64 if k == "pair" else np.float64)
            ds.attrs["units"] = UNITS[k]
            # one writer, with independent I/O under mpio: h5py skips a write that selects
            # nothing, which a collective write would wait for
            if self.writes_sidecar and m:
                ds[...] = arr
        return m

    def walls(self, points: np.ndarray, triangles: np.ndarray) -> None:
        """The walls as a triangle mesh (m), shown by the XDMF beside the particles."""
        if "walls" in self.file:       # a continued file has them (the scene is the same)
            self.n_wall_points = int(self.file["walls/points"].shape[0])
            self.n_wall_triangles = int(self.file["walls/triangles"].shape[0])
            return
        w = self.file.create_group("walls")
        for k, arr in (("points", points), ("triangles", triangles)):
            if self.comm is None:
                w.create_dataset(k, data=arr).attrs["units"] = UNITS[f"wall_{k}"]
            else:
                ds = w.create_dataset(k, shape=arr.shape, dtype=arr.dtype)
                ds.attrs["units"] = UNITS[f"wall_{k}"]
                with ds.collective:
                    ds[...] = arr
        self.n_wall_triangles = int(triangles.shape[0])
        self.n_wall_points = int(points.shape[0])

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

    def _grid(self, entry, precision: int) -> str:
        """The XDMF of one snapshot: its particles (with the optional fields), and, where the
        file holds them, the contact network (lines between the partners' centres, with the
        forces per line) and the walls (triangles), grouped in one spatial collection."""
        name, time, n, extra, m, moving_walls = entry
        base = f"{self.path.name}:/snapshots/{name}"

        def item(path, dims, number="Float", prec=precision):
            return (f'<DataItem Dimensions="{dims}" NumberType="{number}" Precision="{prec}" '
                    f'Format="HDF">{path}</DataItem>')

        def attribute(label, path, dims, kind="Scalar", center="Node", number="Float",
                      prec=precision):
            return (f'        <Attribute Name="{label}" AttributeType="{kind}" '
                    f'Center="{center}">\n          {item(path, dims, number, prec)}\n'
                    f'        </Attribute>\n')

        geometry = (f'        <Geometry GeometryType="XYZ">\n          '
                    f'{item(base + "/x", f"{n} 3")}\n        </Geometry>\n')
        fields = [attribute("radius", f"{base}/radius", n),
                  attribute("id", f"{base}/id", n, number="Int", prec=8),
                  attribute("velocity", f"{base}/v", f"{n} 3", "Vector"),
                  attribute("angular_velocity", f"{base}/omega", f"{n} 3", "Vector")]
        for k in extra:
            if k == "contacts":
                fields.append(attribute("contacts", f"{base}/contacts", n, number="Int",
                                        prec=8))
            else:
                fields.append(attribute(k, f"{base}/{k}", f"{n} 3", "Vector"))
        particles = (f'        <Topology TopologyType="Polyvertex" NumberOfElements="{n}"/>\n'
                     + geometry + "".join(fields))
        parts = []
        if m:
            # ids are 0 .. N-1 in row order: a pair's ids are its rows in this snapshot's x
            parts.append(
                f'      <Grid Name="contacts" GridType="Uniform">\n'
                f'        <Topology TopologyType="Polyline" NodesPerElement="2" '
                f'NumberOfElements="{m}">\n          '
                f'{item(base + "/network/pair", f"{m} 2", "Int", 8)}\n        </Topology>\n'
                + geometry
                + attribute("normal_force", f"{base}/network/normal_force", m, center="Cell",
                            prec=8)
                + attribute("tangential_force", f"{base}/network/tangential_force",
                            f"{m} 3", "Vector", "Cell", prec=8) + '      </Grid>\n')
        if self.n_wall_triangles:
            walls = f"{self.path.name}:/walls"
            points = f"{base}/wall_points" if moving_walls else walls + "/points"
            parts.append(
                f'      <Grid Name="walls" GridType="Uniform">\n'
                f'        <Topology TopologyType="Triangle" '
                f'NumberOfElements="{self.n_wall_triangles}">\n          '
                f'{item(walls + "/triangles", f"{self.n_wall_triangles} 3", "Int", 8)}\n'
                f'        </Topology>\n        <Geometry GeometryType="XYZ">\n          '
                f'{item(points, f"{self.n_wall_points} 3", prec=8)}\n'
                f'        </Geometry>\n      </Grid>\n')
        if not parts:
            return (f'      <Grid Name="step {int(name)}" GridType="Uniform">\n'
                    f'        <Time Value="{time!r}"/>\n' + particles + "      </Grid>\n")
        return (f'      <Grid Name="step {int(name)}" GridType="Collection" '
                f'CollectionType="Spatial">\n        <Time Value="{time!r}"/>\n'
                f'      <Grid Name="particles" GridType="Uniform">\n' + particles
                + "      </Grid>\n" + "".join(parts) + "      </Grid>\n")

    _XDMF_HEAD = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n  <Domain>\n'
                  '    <Grid Name="particles" GridType="Collection" CollectionType="Temporal">\n')
    _XDMF_TAIL = "    </Grid>\n  </Domain>\n</Xdmf>\n"

    def _write_xdmf(self, precision: int) -> None:
        """Append the newest snapshot's grid (:class:`demflow.io.append.AppendableDocument`);
        the first snapshot of this writer writes the whole file, the earlier ones included."""
        if self._xdmf is None:
            self._xdmf = AppendableDocument(self.xdmf, self._XDMF_HEAD, self._XDMF_TAIL)
            self._xdmf.rewrite("".join(self._grid(entry, precision) for entry in self.entries))
            del self.entries[:]          # the file holds them
            return
        self._xdmf.append(self._grid(self.entries.pop(), precision))

    def close(self) -> None:
        if self.file:
            self.file.close()
            self.file = None


def _trim(f, from_step: int) -> int:
    """Remove the snapshots and totals rows from ``from_step`` on: a resumed run rewrites
    them. Returns how many snapshots were removed."""
    snaps = f["snapshots"]
    later = [name for name in sorted(snaps) if int(name) >= from_step]
    for name in later:
        del snaps[name]
    keep = int(np.sum(f["totals/step"][:] < from_step))
    for k in TOTAL_KEYS + tuple(k for k in FLOW_KEYS if k in f["totals"]):
        f["totals"][k].resize((keep,))
    if "wall_load" in f["totals"]:
        ds = f["totals/wall_load"]
        ds.resize((keep,) + ds.shape[1:])
    return len(later)
