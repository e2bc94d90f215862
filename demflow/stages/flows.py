"""Flows in the step: insertion sources add particles (:mod:`demflow.scenes.insertion`), and
outlets remove the particles past an open face of the domain or inside an outlet region.

Both change the owned rows and force a list rebuild at their step: an insertion at the
steps of its schedule (every rank knows them), an outlet at the first step a particle is
past an open face or inside an outlet region (the rebuild decision is collective, so every
rank rebuilds). Neither depends on when other rebuilds or repartitions happen. The rows
that stay keep their contact history, laid out as after a migration, for the rebuild's
remap; every decision is taken from values that every rank holds (the candidates are drawn
on every rank, each rank's refusals are combined with one reduction, each particle's
removal depends on its own position alone), so the result is the same for any rank count.
The counts and masses go to the totals (snapshots, thermo, timings.h5) and the
checkpoints.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..kernels import jitable  # noqa: F401  (registers the row functions)
from ..kernels import rows
from ..kernels.dispatch import jit
from ..pipeline import OnRebuild, Stage


@dataclass
class FlowState:
    """What the flows have done so far (the same on every rank; a checkpoint keeps it):
    the next global id, per insertion source the spheres and mass (kg) inserted, and the
    particles and mass removed by the outlets."""

    next_gid: int
    inserted: list = field(default_factory=list)      # [count, mass] per insertion source
    removed: int = 0
    removed_mass: float = 0.0
    pending: list = field(default_factory=list)   # this rank's removed (id, kg) not yet counted

    def as_dict(self) -> dict:
        return {"next_gid": self.next_gid, "inserted": self.inserted, "removed": self.removed,
                "removed_mass": self.removed_mass}

    def totals(self, scene) -> dict:
        """The counters a scene's outputs report (the same on every rank): inserted and
        inserted_mass (kg) with insertion sources, removed and removed_mass (kg) with
        outlets."""
        out = {}
        if any(s.insert is not None for s in scene.particles):
            out["inserted"] = int(sum(c for c, _ in self.inserted))
            out["inserted_mass"] = float(sum(m for _, m in self.inserted))
        if scene.outlets.any:
            out["removed"] = int(self.removed)
            out["removed_mass"] = float(self.removed_mass)
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "FlowState":
        return cls(int(d["next_gid"]), [[int(c), float(m)] for c, m in d["inserted"]],
                   int(d["removed"]), float(d["removed_mass"]))


def replace_rows(state, ctx, keep: np.ndarray, new: dict | None = None) -> None:
    """Keep the owned rows ``keep`` (in order), append the particles of ``new`` (arrays gid,
    x, v, radius, material, fixed), drop the ghosts (the rebuild chooses them again), and
    lay out the kept rows' contact history for the rebuild's remap."""
    from ..parallel.migrate import history_of_rows, stored_springs

    p = state.particles
    owner, partner, spring = stored_springs(state.neighbours) if ctx.history else \
        (np.zeros(0, np.int64),) * 3
    keep = np.asarray(keep, dtype=np.int64)
    # old row -> its place among the kept rows (-1: removed)
    new_row = np.full(p.n_owned, -1, dtype=np.int64)
    new_row[keep] = np.arange(len(keep))
    h_row = new_row[owner]
    mine = h_row >= 0
    h_row, partner, spring = h_row[mine], partner[mine], spring[mine]
    m = 0 if new is None else len(new["gid"])
    n_keep = len(keep)
    p.compact(keep, n_keep + m)
    if m:
        rows = slice(n_keep, n_keep + m)
        p.gid[rows] = new["gid"]
        p.x[rows] = new["x"]
        p.v[rows] = new["v"]
        p.radius[rows] = new["radius"]
        p.material[rows] = new["material"]
        p.x_ref[rows] = p.x[rows]
        p.set_mass_properties(ctx.tables.density, new["fixed"], rows)
    state.neighbours = history_of_rows(p.n_owned, p.real, h_row, partner, spring, ctx.history,
                                       state.neighbours.skin)
    state.rebuild_due = True


def host_current(state) -> None:
    """On a GPU rank, bring the particle data to the host before a flow changes them: a
    download only where the device holds newer data (at an insertion or removal step, not
    every step)."""
    d = state.device
    if d is not None and d.device_dirty and not d.host_dirty:
        d.download(state)


def host_changed(state) -> None:
    """On a GPU rank, the host's rows changed: they go to the device at once, so that the
    stages that work on the device rows (a GPU rank's migration and ghost exchange, which
    no upload precedes) find them there."""
    if state.device is not None:
        state.device.upload(state)


def _owner_of(ctx, x: np.ndarray) -> np.ndarray:
    """The rank that takes each new particle: the first RCB box holding it (the boxes tile
    the domain), rank 0 where none does (it migrates at the next repartition)."""
    if ctx.size == 1 or ctx.boxes is None:
        return np.zeros(len(x), dtype=np.int64)
    boxes = np.asarray(ctx.boxes)
    inside = ((x[:, None, :] >= boxes[None, :, 0]) & (x[:, None, :] <= boxes[None, :, 1])).all(2)
    return np.where(inside.any(axis=1), np.argmax(inside, axis=1), 0)


class Insert(Stage):
    """The insertions due at this step: candidates, refusals combined over ranks, the
    accepted spheres appended (new ids in candidate order) and a rebuild forced."""

    key = "insert"
    reads = ("x", "radius")
    writes = ("particles", "neighbours")
    doc = "insertion sources: spheres placed in their regions at their rates"
    # on a GPU rank the data cross to the host at insertion steps only (host_current)
    device_aware = True

    @classmethod
    def needed(cls, scene, ctx):
        n = sum(src.insert is not None for src in scene.particles)
        if not n:
            return False, "no insertion source (particles: - insert)"
        return True, f"{n} insertion source(s)"

    def setup(self, state, ctx):
        from ..scenes.insertion import InsertionPlan

        scene = ctx.scene
        names = list(scene.materials)
        self.plans = []
        for s, src in enumerate(scene.particles):
            if src.insert is None:
                continue
            spec = src.insert
            mat = names.index(spec.material)
            self.plans.append(InsertionPlan(s, spec, state.dt, float(ctx.tables.density[mat]),
                                            mat, src.fixed))
        if not ctx.flows.inserted:
            ctx.flows.inserted = [[0, 0.0] for _ in self.plans]

    def warm(self, state, ctx):
        from ..scenes.insertion import accept_in_order

        none = np.zeros((0, 3))
        from ..scenes.insertion import _blocked_on_grid

        one = np.zeros((1, 3))
        _blocked_on_grid(one, np.ones(1), one, np.ones(1), np.zeros(3), np.ones(3),
                         np.ones(3, dtype=np.int64), np.zeros(2, dtype=np.int64),
                         np.zeros(1, dtype=np.int64))
        accept_in_order(none, np.zeros(0), np.zeros(0, dtype=np.int8), 1)

    def run(self, state, ctx):
        due = [(q, plan, k) for q, plan in enumerate(self.plans)
               if (k := plan.event(state.step)) >= 0]
        if not due:
            return
        host_current(state)
        new = []
        for q, plan, k in due:
            done = ctx.flows.inserted[q]
            wanted = plan.wanted(k, done[0], done[1])
            if wanted == 0:
                continue
            placed = self._insert(state, ctx, plan, k, wanted)
            done[0] += len(placed["gid"])
            done[1] += float(placed["mass"].sum()) if len(placed["gid"]) else 0.0
            if len(placed["gid"]) < wanted and ctx.rank == 0 and ctx.echo is not None:
                ctx.echo(f"insert: particles[{plan.index}] at step {state.step:,} placed "
                         f"{len(placed['gid'])} of {wanted} spheres: its region is too full "
                         f"(or its candidates met walls); the next insertion tries again")
            new.append(placed)
        if not new:
            return
        take = {k: np.concatenate([d[k] for d in new]) for k in new[0]}
        ctx.n_particles += len(take["gid"])
        mine = take["owner"] == ctx.rank
        replace_rows(state, ctx, np.arange(state.particles.n_owned),
                     {k: v[mine] for k, v in take.items()})
        host_changed(state)

    def _insert(self, state, ctx, plan, k: int, wanted: int) -> dict:
        from ..scenes.insertion import accept_in_order, overlapping_any

        cx, cr = plan.candidates(k, wanted)
        lo = np.asarray(ctx.scene.domain.lo)
        hi = np.asarray(ctx.scene.domain.hi)
        blocked = ~(np.isfinite(cx).all(axis=1) & (cx >= lo).all(axis=1) & (cx <= hi).all(axis=1))
        cx = np.where(np.isfinite(cx), cx, 0.0)
        box = ctx.periodic
        if box is not None:
            # on the periodic quantum, as every position along a periodic axis (the
            # fixed-point rule of geometry.periodic), before any test
            box.snap(cx, cx.shape[0])
        walls = ctx.walls
        if walls.any:
            if walls.moving:
                walls.pose(state.time)
            blocked |= walls.overlapping(cx, cr)
        p = state.particles
        n = p.n_owned
        x = p.x[:n]
        hit = np.zeros(cx.shape[0], dtype=np.int8)
        # only this rank's spheres near the candidates can touch them; across a periodic
        # face they meet the candidates' images
        reach = float(cr.max()) + ctx.r_max
        for shift in (box.shifts() if box is not None else np.zeros((1, 3))):
            cs = cx + shift
            c_lo, c_hi = cs.min(axis=0) - reach, cs.max(axis=0) + reach
            near = np.flatnonzero(((x >= c_lo) & (x <= c_hi)).all(axis=1))
            hit |= overlapping_any(cs, cr, x[near], p.radius[:n][near], len(near))
        blocked = blocked.astype(np.int8) | hit
        if ctx.size > 1:
            from mpi4py import MPI

            total = np.empty_like(blocked)
            ctx.comm.Allreduce(blocked, total, op=MPI.MAX)
            blocked = total
        chosen = accept_in_order(cx, cr, blocked, plan.spec.attempts)
        m = len(chosen)
        gid = ctx.flows.next_gid + np.arange(m, dtype=np.int64)
        ctx.flows.next_gid += m
        x_new, r_new = cx[chosen], cr[chosen]
        mass = plan.density * 4.0 / 3.0 * np.pi * r_new ** 3
        return {"gid": gid, "x": x_new, "v": np.tile(np.asarray(plan.spec.velocity), (m, 1)),
                "radius": r_new, "material": np.full(m, plan.material, dtype=np.int64),
                "fixed": np.full(m, plan.fixed), "mass": mass, "owner": _owner_of(ctx, x_new)}


@jit
def leaving_rows(n, x, lo, hi, boxes, cylinders):
    """The rows (ascending) of the first n that an outlet takes (:func:`rows.leaving`)."""
    out = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if rows.leaving(i, x, lo, hi, boxes, cylinders):
            out[m] = i
            m += 1
    return out[:m]


class Outlets(Stage):
    """Every step: the owned particles past an open face or inside an outlet region are
    removed at once (at the first step they are there, whatever the rank count or the
    rebuild schedule), and the step rebuilds its list. Their ids and masses wait on their
    rank until :class:`OutletCount` adds them up."""

    key = "outlets"
    reads = ("x", "radius", "mass")
    writes = ("particles", "neighbours")
    doc = "particles past an open face or in an outlet region removed"

    @classmethod
    def needed(cls, scene, ctx):
        o = scene.outlets
        if not o.any:
            return False, "no outlet (outlets: faces, regions)"
        parts = ([f"open faces {', '.join(o.faces)}"] if o.faces else []) + \
            ([f"{len(o.regions)} region(s)"] if o.regions else [])
        return True, ", ".join(parts)

    def setup(self, state, ctx):
        scene = ctx.scene
        self.lo = np.full(3, -np.inf)
        self.hi = np.full(3, np.inf)
        for axis, side in open_faces(scene):
            if side == 0:
                self.lo[axis] = scene.domain.lo[axis]
            else:
                self.hi[axis] = scene.domain.hi[axis]
        boxes = [(r.box.lo, r.box.hi) for r in scene.outlets.regions if r.box is not None]
        self.boxes = np.array(boxes, dtype=np.float64).reshape(-1, 2, 3)
        cyl = [(*c.point, *c.axis, c.radius, *c.length) for c in
               (r.cylinder for r in scene.outlets.regions) if c is not None]
        self.cylinders = np.array(cyl, dtype=np.float64).reshape(-1, 9)

    def warm(self, state, ctx):
        leaving_rows(0, state.particles.x, self.lo, self.hi, self.boxes, self.cylinders)

    def run(self, state, ctx):
        p = state.particles
        n = p.n_owned
        gone = leaving_rows(n, p.x, self.lo, self.hi, self.boxes, self.cylinders)
        if len(gone) == 0:
            return
        ctx.flows.pending.append(np.stack([p.gid[gone].astype(np.float64),
                                           np.abs(p.mass[gone]).astype(np.float64)], axis=1))
        replace_rows(state, ctx, np.setdiff1d(np.arange(n), gone))


class OutletCount(Stage):
    """At rebuilds (every removal forces one): the removed particles of all ranks counted,
    and their mass summed in id order (the same sum whatever the ranks that held them)."""

    key = "outlet_count"
    reads = ()
    writes = ()
    trigger = OnRebuild()
    doc = "removed particles counted over ranks"

    @classmethod
    def needed(cls, scene, ctx):
        if not scene.outlets.any:
            return False, "no outlet"
        return True, "at rebuilds"

    def run(self, state, ctx):
        f = ctx.flows
        rows = np.concatenate(f.pending) if f.pending else np.zeros((0, 2))
        f.pending = []
        if ctx.reduces:     # (alone: the other ranks hold none)
            rows = np.concatenate(ctx.comm.allgather(rows))
        if rows.shape[0] == 0:
            return
        order = np.argsort(rows[:, 0], kind="stable")
        mass = 0.0
        for m in rows[order, 1]:
            mass += float(m)
        f.removed += int(rows.shape[0])
        f.removed_mass += mass
        ctx.n_particles -= int(rows.shape[0])


def open_faces(scene):
    """(axis, side) of each open face of the domain (side 0: lo, 1: hi)."""
    return [("xyz".index(f[0]), 0 if f.endswith("lo") else 1) for f in scene.outlets.faces]


def domain_bounds(scene):
    """(lo, hi) (m) a particle may reach without a guard's report: -inf/+inf along a
    periodic axis (it wraps at the next rebuild) and beyond an open face (it is removed
    there)."""
    lo = np.array(scene.domain.lo, dtype=np.float64)
    hi = np.array(scene.domain.hi, dtype=np.float64)
    for a in scene.domain.periodic_axes:
        lo[a], hi[a] = -np.inf, np.inf
    for axis, side in open_faces(scene):
        if side == 0:
            lo[axis] = -np.inf
        else:
            hi[axis] = np.inf
    return lo, hi
