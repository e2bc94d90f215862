"""Every wall of a scene as the wall row reads it: the analytic walls (the box's planes, the
listed planes, the cylinders; rows of ``geo``) and the triangle meshes (:class:`MeshSet`), with
their poses at any time.

The geometry is the same on every rank (it is small, and a function of time alone), so no
wall ever needs to travel between ranks.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..kernels import wall_rows as W
from .motion import RigidMotion


# mesh contacts a particle can hold at once, each with its own spring (a sphere in the
# corner of three faces holds three)
MESH_SLOTS = 6


def analytic_walls(scene):
    """(geo rows (n, G_COLUMNS) in the reference pose, motions, names) of the box's planes,
    the listed planes and the cylinders, in that order."""
    rows, motions, names = [], [], []
    if scene.walls.box:
        lo, hi = scene.domain.lo, scene.domain.hi
        faces = scene.box_face_names()      # none where the domain repeats or is open
        for d, axis in enumerate("xyz"):
            for point, sign, side in ((lo, 1.0, "lo"), (hi, -1.0, "hi")):
                if f"{axis}-{side}" not in faces:
                    continue
                e = [0.0, 0.0, 0.0]
                e[d] = sign
                rows.append(_plane_row(point, e))
                motions.append(None)
                names.append(f"box {axis}-{side}")
    for k, p in enumerate(scene.walls.planes):
        rows.append(_plane_row(p.point, p.normal))
        motions.append(RigidMotion.from_scene(p.motion, default_origin=p.point))
        names.append(f"plane {k}")
    for k, c in enumerate(scene.walls.cylinders):
        row = np.zeros(W.G_COLUMNS)
        row[W.G_KIND] = W.K_CYLINDER
        row[W.G_POINT:W.G_POINT + 3] = c.point
        row[W.G_DIR:W.G_DIR + 3] = c.axis
        row[W.G_RADIUS] = c.radius
        row[W.G_SIDE] = 1.0 if c.inside else -1.0
        row[W.G_LO], row[W.G_HI] = c.length if c.length is not None else (-math.inf, math.inf)
        row[W.G_ORIGIN:W.G_ORIGIN + 3] = c.point
        rows.append(row)
        motions.append(RigidMotion.from_scene(c.motion, default_axis=c.axis,
                                              default_origin=c.point))
        names.append(f"cylinder {k}")
    return np.array(rows, dtype=np.float64).reshape(-1, W.G_COLUMNS), motions, names


def wall_gaps(geo, q, x) -> np.ndarray:
    """Distance (m) from each centre x (n, 3) to analytic wall q's surface (+inf where it
    cannot be touched), as :func:`wall_rows.slot_gap` computes it."""
    g = geo[q]
    rel = x - g[W.G_POINT:W.G_POINT + 3]
    along = rel @ g[W.G_DIR:W.G_DIR + 3]
    if g[W.G_KIND] == W.K_PLANE:
        return along
    rho = np.linalg.norm(rel - along[:, None] * g[None, W.G_DIR:W.G_DIR + 3], axis=1)
    d = g[W.G_SIDE] * (g[W.G_RADIUS] - rho)
    off = (along < g[W.G_LO]) | (along > g[W.G_HI]) | (rho == 0.0)
    return np.where(off, np.inf, d)


class WallSet:
    def __init__(self, scene, base: Path | None = None, meshes=None):
        """``meshes``: the placed triangles of ``walls.meshes`` (read from their files when
        None, relative to ``base``)."""
        self.scene = scene
        lo, hi = scene.domain.lo, scene.domain.hi
        # the domain's corners, which bound how far a turning wall's surface moves in it
        self.corners = np.array([[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])
                                 for c in (lo[2], hi[2])], dtype=np.float64)
        self.ref_geo, motions, names = analytic_walls(scene)
        self.geo = self.ref_geo.copy()
        self.motions = motions
        self.names = names
        self.files = []
        self.mesh = None
        if scene.walls.meshes:
            from .mesh import MeshSet
            from .stl import load_mesh

            if meshes is None:
                meshes = []
                for k, spec in enumerate(scene.walls.meshes):
                    tri, path = load_mesh(spec, base or Path("."), f"walls.meshes[{k}]")
                    meshes.append(tri)
                    self.files.append(str(path))
            self.mesh = MeshSet(
                [(tri, RigidMotion.from_scene(spec.motion))
                 for tri, spec in zip(meshes, scene.walls.meshes)],
                [spec.file for spec in scene.walls.meshes])
            self.mesh_triangles = [np.asarray(t) for t in meshes]
        self._overlap_pad = 0.0      # m: the largest radius that overlapping() was asked for
        self.time = 0.0
        self._posed = False
        self.pose(0.0)
        self.mark_built()

    @property
    def n_analytic(self) -> int:
        return self.geo.shape[0]

    @property
    def n_meshes(self) -> int:
        return 0 if self.mesh is None else len(self.mesh.names)

    @property
    def n_walls(self) -> int:
        """Walls whose loads are reported: each analytic wall, and each mesh."""
        return self.n_analytic + self.n_meshes

    @property
    def any(self) -> bool:
        return self.n_walls > 0

    @property
    def moving(self) -> bool:
        return any(m is not None for m in self.motions) or (self.mesh is not None
                                                            and self.mesh.moving)

    def wall_names(self) -> list[str]:
        return self.names + [f"mesh {k} ({n})" for k, n in
                             enumerate(self.mesh.names if self.mesh else [])]

    def pose(self, t: float) -> None:
        """Every wall at time t (s): positions, normals, and the rates of the row. The poses
        are functions of t alone: a second call at the same time changes nothing."""
        if t == self.time and self._posed:
            return
        self._posed = True
        self.time = t
        for q, motion in enumerate(self.motions):
            if motion is None:
                continue
            ref = self.ref_geo[q]
            g = self.geo[q]
            g[W.G_POINT:W.G_POINT + 3] = motion.place(ref[None, W.G_POINT:W.G_POINT + 3], t)[0]
            g[W.G_DIR:W.G_DIR + 3] = motion.turn(ref[None, W.G_DIR:W.G_DIR + 3], t)[0]
            vel, omega, origin = motion.rates(t)
            g[W.G_VEL:W.G_VEL + 3] = vel
            g[W.G_OMEGA:W.G_OMEGA + 3] = omega
            g[W.G_ORIGIN:W.G_ORIGIN + 3] = origin
        if self.mesh is not None and self.mesh.moving:
            self.mesh.pose(t)

    def mark_built(self) -> None:
        """The poses at a list build, against which :meth:`moved` measures."""
        self._built_geo = self.geo.copy()
        self._built_time = self.time

    @property
    def built_time(self) -> float:
        """The time (s) of the poses at the last list build."""
        return self._built_time

    def moved(self) -> float:
        """A bound on how far (m) any wall surface has moved, inside the domain, since the last
        list build: a rebuild is due when it passes skin/2, as for particles."""
        if not self.moving:
            return 0.0
        corners = self.corners
        worst = 0.0
        for q, motion in enumerate(self.motions):
            if motion is None:
                continue
            # in floats: this runs every step, on a few walls
            old, new = self._built_geo[q].tolist(), self.geo[q].tolist()
            p0, p1 = W.G_POINT, W.G_DIR
            step = [new[p0 + a] - old[p0 + a] for a in range(3)]
            axis = new[p1:p1 + 3]
            along = step[0] * axis[0] + step[1] * axis[1] + step[2] * axis[2]
            # a plane moves only along its normal, an infinite cylinder only across its axis:
            # a conveyor's plane or a drum turning about its own axis stays where it is
            if new[W.G_KIND] == W.K_PLANE:
                shift = abs(along)
            elif math.isfinite(new[W.G_LO]):       # its ends move with it
                shift = math.sqrt(sum(c * c for c in step))
            else:
                shift = math.sqrt(sum((step[a] - along * axis[a]) ** 2 for a in range(3)))
            turn = math.sqrt(sum((axis[a] - old[p1 + a]) ** 2 for a in range(3)))
            if turn == 0.0:
                worst = max(worst, shift)
                continue
            reach = float(np.max(np.linalg.norm(corners - self.geo[q, p0:p0 + 3], axis=1)))
            worst = max(worst, shift + turn * reach)
        if self.mesh is not None and self.mesh.moving:
            worst = max(worst, self.mesh.moved(self._built_time, self.time))
        return worst

    def overlapping(self, x: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """Whether each sphere (centres x (n, 3), radii (n,), m) overlaps a wall in its
        present pose: closer to a plane, a cylinder or a triangle than its radius."""
        x = np.asarray(x, dtype=np.float64)
        hit = np.zeros(x.shape[0], dtype=bool)
        if x.shape[0] == 0:
            return hit
        for q in range(self.geo.shape[0]):
            hit |= wall_gaps(self.geo, q, x) < radius
        if self.mesh is not None:
            from ..kernels.mesh_search import nearest_triangles

            # a grid per largest radius asked for would be made anew for each batch: the
            # scene's largest radius bounds every batch's
            pad = self._overlap_pad = max(float(radius.max()), self._overlap_pad)
            offsets, tris = self.mesh.candidates(x.shape[0], x, radius, 0.0, pad)
            if tris.size:
                dist, _ = nearest_triangles(x.shape[0], x, offsets, tris, self.mesh.tri_f)
                hit |= dist < radius
        return hit

    def check_initial(self, x, radius, tol: float, r_max: float) -> None:
        """Refuse particles that overlap a mesh by more than ``tol`` of their radius at the
        start (ConfigError naming the particle, the mesh and the triangle)."""
        if self.mesh is None or x.shape[0] == 0:
            return
        from ..errors import ConfigError
        from ..kernels.mesh_search import nearest_triangles

        offsets, tris = self.mesh.candidates(x.shape[0], x, radius, 0.0, r_max)
        if tris.size == 0:
            return
        dist, nearest = nearest_triangles(x.shape[0], x, offsets, tris, self.mesh.tri_f)
        over = np.flatnonzero((radius - dist) > tol * radius)
        if over.size == 0:
            return
        lines = []
        for i in over[:10]:
            t = int(nearest[i])
            k = int(self.mesh.tri_mesh[t])
            first = int(np.flatnonzero(self.mesh.tri_mesh == k)[0])
            lines.append(f"walls.meshes[{k}] ({self.mesh.names[k]}): particle id {int(i)} at "
                         f"{x[i].tolist()} m overlaps triangle {t - first} by "
                         f"{(radius[i] - dist[i]) / radius[i]:.3g} of its radius; expected at "
                         f"most {tol:g} (checks.max_initial_overlap): the mesh passes through "
                         f"the particles")
        if over.size > 10:
            lines.append(f"... and {over.size - 10} more")
        raise ConfigError(lines)

    def describe(self) -> list[str]:
        """One line per wall: what it is and how it moves."""
        lines = []
        for q, name in enumerate(self.names):
            g = self.ref_geo[q]
            motion = self.motions[q]
            if g[W.G_KIND] == W.K_PLANE:
                what = (f"plane through {list(map(float, g[1:4]))} m, normal "
                        f"{list(map(float, g[4:7]))}")
            else:
                ends = ("infinite" if not math.isfinite(g[W.G_LO])
                        else f"from {g[W.G_LO]:g} to {g[W.G_HI]:g} m along the axis")
                what = (f"cylinder of radius {g[W.G_RADIUS]:g} m, axis {list(map(float, g[4:7]))} "
                        f"through {list(map(float, g[1:4]))} m, particles "
                        f"{'inside' if g[W.G_SIDE] > 0 else 'outside'}, {ends}")
            lines.append(f"{name}: {what}; {motion.describe() if motion else 'at rest'}")
        if self.mesh is not None:
            for k, name in enumerate(self.mesh.names):
                motion = self.mesh.motions[k]
                lines.append(f"mesh {k}: {name}, {self.mesh.counts[k]} triangles; "
                             f"{motion.describe() if motion else 'at rest'}")
        return lines


def _plane_row(point, normal) -> np.ndarray:
    row = np.zeros(W.G_COLUMNS)
    row[W.G_KIND] = W.K_PLANE
    row[W.G_POINT:W.G_POINT + 3] = point
    row[W.G_DIR:W.G_DIR + 3] = normal
    row[W.G_ORIGIN:W.G_ORIGIN + 3] = point     # the torque's reference point
    return row
