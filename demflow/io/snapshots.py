"""HDF5 snapshots with an XDMF sidecar that ParaView opens.

Layout of ``snapshots.h5`` (SI units; rows ordered by global id):

    /                      attrs: demflow_version, units, scene (YAML text)
    /snapshots/<step>      datasets id (N,), x, v, omega (N, 3), radius (N,)
                           attrs step, time, ke_trans, ke_rot, pe_grav, pe_elastic, contacts
    /totals/<name>         one row per snapshot: step, time and every total above

The file is flushed after every snapshot, so a crash loses at most the snapshot in progress.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from .. import __version__

TOTAL_KEYS = ("step", "time", "ke_trans", "ke_rot", "pe_grav", "pe_elastic", "contacts",
              "wall_contacts")


class SnapshotWriter:
    """Writes snapshots; with ``from_step`` (a resumed run) an existing file is continued:
    snapshots from that step on, left by the run that stopped, are replaced."""

    def __init__(self, path: Path, scene_text: str, from_step: int | None = None):
        self.path = Path(path)
        self.xdmf = self.path.with_suffix(".xdmf")
        self.entries: list[tuple[str, float, int]] = []
        if from_step is not None and self.path.exists():
            self._continue(from_step)
            return
        self.file = h5py.File(self.path, "w")
        self.file.attrs["demflow_version"] = __version__
        self.file.attrs["units"] = "SI: m, kg, s, N, J"
        self.file.attrs["scene"] = scene_text
        self.file.create_group("snapshots")
        g = self.file.create_group("totals")
        for k in TOTAL_KEYS:
            g.create_dataset(k, shape=(0,), maxshape=(None,),
                             dtype=np.int64 if k in ("step", "contacts", "wall_contacts")
                             else np.float64)

    def _continue(self, from_step: int) -> None:
        self.file = h5py.File(self.path, "a")
        snaps = self.file["snapshots"]
        for name in sorted(snaps):
            if int(name) >= from_step:
                del snaps[name]
            else:
                self.entries.append((name, float(snaps[name].attrs["time"]),
                                     int(snaps[name]["id"].shape[0])))
        keep = int(np.sum(self.file["totals/step"][:] < from_step))
        for k in TOTAL_KEYS:
            self.file["totals"][k].resize((keep,))

    def write(self, step: int, time: float, gid, x, v, omega, radius, totals: dict) -> None:
        order = np.argsort(gid, kind="stable")
        name = f"{step:010d}"
        g = self.file["snapshots"].create_group(name)
        g.create_dataset("id", data=gid[order])
        g.create_dataset("x", data=x[order])
        g.create_dataset("v", data=v[order])
        g.create_dataset("omega", data=omega[order])
        g.create_dataset("radius", data=radius[order])
        g.attrs["step"] = step
        g.attrs["time"] = time
        row = dict(totals, step=step, time=time)
        for k in TOTAL_KEYS:
            g.attrs[k] = row[k]
            ds = self.file["totals"][k]
            ds.resize((ds.shape[0] + 1,))
            ds[-1] = row[k]
        self.file.flush()
        self.entries.append((name, time, int(gid.shape[0])))
        self._write_xdmf(x.dtype.itemsize)

    def _write_xdmf(self, precision: int) -> None:
        h5 = self.path.name
        grids = []
        for name, time, n in self.entries:
            base = f"{h5}:/snapshots/{name}"
            grids.append(f"""      <Grid Name="step {int(name)}" GridType="Uniform">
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
      </Grid>""")
        text = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0">\n  <Domain>\n'
                '    <Grid Name="particles" GridType="Collection" CollectionType="Temporal">\n'
                + "\n".join(grids) + "\n    </Grid>\n  </Domain>\n</Xdmf>\n")
        tmp = self.xdmf.with_suffix(".xdmf.tmp")
        tmp.write_text(text)
        tmp.replace(self.xdmf)

    def close(self) -> None:
        if self.file:
            self.file.close()
            self.file = None
