"""Initial conditions: particles from lattices, explicit lists and files, checked on load.

The load-time checks reject, with the key path of the offending source, particles that lie
outside the domain, overlap a wall or each other by more than ``checks.max_initial_overlap``
of the smaller radius, or have a non-positive radius or non-finite state.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config.load import format_path
from ..config.schema import Scene
from ..errors import ConfigError
from .files import read_particle_file
from .lattice import lattice_packing

MAX_LISTED = 5


@dataclass
class InitialParticles:
    """Particles in global-id order (id = row), SI units."""

    x: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    radius: np.ndarray
    material: np.ndarray
    source: np.ndarray   # index of the particle source of each particle
    local: np.ndarray    # index within its source
    fixed: np.ndarray = None   # bool: the particle never moves (None: none is fixed)
    gid: np.ndarray = None     # global ids, ascending (None: the rows, 0 .. n - 1)

    def __post_init__(self):
        if self.fixed is None:
            self.fixed = np.zeros(self.radius.shape[0], dtype=bool)
        if self.gid is None:
            self.gid = np.arange(self.radius.shape[0], dtype=np.int64)

    def with_inserted_sizes(self, scene) -> "InitialParticles":
        """These particles and, for each insertion source, a sphere of its smallest and one
        of its largest radius, at rest at its region's centre: what the time step, the grid
        and the derived numbers must serve, the particles to come included."""
        extra = []
        names = list(scene.materials)
        for s, src in enumerate(scene.particles):
            if src.insert is None:
                continue
            lo, hi = (np.asarray(b, dtype=np.float64) for b in src.insert.region.bounds())
            for r in (src.insert.smallest, src.insert.largest):
                extra.append((0.5 * (lo + hi), np.asarray(src.insert.velocity, dtype=float), r,
                              names.index(src.insert.material), s))
        if not extra:
            return self
        x = np.array([e[0] for e in extra])
        v = np.array([e[1] for e in extra])
        return InitialParticles(
            np.vstack([self.x, x]), np.vstack([self.v, v]),
            np.vstack([self.omega, np.zeros_like(x)]),
            np.concatenate([self.radius, [e[2] for e in extra]]),
            np.concatenate([self.material, [e[3] for e in extra]]).astype(np.int64),
            np.concatenate([self.source, [e[4] for e in extra]]).astype(np.int64),
            np.concatenate([self.local, np.zeros(len(extra), np.int64)]),
            np.concatenate([self.fixed, np.zeros(len(extra), bool)]))

    @property
    def n(self) -> int:
        return self.radius.shape[0]


# bytes per particle that exist whatever the contacts: the initial arrays every rank holds
# while it builds (x, v, omega, radius, material, source, local) and the state's own
# per-particle fields (22 reals and 3 int64; demflow.state.PARTICLE_FIELDS)
INITIAL_BYTES = 9 * 8 + 4 * 8 + 1
STATE_BYTES = {"float64": 22 * 8 + 3 * 8, "float32": 22 * 4 + 3 * 8}


def generated_count(scene: Scene) -> int | None:
    """Particles the lattices and lists of the scene make (None where a file is read)."""
    n = 0
    for src in scene.particles:
        if src.lattice is not None:
            c = src.lattice.cells
            n += int(c[0]) * int(c[1]) * int(c[2])     # Python ints: no overflow
        elif src.list is not None:
            n += len(src.list)
        elif src.file is not None:
            return None
    return n


def refuse_oversized(scene: Scene, source_name: str, n: int) -> None:
    """ConfigError when even the particle arrays of ``n`` particles cannot fit in memory
    (a lower bound: the neighbour list comes on top)."""
    from ..memory import machine_memory

    per = INITIAL_BYTES + STATE_BYTES[scene.precision]
    need = n * per
    have = machine_memory()
    if have is not None and need > have:
        raise ConfigError(
            f"{source_name}: in key 'particles': the scene makes {n:,} particles, which need "
            f"at least {need / 2**30:,.1f} GiB ({per} B per particle before any contact "
            f"list; {scene.precision}), more than this machine's {have / 2**30:,.1f} GiB; use "
            f"fewer cells, or run on more machines")


def generate(scene: Scene, base_dir: Path, source_name: str) -> InitialParticles:
    """Build all particles of the scene (global ids in source order) and check them."""
    n = generated_count(scene)
    if n is not None:
        refuse_oversized(scene, source_name, n)
    names = list(scene.materials)
    parts = []
    for s, src in enumerate(scene.particles):
        where = f"{source_name}: in key '{format_path(('particles', s))}'"
        if src.insert is not None:        # its particles come during the run
            continue
        if src.lattice is not None:
            L = src.lattice
            x, v, r = lattice_packing(L.region.lo, L.region.hi, L.cells, L.diameter_fraction,
                                      L.speed, L.seed, L.radius)
            w = np.zeros_like(x)
            mat = np.full(r.shape[0], names.index(L.material))
        elif src.list is not None:
            x = np.array([p.position for p in src.list], dtype=np.float64).reshape(-1, 3)
            v = np.array([p.velocity for p in src.list], dtype=np.float64).reshape(-1, 3)
            w = np.array([p.angular_velocity for p in src.list], dtype=np.float64).reshape(-1, 3)
            r = np.array([p.radius for p in src.list], dtype=np.float64)
            mat = np.array([names.index(p.material) for p in src.list], dtype=np.int64)
        else:
            F = src.file
            x, v, w, r = read_particle_file(F.path, F.group, base_dir, where)
            mat = np.full(r.shape[0], names.index(F.material))
        if src.fixed:
            moving = np.nonzero((v != 0.0).any(axis=1) | (w != 0.0).any(axis=1))[0]
            if len(moving):
                raise ConfigError(
                    f"{where}: fixed particles never move; expected zero velocity and angular "
                    f"velocity; got v = {v[moving[0]].tolist()} m/s, omega = "
                    f"{w[moving[0]].tolist()} rad/s for its particle {int(moving[0])} "
                    f"({len(moving)} moving): give no speed, or drop 'fixed'")
        parts.append((x, v, w, r, mat, np.full(r.shape[0], s), np.arange(r.shape[0]),
                      np.full(r.shape[0], src.fixed)))
    if not parts:      # insertion sources alone: the run starts empty
        parts.append((np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                      np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                      np.zeros(0, bool)))
    cols = [np.concatenate([p[k] for p in parts]) for k in range(8)]
    init = InitialParticles(cols[0].reshape(-1, 3), cols[1].reshape(-1, 3), cols[2].reshape(-1, 3),
                            cols[3], cols[4].astype(np.int64), cols[5], cols[6],
                            cols[7].astype(bool))
    check(scene, init, source_name)
    return init


def _label(scene: Scene, init: InitialParticles, i: int) -> str:
    s = int(init.source[i])
    kind = next(k for k in ("lattice", "list", "file") if getattr(scene.particles[s], k) is not None)
    loc = ("particles", s, kind) + ((int(init.local[i]),) if kind == "list" else ())
    extra = "" if kind == "list" else f" (its particle {int(init.local[i])})"
    return f"'{format_path(loc)}'{extra}, particle id {i}"


def _raise(problems, extra):
    if extra > 0:
        problems.append(f"... and {extra} more")
    raise ConfigError(problems)


def _check_region_inside(scene: Scene, region, where: str) -> None:
    """An insertion region lies inside the domain: its candidates outside it would all be
    refused, and the insertions would stay empty or short of their rate."""
    lo, hi = region.bounds()
    d_lo, d_hi = scene.domain.lo, scene.domain.hi
    for axis in range(3):
        # (a cylinder's bounds come through a square root: one that touches a face may
        # pass it by rounding)
        slack = 1e-9 * (d_hi[axis] - d_lo[axis])
        if lo[axis] < d_lo[axis] - slack or hi[axis] > d_hi[axis] + slack:
            raise ConfigError(
                f"{where}: the region reaches outside the domain along {'xyz'[axis]}: it "
                f"spans [{lo[axis]:g}, {hi[axis]:g}] m, the domain [{d_lo[axis]:g}, "
                f"{d_hi[axis]:g}] m; move or shrink the region")


def _check_region_meets(scene: Scene, region, where: str) -> None:
    """An outlet region shares some volume with the domain: one wholly outside it (lengths
    in mm where the scene is in m, say) would take no particle, silently."""
    lo, hi = region.bounds()
    d_lo, d_hi = scene.domain.lo, scene.domain.hi
    for axis in range(3):
        if not (lo[axis] < d_hi[axis] and hi[axis] > d_lo[axis]):
            raise ConfigError(
                f"{where}: the region lies outside the domain along {'xyz'[axis]}: it spans "
                f"[{lo[axis]:g}, {hi[axis]:g}] m, the domain [{d_lo[axis]:g}, "
                f"{d_hi[axis]:g}] m, so it would take no particle")


def check(scene: Scene, init: InitialParticles, source_name: str) -> None:
    """Reject non-physical initial states; every message names the offending source."""
    problems = []
    for s, src in enumerate(scene.particles):
        if src.insert is not None:
            _check_region_inside(scene, src.insert.region,
                                 f"{source_name}: in key 'particles[{s}].insert.region'")
    for k, region in enumerate(scene.outlets.regions):
        _check_region_meets(scene, region, f"{source_name}: in key 'outlets.regions[{k}]'")
    if init.n == 0:
        if any(src.insert is not None for src in scene.particles):
            return       # a run that starts empty and fills by insertion
        raise ConfigError(f"{source_name}: in key 'particles': the sources hold no particle")
    finite = (np.isfinite(init.x).all(1) & np.isfinite(init.v).all(1)
              & np.isfinite(init.omega).all(1) & np.isfinite(init.radius))
    bad = np.nonzero(~finite | ~(init.radius > 0.0))[0]
    for i in bad[:MAX_LISTED]:
        problems.append(f"{source_name}: in {_label(scene, init, i)}: expected a radius > 0 m and "
                        f"a finite state; got radius {init.radius[i]!r}, position {init.x[i].tolist()}")
    if len(bad):
        _raise(problems, len(bad) - MAX_LISTED)
    lo = np.asarray(scene.domain.lo)
    hi = np.asarray(scene.domain.hi)
    outside = np.nonzero(((init.x < lo) | (init.x > hi)).any(1))[0]
    for i in outside[:MAX_LISTED]:
        problems.append(f"{source_name}: in {_label(scene, init, i)}: position {init.x[i].tolist()} m "
                        f"lies outside the domain [{list(lo)}, {list(hi)}]")
    if len(outside):
        _raise(problems, len(outside) - MAX_LISTED)
    tol = scene.checks.max_initial_overlap
    from ..geometry.walls import analytic_walls, wall_gaps

    geo, _, names = analytic_walls(scene)
    for q in range(geo.shape[0]):
        d = wall_gaps(geo, q, init.x)
        over = np.nonzero(init.radius - d > tol * init.radius)[0]
        for i in over[:MAX_LISTED]:
            frac = (init.radius[i] - d[i]) / init.radius[i]
            problems.append(
                f"{source_name}: in {_label(scene, init, i)}: overlaps wall {q} ({names[q]}) "
                f"by {frac:.3g} of its radius; expected at most {tol:g} "
                f"(checks.max_initial_overlap)")
        if len(over) > MAX_LISTED:
            problems.append(f"... and {len(over) - MAX_LISTED} more against wall {q}")
    if problems:
        raise ConfigError(problems)
    pairs = overlapping_pairs(init.x, init.radius, tol, init.fixed)
    for i, j, frac in pairs[:MAX_LISTED]:
        what = "coincides with" if frac >= 1.0 else "overlaps"
        amount = "" if frac >= 1.0 else f" by {frac:.3g} of the smaller radius"
        problems.append(f"{source_name}: in {_label(scene, init, i)}: {what} particle id {j} "
                        f"({_label(scene, init, j)}){amount}; expected at most {tol:g} "
                        f"(checks.max_initial_overlap)")
    if pairs:
        _raise(problems, len(pairs) - MAX_LISTED)


def fixed_marks(fixed: np.ndarray) -> np.ndarray:
    """-1 for a fixed particle, 1 for a free one: the sign the state's mass carries
    (:meth:`demflow.state.Particles.set_mass_properties`), which the list build reads."""
    return np.where(fixed, -1.0, 1.0)


def overlapping_pairs(x, radius, tol, fixed=None):
    """Pairs (i, j, overlap / min radius) with i < j whose overlap exceeds tol min(r_i, r_j);
    two ``fixed`` particles are no pair (they never touch in the run)."""
    from ..kernels import cells

    n = x.shape[0]
    mark = fixed_marks(fixed if fixed is not None else np.zeros(n, dtype=bool))
    lo, inv_h, dims = cells.grid_for(x, n, 2.0 * float(radius.max()))
    cell = cells.cell_index(n, x, lo, inv_h, dims)
    start, order = cells.bin_by_cell(cell, int(np.prod(dims)))
    counts = cells.count_neighbours(n, x, radius, mark, 0.0, cell, start, order, dims)
    if counts.sum() == 0:
        return []
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    nbr = np.empty(offsets[-1], dtype=np.int64)
    nbr_gid = np.empty_like(nbr)
    cells.fill_neighbours(n, x, radius, mark, 0.0, cell, start, order, dims, np.arange(n),
                          offsets, nbr, nbr_gid)
    row = np.repeat(np.arange(n), counts)
    keep = row < nbr
    i, j = row[keep], nbr[keep]
    dist = np.linalg.norm(x[i] - x[j], axis=1)
    frac = (radius[i] + radius[j] - dist) / np.minimum(radius[i], radius[j])
    bad = frac > tol
    return [(int(a), int(b), float(f)) for a, b, f in zip(i[bad], j[bad], frac[bad])]
