"""Triangle meshes as the wall row reads them: shared vertices, the triangles across each
edge, the lowest-id triangle at each vertex, flat edges and vertices, and the per-pose arrays
(vertex copies, normals, in-plane edge normals) of :mod:`demflow.kernels.wall_rows`.

Vertices of an STL file are stored once per triangle; they are merged where their
coordinates agree to 1e-9 of the mesh's extent, which recovers the mesh's edges. An edge
shared by more than two triangles (a non-manifold mesh) is treated as a boundary edge of each,
with a warning: a sphere touching it may then feel more than one contact.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from ..kernels import wall_rows as W
from ..kernels import mesh_search
from ..kernels.mesh_search import pose_triangles
from .stl import MeshWarning

MERGE = 1e-9        # of the mesh's extent: vertices closer than this are one
COPLANAR = 1e-12    # 1 - |n1 . n2| below this: two triangles are coplanar


def merge_vertices(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), faces (T, 3)) of triangles (T, 3, 3); the first coordinates met
    stand for each merged vertex."""
    pts = tri.reshape(-1, 3)
    extent = float(np.max(pts.max(axis=0) - pts.min(axis=0))) or 1.0
    key = np.round((pts - pts.min(axis=0)) / (MERGE * extent)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)          # vertex ids in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return pts[first[order]].copy(), rank[inverse.reshape(-1)].reshape(-1, 3)


class MeshSet:
    """Every mesh of the scene as one set of triangles (ids ascending mesh by mesh)."""

    def __init__(self, meshes, names):
        """``meshes``: (triangles (T, 3, 3) in the reference pose, RigidMotion or None)."""
        self.names = list(names)
        self.motions = [m for _, m in meshes]
        verts, faces, owner, eps = [], [], [], []
        base = 0
        for k, (tri, _) in enumerate(meshes):
            v, f = merge_vertices(tri)
            ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
            f = f[ok]
            verts.append(v)
            faces.append(f + base)
            owner.append(np.full(len(f), k, dtype=np.int64))
            longest = np.linalg.norm(v[f[:, [1, 2, 0]]] - v[f], axis=2).max()
            eps.append(np.full(len(f), W.REGION_EPS * longest))
            base += len(v)
        self.ref_verts = np.concatenate(verts) if verts else np.zeros((0, 3))
        self.faces = np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64)
        self.tri_mesh = np.concatenate(owner) if owner else np.zeros(0, dtype=np.int64)
        self.eps = np.concatenate(eps) if eps else np.zeros(0)
        self.vert_mesh = np.zeros(len(self.ref_verts), dtype=np.int64)
        self.vert_mesh[self.faces.reshape(-1)] = np.repeat(self.tri_mesh, 3)
        self.counts = [int(np.sum(self.tri_mesh == k)) for k in range(len(meshes))]
        self._topology()
        self.verts = self.ref_verts.copy()
        self.tri_f = np.zeros((len(self.faces), W.T_COLUMNS))
        self.mesh_motion = np.zeros((len(meshes), W.M_COLUMNS))
        self._vert_rows = [np.flatnonzero(self.vert_mesh == k) for k in range(len(meshes))]
        self._tri_rows = [np.flatnonzero(self.tri_mesh == k) for k in range(len(meshes))]
        self._frame()
        self._flatness()
        self._frame()
        self.ref_tri_f = self.tri_f.copy()
        self._grids = {}          # pad (m) -> each mesh's grid, made once (see candidates)
        self._reaches = [None] * len(meshes)
        self.time = None
        self.pose(0.0)

    @property
    def n_triangles(self) -> int:
        return len(self.faces)

    def _topology(self):
        f = self.faces
        t_count = len(f)
        tri_i = np.zeros((t_count, W.I_COLUMNS), dtype=np.int64)
        tri_i[:, W.I_V:W.I_V + 3] = f
        tri_i[:, W.I_NBR:W.I_NBR + 3] = -1
        tri_i[:, W.I_MESH] = self.tri_mesh
        a = f
        b = f[:, [1, 2, 0]]
        tri_i[:, W.I_ANCHOR:W.I_ANCHOR + 3] = np.minimum(a, b)
        edges = {}
        for t in range(t_count):
            for k in range(3):
                key = (min(a[t, k], b[t, k]), max(a[t, k], b[t, k]))
                edges.setdefault(key, []).append((t, k))
        odd = 0
        for users in edges.values():
            if len(users) == 2:
                (t1, k1), (t2, k2) = users
                tri_i[t1, W.I_NBR + k1], tri_i[t1, W.I_NBR_EDGE + k1] = t2, k2
                tri_i[t2, W.I_NBR + k2], tri_i[t2, W.I_NBR_EDGE + k2] = t1, k1
            elif len(users) > 2:
                odd += 1
        if odd:
            warnings.warn(f"{odd} mesh edge(s) shared by more than two triangles (a non-manifold "
                          "mesh): each is a boundary edge of its triangles", MeshWarning,
                          stacklevel=3)
        n_v = len(self.ref_verts)
        lowest = np.full(n_v, t_count, dtype=np.int64)
        np.minimum.at(lowest, f.reshape(-1), np.repeat(np.arange(t_count), 3))
        tri_i[:, W.I_OWN_VERTEX:W.I_OWN_VERTEX + 3] = (lowest[f] == np.arange(t_count)[:, None])
        adj = [set() for _ in range(n_v)]
        for (p, q) in edges:
            adj[p].add(q)
            adj[q].add(p)
        self.vert_off = np.zeros(n_v + 1, dtype=np.int64)
        self.vert_off[1:] = np.cumsum([len(s) for s in adj])
        self.vert_adj = np.array([q for s in adj for q in sorted(s)], dtype=np.int64)
        self.tri_i = tri_i
        self._incident = [[] for _ in range(n_v)]
        for t in range(t_count):
            for k in range(3):
                self._incident[f[t, k]].append(t)

    def _flatness(self):
        """Flat edges and vertices (rigid motion keeps them so): where the contact takes the
        face's normal, and where the two edge normals are made exact negatives."""
        n = self.tri_f[:, W.T_N:W.T_N + 3]
        tri_i = self.tri_i
        for t in range(len(self.faces)):
            for k in range(3):
                nb = tri_i[t, W.I_NBR + k]
                if nb >= 0 and 1.0 - abs(float(n[t] @ n[nb])) < COPLANAR:
                    tri_i[t, W.I_FLAT_EDGE + k] = 1
                v = self.faces[t, k]
                if all(1.0 - abs(float(n[t] @ n[s])) < COPLANAR for s in self._incident[v]):
                    tri_i[t, W.I_FLAT_VERTEX + k] = 1

    def pose(self, t: float) -> None:
        """Move every moving mesh to its pose at time t (s): its vertices placed, its normals
        and edge normals turned from the reference pose's (a rigid motion keeps a mesh's shape;
        :func:`~demflow.kernels.mesh_search.pose_triangles`)."""
        self.time = t
        for k, motion in enumerate(self.motions):
            if motion is None:
                continue
            vel, omega, origin = motion.rates(t)
            self.mesh_motion[k, W.M_VEL:W.M_VEL + 3] = vel
            self.mesh_motion[k, W.M_OMEGA:W.M_OMEGA + 3] = omega
            self.mesh_motion[k, W.M_ORIGIN:W.M_ORIGIN + 3] = origin
            r, shift = motion.transform(t)
            pose_triangles(self._vert_rows[k], self.ref_verts, r, motion.origin, shift,
                           self._tri_rows[k], self.ref_tri_f, self.faces, self.verts, self.tri_f)

    def moved(self, t0: float, t1: float) -> float:
        """How far (m) any vertex moved between the poses at times t0 and t1 (s): a rigid
        motion of one axis turns by Omega dtau and shifts by V dtau, which moves a point at
        distance rho from the axis by at most 2 |sin(Omega dtau / 2)| rho + |V| |dtau|
        (the chord of its circle plus the shift), rho at most the mesh's farthest vertex."""
        worst = 0.0
        for k, motion in enumerate(self.motions):
            if motion is None:
                continue
            dtau = motion.elapsed(t1) - motion.elapsed(t0)
            chord = 2.0 * abs(math.sin(0.5 * motion.omega * dtau)) * self._reach(k)
            worst = max(worst, chord + float(np.linalg.norm(motion.velocity)) * abs(dtau))
        return worst

    def _reach(self, k: int) -> float:
        """rho_max (m): mesh k's farthest reference vertex from its motion's axis."""
        if self._reaches[k] is None:
            m = self.motions[k]
            q = self.ref_verts[self._vert_rows[k]] - m.origin
            rho = np.linalg.norm(q - np.outer(q @ m.axis, m.axis), axis=1)
            # the rounding of the poses is far below this bound's use (skin / 2)
            self._reaches[k] = float(rho.max(initial=0.0))
        return self._reaches[k]

    def candidates(self, n, x, radius, reach: float, pad: float):
        """(offsets (n + 1), triangle ids): the triangles of the present pose within
        R + ``reach`` (m) of each of the first n centres ``x``, ascending; ``pad`` (m) bounds
        R + reach. Each mesh's grid is made once per pad in its reference pose
        (:mod:`demflow.kernels.mesh_search`): a moving mesh is searched by carrying the
        centres back along its motion, p0 = R^T (p - O - shift) + O."""
        grids = self.search_grids(pad)
        x = np.asarray(x[:n], dtype=np.float64)
        centres = [x if m is None or self.time is None
                   else np.ascontiguousarray(m.back(x, self.time)) for m in self.motions]
        return mesh_search.candidates(grids, centres, n, x, np.asarray(radius, dtype=np.float64),
                                      reach, self.tri_f)

    def search_grids(self, pad: float) -> list:
        """Each mesh's :class:`~demflow.kernels.mesh_search.MeshGrid` for the reach ``pad``
        (m), in its reference pose: made once per pad."""
        grids = self._grids.get(pad)
        if grids is None:
            if len(self._grids) >= 4:          # a few pads are in use: the list's and checks'
                self._grids.clear()
            grids = [mesh_search.MeshGrid(self.ref_tri_f, rows, pad) for rows in self._tri_rows]
            self._grids[pad] = grids
        return grids

    def reference_frames(self) -> list:
        """Per mesh, None where a centre's reference-frame position is the centre itself (a
        mesh at rest, or no pose yet), else (R, O + shift, O) of the present pose: a centre p
        goes back as (p - (O + shift)) R + O (:meth:`RigidMotion.back`)."""
        frames = []
        for m in self.motions:
            if m is None or self.time is None:
                frames.append(None)
                continue
            r, shift = m.transform(self.time)
            frames.append((np.ascontiguousarray(r, dtype=np.float64), m.origin + shift,
                           np.asarray(m.origin, dtype=np.float64)))
        return frames

    def _frame(self) -> None:
        """The per-triangle arrays of the current vertices (at construction)."""
        v = self.verts[self.faces]                       # (T, 3, 3)
        tf = self.tri_f
        tf[:, W.T_A:W.T_A + 9] = v.reshape(-1, 9)
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        n /= np.linalg.norm(n, axis=1)[:, None]
        tf[:, W.T_N:W.T_N + 3] = n
        for k in range(3):
            e = v[:, (k + 1) % 3] - v[:, k]
            m = np.cross(n, e)
            tf[:, W.T_M + 3 * k:W.T_M + 3 * k + 3] = m / np.linalg.norm(m, axis=1)[:, None]
        tf[:, W.T_EPS] = self.eps
        # across a flat edge the neighbour's edge normal is this one's negation, exactly
        # (the lower-id triangle's is kept; a source is never a target, so the order of the
        # assignments does not matter)
        ti = self.tri_i
        for k in range(3):
            nb = ti[:, W.I_NBR + k]
            ts = np.flatnonzero((ti[:, W.I_FLAT_EDGE + k] == 1) & (nb > np.arange(len(nb))))
            kk = ti[ts, W.I_NBR_EDGE + k]
            for c in range(3):
                rows = ts[kk == c]
                tf[nb[rows], W.T_M + 3 * c:W.T_M + 3 * c + 3] = \
                    -tf[rows, W.T_M + 3 * k:W.T_M + 3 * k + 3]

    @property
    def moving(self) -> bool:
        return any(m is not None for m in self.motions)

    def triangles(self) -> np.ndarray:
        """The current triangles (T, 3, 3) (m)."""
        return self.verts[self.faces]
