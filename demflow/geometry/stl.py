"""Triangle meshes from STL files (ASCII or binary), read with numpy-stl, checked, and placed.

Checks, each an error with status 2 that names the file (and the triangle): a file that is
missing, empty, truncated or not STL; a mesh without triangles; non-finite vertices. A
degenerate triangle (area below 1e-12 of the square of the mesh's longest edge, or two
corners that merge) is dropped with a warning, as LIGGGHTS' ``fix mesh/surface`` warns of
them: it has no normal, and touching it is touching its neighbours.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .motion import rotation_matrix

DEGENERATE_AREA = 1e-12     # of the square of the mesh's longest edge
BINARY_HEADER = 84          # bytes: 80 of header and a uint32 count
BINARY_RECORD = 50          # bytes per triangle


class MeshWarning(UserWarning):
    """A mesh was read with a change (degenerate triangles dropped)."""


def resolve(file: str, base: Path) -> Path:
    p = Path(file)
    return p if p.is_absolute() else base / p


def read_triangles(path: Path, where: str) -> np.ndarray:
    """The triangles of an STL file, (T, 3, 3) float64, in the file's units."""
    from stl import mesh as stl_mesh

    if not path.is_file():
        raise ConfigError(f"{where}: mesh file '{path}' not found")
    size = path.stat().st_size
    if size == 0:
        raise ConfigError(f"{where}: mesh file '{path}' is empty")
    with open(path, "rb") as f:
        head = f.read(BINARY_HEADER)
    ascii_like = head[:5].lower() == b"solid" and b"facet" in path.read_bytes()[:4096]
    if not ascii_like:
        if size < BINARY_HEADER:
            raise ConfigError(f"{where}: mesh file '{path}' is truncated ({size} bytes; a binary "
                              f"STL has at least {BINARY_HEADER})")
        count = int(np.frombuffer(head[80:84], dtype="<u4")[0])
        expected = BINARY_HEADER + BINARY_RECORD * count
        if size < expected:
            raise ConfigError(f"{where}: mesh file '{path}' is truncated: its header announces "
                              f"{count} triangles ({expected} bytes), the file has {size} bytes")
    try:
        with np.errstate(invalid="ignore", over="ignore"):   # non-finite vertices: below
            m = stl_mesh.Mesh.from_file(str(path), calculate_normals=False)
    except (ValueError, AssertionError, OSError, TypeError, IndexError, RuntimeError) as exc:
        raise ConfigError(f"{where}: mesh file '{path}' is not a readable STL file (ASCII or "
                          f"binary): {exc}") from None
    tri = np.asarray(m.vectors, dtype=np.float64).reshape(-1, 3, 3)
    if tri.shape[0] == 0:
        raise ConfigError(f"{where}: mesh file '{path}' holds no triangles")
    bad = ~np.isfinite(tri).all(axis=(1, 2))
    if bad.any():
        t = int(np.flatnonzero(bad)[0])
        raise ConfigError(f"{where}: mesh file '{path}': triangle {t} has a non-finite vertex "
                          f"({tri[t].tolist()}); {int(bad.sum())} triangle(s) in all")
    return tri


def place(tri: np.ndarray, scale: float, rotate, translate) -> np.ndarray:
    """Scaled by ``scale``, rotated by ``rotate`` (a schema Rotation, degrees), moved."""
    out = tri * scale
    if rotate is not None:
        r = rotation_matrix(rotate.axis, math.radians(rotate.angle))
        out = out @ r.T
    return out + np.asarray(translate, dtype=np.float64)


def drop_degenerate(tri: np.ndarray, where: str, path: Path) -> np.ndarray:
    """The triangles with an area, and a warning naming those dropped."""
    edges = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)
    longest = float(edges.max())
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = area > DEGENERATE_AREA * longest * longest
    if not keep.all():
        gone = np.flatnonzero(~keep)
        listed = ", ".join(str(int(t)) for t in gone[:10]) + (" ..." if len(gone) > 10 else "")
        warnings.warn(f"{where}: mesh file '{path}': dropped {len(gone)} degenerate "
                      f"(zero-area) triangle(s): {listed}", MeshWarning, stacklevel=2)
    if not keep.any():
        raise ConfigError(f"{where}: mesh file '{path}': every triangle is degenerate (zero area)")
    return tri[keep]


def load_mesh(spec, base: Path, where: str) -> tuple[np.ndarray, Path]:
    """A scene's ``walls.meshes`` entry as placed triangles (T, 3, 3) in metres."""
    path = resolve(spec.file, base)
    tri = read_triangles(path, where)
    tri = place(tri, spec.scale, spec.rotate, spec.translate)
    return drop_degenerate(tri, where, path), path
