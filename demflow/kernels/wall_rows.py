"""The walls' row: every wall primitive (plane, cylinder, triangle mesh) on one particle,
written once for both backends (registered for numba by :mod:`demflow.kernels.jitable`, and
compiled as CUDA device functions by :mod:`demflow.kernels.cuda`).

A wall is the partner ``b`` of the contact law with infinite radius and mass
(:mod:`demflow.kernels.laws`): the law sees the normal from the particle to the wall, the
overlap delta = R - d with d the distance from the centre to the wall's surface, and the
velocity of the particle relative to the wall at the contact point, V + Omega x (q - O) for a
wall translating at V and turning at Omega about O.

**Analytic walls** (planes and cylinders) are the rows of ``geo`` (columns ``G_*``); each has
one spring slot per particle (``wall_spring[i, q]``) and one bit of ``wall_touch[i]``.

**Triangle meshes.** The candidate triangles of particle i (within R + skin at the last list
build, ascending triangle id) are ``tri_list[tri_off[i]:tri_off[i + 1]]``. A contact is a
local minimum of the distance from the centre to the mesh surface (Kremmer and Favier, Int.
J. Numer. Meth. Eng. 51 (2001) 1407; Su et al., Comput. Geotech. 38 (2011) 1047): a point
inside a face, inside an edge that neither of its two faces' interiors claims, or at a vertex
that none of its edges' interiors claims. Each edge and vertex contact is reported by one
triangle only (the edge's lower-id triangle, the vertex's lowest-id triangle), so a sphere on a
shared edge or vertex feels one contact, not two or six. The region tests of neighbouring
triangles use the same numbers (a shared anchor vertex, and for coplanar neighbours one edge
normal and its negation), so that each point of a flat mesh belongs to exactly one feature;
on a flat edge or vertex the contact takes the face's normal and distance, as on a plane.

Mesh contacts keep their tangential springs in ``mesh_hist[i, s]`` (s < slots; spring, then
the contact point) tagged by ``mesh_tag[i, s]`` (mesh index + 1, 0 for a free slot). A contact
takes over the spring of the previous step's contact of the same mesh whose contact point is
nearest, within the particle's radius: the history follows the contact as it moves across
edges from one triangle to the next (a sphere rolling over a flat mesh keeps its spring as on a
plane), not the triangle's id.
"""

import math

import numpy as np

from .laws import contact
from .params import (O_CAP_TOTAL, O_CLIP, O_DAMP, O_HISTORY, O_LAW, O_UPDATE, P_BETA, P_DT,
                     P_DAMP_N, P_DAMP_T, P_KN, P_KT, P_MU, P_MUR)

# columns of geo (analytic walls)
G_KIND = 0          # K_PLANE or K_CYLINDER
G_POINT = 1         # 3: a point of the plane, or of the cylinder's axis (m)
G_DIR = 4           # 3: the plane's unit normal (into the domain), or the cylinder's unit axis
G_RADIUS = 7        # the cylinder's radius (m)
G_SIDE = 8          # +1: particles inside the cylinder, -1: outside
G_LO = 9            # the cylinder's extent along its axis from G_POINT (m; +-inf: infinite)
G_HI = 10
G_VEL = 11          # 3: translation velocity (m/s)
G_OMEGA = 14        # 3: angular velocity (rad/s)
G_ORIGIN = 17       # 3: a point of the rotation axis, now (m)
G_COLUMNS = 20
K_PLANE = 0.0
K_CYLINDER = 1.0

# columns of tri_f (float, per triangle)
T_A = 0             # 9: the three vertices (m)
T_N = 9             # 3: unit normal
T_M = 12            # 9: in-plane unit normal of edge k (vertex k to k + 1), pointing inside
T_EPS = 21          # the region tests' tolerance (m): 1e-10 of the mesh's longest edge
T_COLUMNS = 22
# columns of tri_i (int, per triangle)
I_V = 0             # 3: vertex ids
I_NBR = 3           # 3: the triangle across edge k, or -1
I_NBR_EDGE = 6      # 3: that edge's index in the neighbour
I_MESH = 9          # the mesh's index
I_ANCHOR = 10       # 3: the anchor of edge k, its lower vertex id
I_FLAT_EDGE = 13    # 3: 1 where the neighbour across edge k is coplanar
I_OWN_VERTEX = 16   # 3: 1 where this is the lowest-id triangle at vertex k
I_FLAT_VERTEX = 19  # 3: 1 where every triangle at vertex k is coplanar with this one
I_COLUMNS = 22
# columns of mesh_motion (per mesh)
M_VEL = 0
M_OMEGA = 3
M_ORIGIN = 6
M_COLUMNS = 9

# a relative tolerance of the region tests: a point closer than this to an edge's or a
# vertex's region boundary belongs to the edge or the vertex
REGION_EPS = 1e-10


def slot_gap(i, x, geo, q):
    """(d, nx, ny, nz, px, py, pz) of particle i and analytic wall q: the distance d (m) from
    the centre to the wall's surface, the unit normal from the centre towards it, and the
    point of the surface nearest the centre. d is +inf where the wall cannot be touched (off a
    finite cylinder's ends, or on its axis)."""
    cx = x[i, 0]
    cy = x[i, 1]
    cz = x[i, 2]
    rx = cx - geo[q, G_POINT]
    ry = cy - geo[q, G_POINT + 1]
    rz = cz - geo[q, G_POINT + 2]
    ax = geo[q, G_DIR]
    ay = geo[q, G_DIR + 1]
    az = geo[q, G_DIR + 2]
    along = rx * ax + ry * ay + rz * az
    if geo[q, G_KIND] == K_PLANE:
        return (along, -ax, -ay, -az, cx - along * ax, cy - along * ay, cz - along * az)
    if along < geo[q, G_LO] or along > geo[q, G_HI]:
        return (math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    ex = rx - along * ax
    ey = ry - along * ay
    ez = rz - along * az
    rho = math.sqrt(ex * ex + ey * ey + ez * ez)
    if rho == 0.0:
        return (math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    inv = 1.0 / rho
    ex *= inv
    ey *= inv
    ez *= inv
    big_r = geo[q, G_RADIUS]
    side = geo[q, G_SIDE]
    d = side * (big_r - rho)
    px = cx + (big_r - rho) * ex
    py = cy + (big_r - rho) * ey
    pz = cz + (big_r - rho) * ez
    return (d, side * ex, side * ey, side * ez, px, py, pz)


def dot_from(cx, cy, cz, verts, p, w):
    """(c - V_p) . (V_w - V_p) (m^2): the one expression of every edge-end and vertex test,
    so that neighbouring features compute the same number."""
    return ((cx - verts[p, 0]) * (verts[w, 0] - verts[p, 0])
            + (cy - verts[p, 1]) * (verts[w, 1] - verts[p, 1])
            + (cz - verts[p, 2]) * (verts[w, 2] - verts[p, 2]))


def edge_side(cx, cy, cz, verts, anchor, tri_f, t, k):
    """(c - V_anchor) . m_k of triangle t (m): positive on the inner side of its edge k."""
    base = T_M + 3 * k
    return ((cx - verts[anchor, 0]) * tri_f[t, base]
            + (cy - verts[anchor, 1]) * tri_f[t, base + 1]
            + (cz - verts[anchor, 2]) * tri_f[t, base + 2])


def triangle_contact(t, cx, cy, cz, r, tri_f, tri_i, verts, vert_off, vert_adj):
    """The contact of a sphere (centre c, radius r) with triangle t, if t reports one:
    (found, delta, nx, ny, nz, qx, qy, qz) with the overlap delta (m), the unit normal from
    the centre to the mesh and the contact point q. See the module's text for the rules."""
    none = (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    nx = tri_f[t, T_N]
    ny = tri_f[t, T_N + 1]
    nz = tri_f[t, T_N + 2]
    h = ((cx - tri_f[t, T_A]) * nx + (cy - tri_f[t, T_A + 1]) * ny
         + (cz - tri_f[t, T_A + 2]) * nz)
    if not abs(h) < r:
        return none
    sgn = 1.0 if h >= 0.0 else -1.0
    eps = tri_f[t, T_EPS]
    s0 = edge_side(cx, cy, cz, verts, tri_i[t, I_ANCHOR], tri_f, t, 0)
    s1 = edge_side(cx, cy, cz, verts, tri_i[t, I_ANCHOR + 1], tri_f, t, 1)
    s2 = edge_side(cx, cy, cz, verts, tri_i[t, I_ANCHOR + 2], tri_f, t, 2)
    flat = (True, r - abs(h), -sgn * nx, -sgn * ny, -sgn * nz, cx - h * nx, cy - h * ny,
            cz - h * nz)
    if s0 > eps and s1 > eps and s2 > eps:
        return flat
    for k in range(3):
        s = s0 if k == 0 else (s1 if k == 1 else s2)
        p = tri_i[t, I_V + k]
        w = tri_i[t, I_V + (k + 1) % 3]
        length_sq = ((verts[w, 0] - verts[p, 0]) ** 2 + (verts[w, 1] - verts[p, 1]) ** 2
                     + (verts[w, 2] - verts[p, 2]) ** 2)
        ends = eps * eps / REGION_EPS     # one tolerance (m^2) for every end and vertex test
        # the edge's interior: outside this face across edge k, between its two ends
        if s > eps:
            continue
        dp = dot_from(cx, cy, cz, verts, p, w)
        dw = dot_from(cx, cy, cz, verts, w, p)
        if not (dp > ends and dw > ends):
            continue
        nb = tri_i[t, I_NBR + k]
        if nb >= 0:
            if edge_side(cx, cy, cz, verts, tri_i[t, I_ANCHOR + k], tri_f, nb,
                         tri_i[t, I_NBR_EDGE + k]) > eps:
                return none     # the neighbour's side: not a local minimum
            if nb < t:
                return none     # the lower-id triangle reports the shared edge
        if tri_i[t, I_FLAT_EDGE + k] != 0:
            return flat
        lam = dp / length_sq
        qx = verts[p, 0] + lam * (verts[w, 0] - verts[p, 0])
        qy = verts[p, 1] + lam * (verts[w, 1] - verts[p, 1])
        qz = verts[p, 2] + lam * (verts[w, 2] - verts[p, 2])
        return point_contact(cx, cy, cz, r, qx, qy, qz)
    for k in range(3):
        p = tri_i[t, I_V + k]
        ends = eps * eps / REGION_EPS
        # this triangle's vertex region: not past either of its edges at p
        if not (dot_from(cx, cy, cz, verts, p, tri_i[t, I_V + (k + 1) % 3]) <= ends
                and dot_from(cx, cy, cz, verts, p, tri_i[t, I_V + (k + 2) % 3]) <= ends):
            continue
        if tri_i[t, I_OWN_VERTEX + k] == 0:
            return none
        # a local minimum: past none of the edges at p (any triangle's)
        for a in range(vert_off[p], vert_off[p + 1]):
            if dot_from(cx, cy, cz, verts, p, vert_adj[a]) > ends:
                return none
        if tri_i[t, I_FLAT_VERTEX + k] != 0:
            return flat
        return point_contact(cx, cy, cz, r, verts[p, 0], verts[p, 1], verts[p, 2])
    return none


def point_contact(cx, cy, cz, r, qx, qy, qz):
    """The contact of a sphere with an edge or vertex at q: (found, delta, n, q)."""
    dx = qx - cx
    dy = qy - cy
    dz = qz - cz
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if not (d < r and d > 0.0):
        return (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    inv = 1.0 / d
    return (True, r - d, dx * inv, dy * inv, dz * inv, qx, qy, qz)


def wall_velocity(qx, qy, qz, vel, omega, origin):
    """V + Omega x (q - O) (m/s) for tuples V, Omega, O."""
    rx = qx - origin[0]
    ry = qy - origin[1]
    rz = qz - origin[2]
    return (vel[0] + omega[1] * rz - omega[2] * ry,
            vel[1] + omega[2] * rx - omega[0] * rz,
            vel[2] + omega[0] * ry - omega[1] * rx)


def wall_law(i, v, w, radius, mass, mi, e_wall, g_wall, prm, opt, history, n, delta, q,
             vel, omega, origin, spring):
    """The law with a wall moving at V, Omega about O, at contact point q: returns
    :func:`laws.contact`'s 12-tuple. A wall at rest passes V = Omega = 0, which leaves the
    particle's velocity unchanged to the bit."""
    ri = radius[i]
    vw = wall_velocity(q[0], q[1], q[2], vel, omega, origin)
    return contact(
        opt[O_LAW], e_wall[mi], g_wall[mi], ri, mass[i], prm[P_KN], prm[P_KT], prm[P_BETA],
        prm[P_DAMP_N], prm[P_DAMP_T], prm[P_MU], prm[P_MUR], opt[O_CLIP] != 0,
        opt[O_DAMP] != 0, history, opt[O_UPDATE] != 0, opt[O_CAP_TOTAL] != 0, prm[P_DT], n, delta, ri - 0.5 * delta, 0.0,
        (v[i, 0] - vw[0], v[i, 1] - vw[1], v[i, 2] - vw[2]), (w[i, 0], w[i, 1], w[i, 2]),
        omega, spring)


def add_load(loads, li, q, res, px, py, pz, ox, oy, oz):
    """Wall q's share of one contact into loads[li, q]: the force on the wall, -F (N), and
    its torque about the wall's reference point O, (q - O) x (-F) + T_b (N m; T_b the law's
    torque on the wall, its rolling resistance)."""
    fx = -res[0]
    fy = -res[1]
    fz = -res[2]
    rx = px - ox
    ry = py - oy
    rz = pz - oz
    loads[li, q, 0] += fx
    loads[li, q, 1] += fy
    loads[li, q, 2] += fz
    loads[li, q, 3] += ry * fz - rz * fy + res[6]
    loads[li, q, 4] += rz * fx - rx * fz + res[7]
    loads[li, q, 5] += rx * fy - ry * fx + res[8]


def analytic_walls_row(i, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt,
                       wall_spring, wall_touch, li, loads):
    """Analytic walls on particle i, in their listed order: (fx, fy, fz, tx, ty, tz) (N, N m).
    ``wall_touch`` holds one bit per wall in contact, so that the springs of walls out of
    contact are cleared once. With ``loads`` not empty, each wall's share goes to
    loads[li, q] (:func:`add_load`)."""
    history = opt[O_HISTORY] != 0
    fx = 0.0
    fy = 0.0
    fz = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    ri = radius[i]
    mi = mat[i]
    touched = wall_touch[i]
    # a fixed particle (negative mass) meets no wall: it would load the wall with forces
    # that move nothing
    for q in range(geo.shape[0] if mass[i] > 0.0 else 0):
        gap = slot_gap(i, x, geo, q)
        delta = ri - gap[0]
        bit = np.int64(1) << q
        if not delta > 0.0:
            if touched & bit:
                touched &= ~bit
                if history:
                    wall_spring[i, q, 0] = 0.0
                    wall_spring[i, q, 1] = 0.0
                    wall_spring[i, q, 2] = 0.0
            continue
        touched |= bit
        sx = 0.0
        sy = 0.0
        sz = 0.0
        if history:
            sx = wall_spring[i, q, 0]
            sy = wall_spring[i, q, 1]
            sz = wall_spring[i, q, 2]
        res = wall_law(i, v, w, radius, mass, mi, e_wall, g_wall, prm, opt, history,
                       (gap[1], gap[2], gap[3]), delta, (gap[4], gap[5], gap[6]),
                       (geo[q, G_VEL], geo[q, G_VEL + 1], geo[q, G_VEL + 2]),
                       (geo[q, G_OMEGA], geo[q, G_OMEGA + 1], geo[q, G_OMEGA + 2]),
                       (geo[q, G_ORIGIN], geo[q, G_ORIGIN + 1], geo[q, G_ORIGIN + 2]),
                       (sx, sy, sz))
        fx += res[0]
        fy += res[1]
        fz += res[2]
        tx += res[3]
        ty += res[4]
        tz += res[5]
        if loads.shape[0] > 0:
            add_load(loads, li, q, res, gap[4], gap[5], gap[6], geo[q, G_ORIGIN],
                     geo[q, G_ORIGIN + 1], geo[q, G_ORIGIN + 2])
        if history:
            wall_spring[i, q, 0] = res[9]
            wall_spring[i, q, 1] = res[10]
            wall_spring[i, q, 2] = res[11]
    wall_touch[i] = touched
    return fx, fy, fz, tx, ty, tz


def mesh_slot_for(i, tag, qx, qy, qz, reach_sq, mesh_hist, mesh_tag, claimed):
    """The history slot for a contact of mesh ``tag`` at q: the unclaimed slot of that mesh
    whose point is nearest q (within sqrt(reach_sq)), else a free slot (returned negative,
    -1 - s: its spring starts at zero), else slots (no room: the contact has no history)."""
    slots = mesh_tag.shape[1]
    best = slots
    best_d = reach_sq
    for s in range(slots):
        if (claimed >> s) & 1 or mesh_tag[i, s] != tag:
            continue
        dx = qx - mesh_hist[i, s, 3]
        dy = qy - mesh_hist[i, s, 4]
        dz = qz - mesh_hist[i, s, 5]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best_d:
            best_d = d2
            best = s
    if best < slots:
        return best
    for s in range(slots):
        if not (claimed >> s) & 1 and mesh_tag[i, s] == 0:
            return -1 - s
    return slots


def mesh_row(i, x, v, w, radius, mass, mat, e_wall, g_wall, prm, opt, tri_f, tri_i, verts,
             vert_off, vert_adj, mesh_motion, tri_off, tri_list, mesh_hist, mesh_tag, li, loads,
             first_load):
    """Mesh contacts on particle i, in ascending triangle id: (fx, fy, fz, tx, ty, tz). With
    ``loads``, mesh m's share goes to loads[li, first_load + m]."""
    history = opt[O_HISTORY] != 0
    fx = 0.0
    fy = 0.0
    fz = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    ri = radius[i]
    mi = mat[i]
    cx = x[i, 0]
    cy = x[i, 1]
    cz = x[i, 2]
    slots = mesh_tag.shape[1]
    claimed = np.int64(0)
    # a fixed particle (negative mass) meets no wall
    for e in range(tri_off[i], tri_off[i + 1] if mass[i] > 0.0 else tri_off[i]):
        t = tri_list[e]
        c = triangle_contact(t, cx, cy, cz, ri, tri_f, tri_i, verts, vert_off, vert_adj)
        if not c[0]:
            continue
        m = tri_i[t, I_MESH]
        s = mesh_slot_for(i, m + 1, c[5], c[6], c[7], ri * ri, mesh_hist, mesh_tag, claimed)
        sx = 0.0
        sy = 0.0
        sz = 0.0
        if s < 0:
            s = -1 - s
        elif s < slots and history:
            sx = mesh_hist[i, s, 0]
            sy = mesh_hist[i, s, 1]
            sz = mesh_hist[i, s, 2]
        res = wall_law(i, v, w, radius, mass, mi, e_wall, g_wall, prm, opt, history,
                       (c[2], c[3], c[4]), c[1], (c[5], c[6], c[7]),
                       (mesh_motion[m, M_VEL], mesh_motion[m, M_VEL + 1],
                        mesh_motion[m, M_VEL + 2]),
                       (mesh_motion[m, M_OMEGA], mesh_motion[m, M_OMEGA + 1],
                        mesh_motion[m, M_OMEGA + 2]),
                       (mesh_motion[m, M_ORIGIN], mesh_motion[m, M_ORIGIN + 1],
                        mesh_motion[m, M_ORIGIN + 2]),
                       (sx, sy, sz))
        fx += res[0]
        fy += res[1]
        fz += res[2]
        tx += res[3]
        ty += res[4]
        tz += res[5]
        if loads.shape[0] > 0:
            add_load(loads, li, first_load + m, res, c[5], c[6], c[7],
                     mesh_motion[m, M_ORIGIN], mesh_motion[m, M_ORIGIN + 1],
                     mesh_motion[m, M_ORIGIN + 2])
        if s < slots:
            claimed |= np.int64(1) << s
            mesh_tag[i, s] = m + 1
            mesh_hist[i, s, 0] = res[9] if history else 0.0
            mesh_hist[i, s, 1] = res[10] if history else 0.0
            mesh_hist[i, s, 2] = res[11] if history else 0.0
            mesh_hist[i, s, 3] = c[5]
            mesh_hist[i, s, 4] = c[6]
            mesh_hist[i, s, 5] = c[7]
    for s in range(slots):     # contacts that ended: their slots are free again
        if not (claimed >> s) & 1 and mesh_tag[i, s] != 0:
            mesh_tag[i, s] = 0
            for d in range(6):
                mesh_hist[i, s, d] = 0.0
    return fx, fy, fz, tx, ty, tz


def wall_row(i, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt, wall_spring,
             wall_touch, tri_f, tri_i, verts, vert_off, vert_adj, mesh_motion, tri_off,
             tri_list, mesh_hist, mesh_tag, li, loads):
    """Every wall on particle i: the analytic walls in their listed order, then the mesh
    contacts in ascending triangle id. Returns (fx, fy, fz, tx, ty, tz) (N, N m). With
    ``loads`` (rows, walls, 6) not empty, row li of it receives each wall's share: the
    analytic walls, then one entry per mesh."""
    a = analytic_walls_row(i, x, v, w, radius, mass, mat, geo, e_wall, g_wall, prm, opt,
                           wall_spring, wall_touch, li, loads)
    if tri_off.shape[0] == 0:
        return a
    b = mesh_row(i, x, v, w, radius, mass, mat, e_wall, g_wall, prm, opt, tri_f, tri_i, verts,
                 vert_off, vert_adj, mesh_motion, tri_off, tri_list, mesh_hist, mesh_tag, li,
                 loads, geo.shape[0])
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3], a[4] + b[4], a[5] + b[5])


def triangle_distance_sq(t, cx, cy, cz, tri_f):
    """|c - (the point of triangle t nearest c)|^2 (m^2) (Ericson, Real-Time Collision
    Detection, 2005, section 5.1.5): the candidate test of the list build."""
    ax = tri_f[t, 0]
    ay = tri_f[t, 1]
    az = tri_f[t, 2]
    abx = tri_f[t, 3] - ax
    aby = tri_f[t, 4] - ay
    abz = tri_f[t, 5] - az
    acx = tri_f[t, 6] - ax
    acy = tri_f[t, 7] - ay
    acz = tri_f[t, 8] - az
    apx = cx - ax
    apy = cy - ay
    apz = cz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    qx = ax
    qy = ay
    qz = az
    if d1 <= 0.0 and d2 <= 0.0:
        pass
    else:
        bpx = cx - tri_f[t, 3]
        bpy = cy - tri_f[t, 4]
        bpz = cz - tri_f[t, 5]
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx = cx - tri_f[t, 6]
        cpy = cy - tri_f[t, 7]
        cpz = cz - tri_f[t, 8]
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = tri_f[t, 3], tri_f[t, 4], tri_f[t, 5]
        elif d6 >= 0.0 and d5 <= d6:
            qx, qy, qz = tri_f[t, 6], tri_f[t, 7], tri_f[t, 8]
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            s = d1 / (d1 - d3)
            qx, qy, qz = ax + s * abx, ay + s * aby, az + s * abz
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            s = d2 / (d2 - d6)
            qx, qy, qz = ax + s * acx, ay + s * acy, az + s * acz
        elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
            s = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            qx = tri_f[t, 3] + s * (tri_f[t, 6] - tri_f[t, 3])
            qy = tri_f[t, 4] + s * (tri_f[t, 7] - tri_f[t, 4])
            qz = tri_f[t, 5] + s * (tri_f[t, 8] - tri_f[t, 5])
        else:
            den = 1.0 / (va + vb + vc)
            sv = vb * den
            sw = vc * den
            qx = ax + abx * sv + acx * sw
            qy = ay + aby * sv + acy * sw
            qz = az + abz * sv + acz * sw
    dx = cx - qx
    dy = cy - qy
    dz = cz - qz
    return dx * dx + dy * dy + dz * dz


def mesh_candidates_row(i, x, xc, radius, reach, tri_f, lo, h, dims, start, members, fill,
                        offsets, pos, out):
    """Row i's candidate triangles among one mesh's: those of the grid cell holding xc[i], the
    centre carried into the mesh's reference frame (:mod:`demflow.kernels.mesh_search`), that
    lie closer than R + ``reach`` (m) to the centre x[i] in the present pose. Counted into
    pos[i] (``fill`` False), or written after the pos[i] entries already at offsets[i]; a
    centre outside the grid is farther than the grid's pad from every triangle."""
    c = 0
    stride = 1
    for d in range(3):
        k = int(math.floor((xc[i, d] - lo[d]) / h[d]))
        if k < 0 or k >= dims[d]:
            return
        c += k * stride
        stride *= dims[d]
    cut = radius[i] + reach
    cut_sq = cut * cut
    m = 0
    base = offsets[i] + pos[i] if fill else 0
    for s in range(start[c], start[c + 1]):
        t = members[s]
        if triangle_distance_sq(t, x[i, 0], x[i, 1], x[i, 2], tri_f) < cut_sq:
            if fill:
                out[base + m] = t
            m += 1
    pos[i] += m


WALL_ROW_FUNCTIONS = (slot_gap, dot_from, edge_side, triangle_contact, point_contact,
                      wall_velocity, wall_law, add_load, analytic_walls_row, mesh_slot_for, mesh_row,
                      wall_row, triangle_distance_sq, mesh_candidates_row)
