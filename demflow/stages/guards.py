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
from ..kernels import jitable, rows  # noqa: F401  (jitable registers the row functions)
from ..kernels.dispatch import parallel_kernel
from ..pipeline import Stage, Trigger


@parallel_kernel
def _scan(n, x, v, w, radius, gid, lo, hi, geo, offsets, nbr, nbr_gid, touching, code, ratio):
    """Per particle: code 1 non-finite state, 2 outside the domain; ratio the largest overlap
    over the smaller radius (:func:`demflow.kernels.rows.guard_row`)."""
    for i in prange(n):
        c, r = rows.guard_row(np.int64(i), x, v, w, radius, gid, lo, hi, geo, offsets, nbr,
                              nbr_gid, touching)
        code[i] = c
        ratio[i] = r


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
        self.scanner = StateScan(ctx)

    def warm(self, state, ctx):
        self.scanner.warm(state, ctx)

    def run(self, state, ctx):
        raise_agreed(ctx, self.scanner.failure(state, ctx))


class StateScan:
    """The guards' scan of this rank's owned particles; :meth:`failure` says what is wrong
    with the first offending particle, as the arguments of a PhysicsError."""

    def __init__(self, ctx):
        from .flows import domain_bounds

        # a particle leaving through a periodic face comes back (wrapped), one leaving
        # through an open face is removed
        self.lo, self.hi = domain_bounds(ctx.scene)
        self.limit = ctx.scene.guards.max_overlap
        self.code = np.zeros(0, dtype=np.int8)
        self.ratio = np.zeros(0)
        self.unflagged = np.zeros(0, dtype=np.int8)

    def _args(self, state, ctx):
        p, nl = state.particles, state.neighbours
        # the pair pass's touch flags stand for these positions only if it ran in this step
        # (positions move in the next step's first stage, or by Sim.set between runs)
        touching = nl.touching if nl.touching_step == state.step else self.unflagged
        return (p.x, p.v, p.omega, p.radius, p.gid, self.lo, self.hi, ctx.walls.geo,
                nl.offsets, nl.nbr, nl.nbr_gid, touching, self.code, self.ratio)

    def warm(self, state, ctx):
        _scan.warm(state.particles.n_owned, *self._args(state, ctx))

    def failure(self, state, ctx) -> dict | None:
        p = state.particles
        n = p.n_owned
        if self.code.shape[0] != n:
            self.code = np.zeros(n, dtype=np.int8)
            self.ratio = np.zeros(n)
        _scan(n, *self._args(state, ctx))
        if not n:
            return None
        where = dict(step=state.step, rank=ctx.rank)
        if self.code.max() == 1:
            i = int(np.argmax(self.code == 1))
            return dict(where, message=f"the state became non-finite (x {p.x[i].tolist()}, v "
                        f"{p.v[i].tolist()})", particle=int(p.gid[i]),
                        cause=f"the integration is unstable: {stability_note(state, ctx)}",
                        fix="lower time.dt or time.rayleigh_fraction")
        if self.code.max() == 2:
            i = int(np.argmax(self.code == 2))
            return dict(where, message=f"a particle left the domain (position "
                        f"{p.x[i].tolist()} m)", particle=int(p.gid[i]),
                        cause="no wall holds it in, or it passed through a wall in one step "
                        f"({stability_note(state, ctx)})", fix="add walls (walls.box: true), "
                        "enlarge the domain, or lower time.dt")
        if self.ratio.max() > self.limit:
            i = int(np.argmax(self.ratio))
            return dict(where, message=f"an overlap reached {self.ratio[i]:.3g} of the smaller "
                        f"radius (limit {self.limit:g}, guards.max_overlap)",
                        particle=int(p.gid[i]), cause=f"contacts too stiff for dt, or impacts "
                        f"too fast for the material: {stability_note(state, ctx)}",
                        fix="lower time.dt, or check the Young's modulus and speeds")
        return None


def stability_note(state, ctx) -> str:
    """dt against the Rayleigh time of the smallest particle, in words."""
    from ..physics import smallest_rayleigh_time

    p = state.particles
    n = p.n_owned
    t_r = smallest_rayleigh_time(ctx.scene, p.material[:n], p.radius[:n])
    if not np.isfinite(t_r):
        return f"dt = {state.dt:.3g} s"
    return (f"dt = {state.dt:.3g} s is {state.dt / t_r:.3g} of the Rayleigh time "
            f"T_R = {t_r:.3g} s (stable below about 0.2)")


def raise_agreed(ctx, failure: dict | None) -> None:
    """Collective: if any rank found a failure, every rank raises the first failing rank's
    PhysicsError, so that all ranks end together and rank 0 reports it (no MPI_Abort, whose
    teardown can swallow the message). One reduction of a flag when nothing is wrong; none on
    a rank that runs steps alone (demflow.parallel.alone passes its failure on)."""
    if ctx.reduces:
        from mpi4py import MPI

        if not ctx.comm.allreduce(failure is not None, op=MPI.LOR):
            return
        failure = next(f for f in ctx.comm.allgather(failure) if f is not None)
    if failure is not None:
        raise PhysicsError(collective=True, **failure)
