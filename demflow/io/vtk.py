"""VTK output for tools beyond ParaView's XDMF reader: ``vtk/step_N.vtp`` per snapshot (VTK
XML PolyData: the particles as vertices with radius, id, velocity, angular velocity and the
optional fields as point data; the contact network, when written, as lines between the
partners' centres with the forces as cell data) and ``snapshots.pvd``, the time series that
ParaView, VisIt and pyvista open. Written with VTK's own writer (``pip install vtk``),
binary and zlib-compressed. Rows are ordered by particle id. Rank 0 writes (the rows are
gathered to it).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .append import AppendableDocument

PVD_HEAD = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="1.0" '
            'byte_order="LittleEndian">\n  <Collection>\n')
PVD_TAIL = "  </Collection>\n</VTKFile>\n"


def _vtk():
    try:
        from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
        from vtkmodules.vtkCommonCore import vtkPoints
        from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
        from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter
    except ImportError:
        raise ConfigError("output.snapshots.vtk needs VTK: pip install vtk (or "
                          "pip install -e \".[vtk]\")") from None
    return (numpy_to_vtk, numpy_to_vtkIdTypeArray, vtkPoints, vtkCellArray, vtkPolyData,
            vtkXMLPolyDataWriter)


class VtkSeries:
    def __init__(self, out_dir: Path, resumed_at: int | None = None):
        self.lib = _vtk()
        self.folder = Path(out_dir) / "vtk"
        self.folder.mkdir(parents=True, exist_ok=True)
        self.pvd = Path(out_dir) / "snapshots.pvd"
        self.datasets: list[tuple[float, str]] = []
        self._doc = None
        if resumed_at is not None and self.pvd.exists():
            import re

            for t, name in re.findall(r'timestep="([^"]+)"[^>]*file="([^"]+)"',
                                      self.pvd.read_text()):
                if int(Path(name).stem.split("_")[-1]) < resumed_at:
                    self.datasets.append((float(t), name))
        self._write_pvd()

    def write(self, step, time, gid, x, v, omega, radius, extra: dict, network) -> Path:
        (numpy_to_vtk, to_ids, vtkPoints, vtkCellArray, vtkPolyData,
         vtkXMLPolyDataWriter) = self.lib
        order = np.argsort(gid, kind="stable")
        n = int(gid.shape[0])
        poly = vtkPolyData()
        pts = vtkPoints()
        pts.SetData(numpy_to_vtk(np.ascontiguousarray(x[order], dtype=np.float64), deep=True))
        poly.SetPoints(pts)
        verts = vtkCellArray()
        verts.SetData(to_ids(np.arange(n + 1, dtype=np.int64), deep=True),
                      to_ids(np.arange(n, dtype=np.int64), deep=True))
        poly.SetVerts(verts)
        columns = {"radius": radius, "id": gid, "velocity": v, "angular_velocity": omega,
                   **extra}
        for name, arr in columns.items():
            a = np.ascontiguousarray(np.asarray(arr)[order])
            a = a.astype(np.int64 if a.dtype.kind in "iu" else np.float64)
            data = numpy_to_vtk(a, deep=True)
            data.SetName(name)
            poly.GetPointData().AddArray(data)
        if network is not None and network[0].shape[0]:
            pairs, normal, tangential = network
            m = int(pairs.shape[0])
            lines = vtkCellArray()
            lines.SetData(to_ids(np.arange(0, 2 * m + 1, 2, dtype=np.int64), deep=True),
                          to_ids(np.ascontiguousarray(pairs.reshape(-1), dtype=np.int64),
                                 deep=True))
            poly.SetLines(lines)
            # cell data run over verts first, then lines: the particles' rows hold zeros
            for name, arr in (("normal_force", normal), ("tangential_force", tangential)):
                a = np.zeros((n + m,) + arr.shape[1:])
                a[n:] = arr
                data = numpy_to_vtk(a, deep=True)
                data.SetName(name)
                poly.GetCellData().AddArray(data)
        name = f"step_{step:010d}.vtp"
        path = self.folder / name
        tmp = path.with_name("." + name + ".tmp")
        w = vtkXMLPolyDataWriter()
        w.SetFileName(str(tmp))
        w.SetInputData(poly)
        w.SetDataModeToBinary()
        w.SetCompressorTypeToZLib()
        if not w.Write():
            raise OSError(28, f"VTK could not write {path}")
        os.replace(tmp, path)
        again = any(f == f"vtk/{name}" for _, f in self.datasets)
        self.datasets = [(t, f) for t, f in self.datasets if f != f"vtk/{name}"]
        self.datasets.append((float(time), f"vtk/{name}"))
        self._write_pvd(newest=not again)
        return path

    def _write_pvd(self, newest: bool = False) -> None:
        """The series file: written whole at the start (or when a step is written again),
        then each snapshot's line appended before the closing tags."""
        def line(t, f):
            return f'    <DataSet timestep="{t!r}" group="" part="0" file="{f}"/>\n'

        if newest and self._doc is not None:
            self._doc.append(line(*self.datasets[-1]))
            return
        self._doc = AppendableDocument(self.pvd, PVD_HEAD, PVD_TAIL)
        self._doc.rewrite("".join(line(t, f) for t, f in self.datasets))

    def close(self) -> None:
        pass
