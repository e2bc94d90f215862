"""Insertion of particles during a run: the schedule, the candidates and the rule that
accepts them, the same on every rank (DESIGN section 10, the pattern of LAMMPS' ``fix
pour``).

An insertion source inserts at the steps first, first + every, ... (``interval`` and
``start`` in steps of dt). Insertion k wants its share of the rate, floor(q (k + 1)) -
floor(q k) spheres with q the spheres per insertion (``rate`` times the interval, or
``mass_rate`` times the interval over the distribution's mean sphere mass), no more than
the ``count`` or ``mass`` still to go. Its candidates come from a PCG64 stream seeded with
(seed, 2, k), identical on every rank: a radius for each sphere wanted, then ``attempts``
centres for each, uniform in the part of the region where the whole sphere fits (as LAMMPS'
``fix pour``: the radius is drawn once, so that crowding does not favour small spheres). A
candidate is refused where it overlaps a particle or, across a periodic face, a particle's
image (each rank tests its own; the refusals are combined over ranks, so every rank knows
them all), a wall, or a sphere accepted before it; each sphere takes its first candidate
left, in order, or is not placed, and the placed ones take the next global ids. Nothing
here depends on the number of ranks.
"""

from __future__ import annotations

import math

import numpy as np

from ..kernels.dispatch import jit
from .distributions import draw_radii

STREAM = 2           # the second word of the candidates' seed


def _frame(axis):
    """Two unit vectors orthogonal to ``axis`` and to each other."""
    a = np.asarray(axis, dtype=np.float64)
    t = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, t)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def sample_in_region(region, radius: np.ndarray, rng) -> np.ndarray:
    """Centres uniform in the part of the region where a sphere of each radius fits whole
    (n, 3) m; NaN where none fits."""
    n = radius.shape[0]
    if region.box is not None:
        lo = np.asarray(region.box.lo) + radius[:, None]
        hi = np.asarray(region.box.hi) - radius[:, None]
        u = rng.random((n, 3))
        out = lo + u * (hi - lo)
        out[(hi < lo).any(axis=1)] = np.nan
        return out
    c = region.cylinder
    a = np.asarray(c.axis)
    e1, e2 = _frame(a)
    u = rng.random((n, 3))
    span_r = c.radius - radius
    rho = span_r * np.sqrt(u[:, 0])          # uniform over the disc
    phi = 2.0 * math.pi * u[:, 1]
    lo, hi = c.length[0] + radius, c.length[1] - radius
    t = lo + u[:, 2] * (hi - lo)
    out = (np.asarray(c.point) + t[:, None] * a + (rho * np.cos(phi))[:, None] * e1
           + (rho * np.sin(phi))[:, None] * e2)
    out[(span_r < 0) | (hi < lo)] = np.nan
    return out


class InsertionPlan:
    """The schedule and candidates of one insertion source (``spec``: the scene's
    :class:`demflow.config.schema.Insertion`), for a run of step dt (s)."""

    def __init__(self, index: int, spec, dt: float, density: float, material: int,
                 fixed: bool = False):
        self.index = index
        self.spec = spec
        self.material = material
        self.fixed = fixed
        self.density = density
        self.every = max(1, int(round(spec.interval / dt)))
        self.first = max(1, int(math.ceil(spec.start / dt - 1e-9)))
        self.last = (int(math.floor(spec.until / dt + 1e-9)) if spec.until is not None
                     else None)
        mean_mass = self.mean_mass()
        per_second = spec.rate if spec.rate is not None else spec.mass_rate / mean_mass
        self.per_insertion = per_second * self.every * dt     # spheres wanted each time

    def mean_mass(self) -> float:
        """The mean sphere mass of the radius distribution (kg): exact for a fixed radius
        and a discrete distribution, else from 200,000 draws of a stream of its own."""
        r = self.spec.radius
        m = self.density * 4.0 / 3.0 * math.pi
        if isinstance(r, float):
            return m * r ** 3
        if r.kind == "discrete":
            from .distributions import number_fractions

            return m * float(np.dot(number_fractions(r), np.asarray(r.values) ** 3))
        rng = np.random.Generator(np.random.PCG64([self.spec.seed, STREAM, 2**62]))
        return m * float(np.mean(draw_radii(r, 200_000, rng) ** 3))

    def event(self, step: int) -> int:
        """The insertion number k at this step, or -1."""
        if step < self.first or (self.last is not None and step > self.last):
            return -1
        if (step - self.first) % self.every:
            return -1
        return (step - self.first) // self.every

    def wanted(self, k: int, inserted: int, inserted_mass: float) -> int:
        """Spheres insertion k wants: its share, within the count and mass to go."""
        s = self.spec
        if (s.count is not None and inserted >= s.count) or \
                (s.mass is not None and inserted_mass >= s.mass):
            return 0
        share = math.floor(self.per_insertion * (k + 1) + 1e-9) - \
            math.floor(self.per_insertion * k + 1e-9)
        if s.count is not None:
            share = min(share, s.count - inserted)
        return max(share, 0)

    def candidates(self, k: int, wanted: int):
        """(x (c, 3) m, radius (c,) m) of insertion k's candidates from the stream (seed, 2,
        k): for each of the ``wanted`` spheres a radius, then its ``attempts`` centres
        (sphere-major: candidate c is sphere c // attempts); NaN where it cannot fit."""
        rng = np.random.Generator(np.random.PCG64([self.spec.seed, STREAM, k]))
        r = self.spec.radius
        radius = (np.full(wanted, float(r)) if isinstance(r, float)
                  else draw_radii(r, wanted, rng))
        radius = np.repeat(radius, self.spec.attempts)
        return sample_in_region(self.spec.region, radius, rng), radius


def overlapping_any(cx, cr, x, r, n):
    """blocked[c] = 1 (int8) where candidate c (centre cx[c], radius cr[c]) overlaps one of
    the first n spheres (x, r): |x_j - cx_c| < r_j + cr_c. The spheres are binned on a cell
    grid of edge >= the largest r_j + cr_c, so each candidate visits its 27 cells only."""
    from ..kernels import cells

    if n == 0 or cx.shape[0] == 0:
        return np.zeros(cx.shape[0], dtype=np.int8)
    x = np.ascontiguousarray(x[:n], dtype=np.float64)
    r = np.ascontiguousarray(r[:n], dtype=np.float64)
    lo, inv_h, dims = cells.grid_for(x, n, float(r.max() + cr.max()))
    start, order = cells.bin_by_cell(cells.cell_index(n, x, lo, inv_h, dims),
                                     int(np.prod(dims)))
    return _blocked_on_grid(cx, cr, x, r, lo, inv_h, dims, start, order)


@jit(inline=True)
def _overlap(xa, ra, a, xb, rb, b):
    """Whether sphere a of (xa, ra) and sphere b of (xb, rb) overlap: |x_a - x_b| < r_a + r_b."""
    d2 = 0.0
    for d in range(3):
        e = xa[a, d] - xb[b, d]
        d2 += e * e
    s = ra[a] + rb[b]
    return d2 < s * s


@jit(inline=True)
def _meets_grid(c, cx, cr, x, r, k, dims, start, order):
    """Whether candidate c overlaps a sphere of the 27 cells around cell k."""
    for iz in range(max(k[2] - 1, 0), min(k[2] + 2, dims[2])):
        for iy in range(max(k[1] - 1, 0), min(k[1] + 2, dims[1])):
            for ix in range(max(k[0] - 1, 0), min(k[0] + 2, dims[0])):
                cell = ix + dims[0] * (iy + dims[1] * iz)
                for s in range(start[cell], start[cell + 1]):
                    if _overlap(cx, cr, c, x, r, order[s]):
                        return True
    return False


@jit
def _blocked_on_grid(cx, cr, x, r, lo, inv_h, dims, start, order):
    blocked = np.zeros(cx.shape[0], dtype=np.int8)
    k = np.empty(3, dtype=np.int64)
    for c in range(cx.shape[0]):
        for a in range(3):      # the candidate's cell, clamped as the grid clamps points
            k[a] = min(max(int((cx[c, a] - lo[a]) * inv_h[a]), 0), dims[a] - 1)
        if _meets_grid(c, cx, cr, x, r, k, dims, start, order):
            blocked[c] = 1
    return blocked


@jit
def accept_in_order(cx, cr, blocked, attempts):
    """For each sphere (its ``attempts`` consecutive candidates), in order, the first of its
    candidates that is not blocked and overlaps no sphere accepted before it, if any: the
    accepted candidates' indices. (No periodic image is needed here: every candidate lies
    whole inside its region, and the region inside the domain, so two candidates on either
    side of a periodic face are their radii apart through it, to the periodic quantum.)"""
    n_spheres = cx.shape[0] // attempts if attempts > 0 else 0
    out = np.empty(n_spheres, dtype=np.int64)
    m = 0
    for sphere in range(n_spheres):
        for c in range(sphere * attempts, (sphere + 1) * attempts):
            if blocked[c]:
                continue
            ok = True
            for t in range(m):
                if _overlap(cx, cr, out[t], cx, cr, c):
                    ok = False
                    break
            if ok:
                out[m] = c
                m += 1
                break
    return out[:m]
