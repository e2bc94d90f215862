"""Write the STL meshes that the shipped configs use, into configs/geometry/.

    python tools/make_geometry.py            # all of them
    python tools/make_geometry.py --check    # exit 1 if a shipped file differs

hopper.stl: a flat-topped silo, a vertical cylinder of radius 50 mm from z = 69.3 mm to
z = 140 mm above a cone of half-angle 30 degrees down to a circular orifice of radius 10 mm
at z = 0 (lengths in m in the file). The surfaces are split into rings of triangles of
sides up to about 8 mm, so that each is small against the silo.

drum.stl: a drum about the y axis, radius 50 mm, depth 40 mm (y from -20 to 20 mm), 64 facets
around, closed by its two end plates (tools/bench_drum.py runs it in demflow and LIGGGHTS).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent.parent / "configs" / "geometry"

SILO_RADIUS = 0.05         # m
ORIFICE_RADIUS = 0.01      # m
HALF_ANGLE = 30.0          # degrees, of the cone from the vertical
SILO_TOP = 0.14            # m
SEGMENTS = 48              # around the axis


def ring(radius: float, z: float) -> np.ndarray:
    phi = np.linspace(0.0, 2.0 * math.pi, SEGMENTS, endpoint=False)
    return np.stack([radius * np.cos(phi), radius * np.sin(phi), np.full(SEGMENTS, z)], axis=1)


def band(lower: np.ndarray, upper: np.ndarray) -> list:
    """The triangles between two rings of the same number of points, normals inwards."""
    tri = []
    for a in range(SEGMENTS):
        b = (a + 1) % SEGMENTS
        tri.append([lower[a], upper[a], lower[b]])
        tri.append([lower[b], upper[a], upper[b]])
    return tri


def surface(profile) -> np.ndarray:
    """A surface of revolution about z through the (radius, z) points of ``profile``."""
    rings = [ring(r, z) for r, z in profile]
    tri = []
    for lo, hi in zip(rings[:-1], rings[1:]):
        tri += band(lo, hi)
    return np.asarray(tri, dtype=np.float64)


def hopper() -> np.ndarray:
    cone_top = (SILO_RADIUS - ORIFICE_RADIUS) / math.tan(math.radians(HALF_ANGLE))
    cone = [(ORIFICE_RADIUS + (SILO_RADIUS - ORIFICE_RADIUS) * s, cone_top * s)
            for s in np.linspace(0.0, 1.0, 11)]
    wall = [(SILO_RADIUS, cone_top + (SILO_TOP - cone_top) * s) for s in np.linspace(0, 1, 11)]
    return surface(cone + wall[1:])


DRUM_RADIUS = 0.05         # m
DRUM_DEPTH = 0.04          # m, along y
DRUM_SEGMENTS = 64


def drum() -> np.ndarray:
    """A drum about the y axis: its side and its two end plates (each in rings)."""
    phi = np.linspace(0.0, 2.0 * math.pi, DRUM_SEGMENTS, endpoint=False)

    def ring(radius, y):
        return np.stack([radius * np.cos(phi), np.full(DRUM_SEGMENTS, y),
                         radius * np.sin(phi)], axis=1)

    def between(lower, upper):
        tri = []
        for a in range(DRUM_SEGMENTS):
            b = (a + 1) % DRUM_SEGMENTS
            tri += [[lower[a], upper[a], lower[b]], [lower[b], upper[a], upper[b]]]
        return tri

    half = 0.5 * DRUM_DEPTH
    tri = []
    side = [ring(DRUM_RADIUS, y) for y in np.linspace(-half, half, 6)]
    for lo, hi in zip(side[:-1], side[1:]):
        tri += between(lo, hi)
    for y in (-half, half):
        rings = [ring(DRUM_RADIUS * s, y) for s in np.linspace(0.2, 1.0, 5)]
        centre = np.array([0.0, y, 0.0])
        for a in range(DRUM_SEGMENTS):
            tri.append([centre, rings[0][a], rings[0][(a + 1) % DRUM_SEGMENTS]])
        for lo, hi in zip(rings[:-1], rings[1:]):
            tri += between(lo, hi)
    return np.asarray(tri, dtype=np.float64)


MESHES = {"hopper.stl": hopper, "drum.stl": drum}


def write(path: Path, tri: np.ndarray) -> None:
    from stl import Mode
    from stl import mesh as stl_mesh

    m = stl_mesh.Mesh(np.zeros(tri.shape[0], dtype=stl_mesh.Mesh.dtype))
    m.vectors[:] = tri
    m.update_normals()
    m.save(str(path), mode=Mode.BINARY)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare with the shipped files")
    args = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    from stl import mesh as stl_mesh

    stale = []
    for name, make in MESHES.items():
        tri = make()
        path = OUT / name
        shipped = stl_mesh.Mesh.from_file(str(path)).vectors if path.exists() else None
        current = shipped is not None and np.array_equal(shipped, tri.astype(np.float32))
        if args.check:
            if not current:
                stale.append(name)
            continue
        if current:          # the file's header holds a date: leave an equal mesh as it is
            print(f"{path}: up to date")
            continue
        write(path, tri)
        print(f"{path}: {tri.shape[0]} triangles")
    if stale:
        print(f"out of date: {', '.join(stale)} (run python tools/make_geometry.py)")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
