"""Run guards: stop a run that has gone wrong instead of writing garbage (exit status 3).

Every ``guards.every`` steps: non-finite positions, velocities or angular velocities; a
particle centre outside the domain; an overlap beyond ``guards.max_overlap`` of the smaller
radius (pairs and walls), which means the contact is too stiff for dt. Each names the step,
the particle id, the rank, the likely cause and the fix. The neighbour list and the cell grid
cannot overflow: both are counted before they are filled.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from ..errors import PhysicsError
from ..kernels.dispatch import jit
from ..pipeline import Stage, Trigger


@jit
def _max_pair_overlap(n_rows, gid, x, radius, offsets, nbr, nbr_gid):
    """Largest overlap / smaller radius over all listed pairs, and the pair's lower id."""
    best = 0.0
    who = -1
    for i in prange(n_rows):
        gi = gid[i]
        for k in range(offsets[i], offsets[i + 1]):
            if gi > nbr_gid[k]:
                continue
            j = nbr[k]
            dx = x[j, 0] - x[i, 0]
            dy = x[j, 1] - x[i, 1]
            dz = x[j, 2] - x[i, 2]
            rs = radius[i] + radius[j]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < rs * rs:
                ratio = (rs - np.sqrt(r2)) / min(radius[i], radius[j])
                if ratio > best:
                    best = ratio
                    who = gi
    return best, who


class EveryN(Trigger):
    def __init__(self, n):
        self.n = n

    def __call__(self, state, ctx):
        return state.step % self.n == 0 or state.step == ctx.last_step

    def __repr__(self):
        return f"every {self.n} steps"


class Guards(Stage):
    key = "guards"
    reads = ("x", "v", "omega", "radius", "neighbours")
    writes = ()

    def __init__(self, every: int = 10):
        self.trigger = EveryN(every)

    @classmethod
    def needed(cls, scene, ctx):
        g = scene.guards
        return True, (f"every {g.every} steps: non-finite state, particles leaving the domain, "
                      f"overlaps beyond {g.max_overlap:g} of the smaller radius")

    def setup(self, state, ctx):
        self.lo = np.asarray(ctx.scene.domain.lo)
        self.hi = np.asarray(ctx.scene.domain.hi)
        self.limit = ctx.scene.guards.max_overlap

    def _fail(self, state, ctx, what, gid, cause, fix):
        raise PhysicsError(what, step=state.step, particle=int(gid), rank=ctx.rank, cause=cause,
                           fix=fix)

    def run(self, state, ctx):
        p = state.particles
        n = p.n_owned
        dt_note = f"dt = {state.dt:.3g} s"
        for name in ("x", "v", "omega"):
            arr = getattr(p, name)[:n]
            bad = ~np.isfinite(arr).all(axis=1)
            if bad.any():
                i = int(np.argmax(bad))
                self._fail(state, ctx, f"{name} became non-finite ({arr[i].tolist()})", p.gid[i],
                           f"the integration is unstable ({dt_note} too large for the contact "
                           f"stiffness)", "lower time.dt or time.rayleigh_fraction")
        out = ((p.x[:n] < self.lo) | (p.x[:n] > self.hi)).any(axis=1)
        if out.any():
            i = int(np.argmax(out))
            self._fail(state, ctx, f"a particle left the domain (position {p.x[i].tolist()} m)",
                       p.gid[i], "no wall holds it in, or it passed through a wall in one step "
                       f"({dt_note})", "add walls (walls.box: true), enlarge the domain, or "
                       "lower time.dt")
        nl = state.neighbours
        if nl is not None and nl.n_entries:
            ratio, who = _max_pair_overlap(nl.n_rows, p.gid, p.x, p.radius, nl.offsets, nl.nbr,
                                           nl.nbr_gid)
            if ratio > self.limit:
                self._fail(state, ctx, f"an overlap reached {ratio:.3g} of the smaller radius "
                           f"(limit {self.limit:g}, guards.max_overlap)", who,
                           f"contacts too stiff for {dt_note}, or impacts too fast for the "
                           "material", "lower time.dt, or check the Young's modulus and speeds")
        if ctx.wall_points.shape[0] and n:
            d = np.einsum("iqk,qk->iq", p.x[:n, None, :] - ctx.wall_points[None], ctx.wall_normals)
            ratio = (p.radius[:n, None] - d) / p.radius[:n, None]
            i, q = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
            if ratio[i, q] > self.limit:
                self._fail(state, ctx, f"a particle overlaps wall {q} by {ratio[i, q]:.3g} of its "
                           f"radius (limit {self.limit:g}, guards.max_overlap)", p.gid[i],
                           f"the wall contact is too stiff for {dt_note}",
                           "lower time.dt, or check the Young's modulus and speeds")
