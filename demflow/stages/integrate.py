"""Kernel 5: velocity-Verlet integration of x, v and omega (Swope et al., J. Chem. Phys. 76
(1982) 637), split around the force evaluation as LAMMPS' ``fix nve/sphere``:

    v(t + dt/2) = v(t) + F(t)/m dt/2,   x(t + dt) = x(t) + v(t + dt/2) dt
    v(t + dt)   = v(t + dt/2) + F(t + dt)/m dt/2;   omega likewise with T/I (solid sphere).

Second order in dt; symplectic for conservative forces.
"""

from __future__ import annotations

import numpy as np

from ..kernels import cpu
from ..pipeline import Stage, Trigger


class IntegrateFirst(Stage):
    key = "integrate_first"
    reads = ("x", "v", "omega", "force", "torque", "inv_mass", "inv_inertia")
    writes = ("x", "v", "omega", "moved")
    doc = ("v += F/m dt/2; x += v dt (on the periodic quantum along periodic axes); "
           "omega += T/I dt/2; largest displacement since the build")

    @staticmethod
    def _args(state, ctx):
        p = state.particles
        return (p.x, p.v, p.omega, p.force, p.torque, p.inv_mass, p.inv_inertia, state.dt,
                ctx.rotate, p.x_ref, ctx.quantum)

    def warm(self, state, ctx):
        cpu.verlet_first.warm(state.particles.n_owned, *self._args(state, ctx))

    def run(self, state, ctx):
        n = state.particles.n_owned
        if n == 0:      # a rank without particles (emptied by a repartition): no launch
            state.moved_sq = 0.0
            return
        state.moved_sq = cpu.verlet_first(n, *self._args(state, ctx))


class IntegrateFinal(Stage):
    key = "integrate_final"
    reads = ("v", "omega", "force", "torque", "inv_mass", "inv_inertia")
    writes = ("v", "omega")
    doc = "v += F/m dt/2; omega += T/I dt/2"
    with_gravity = False    # set by fold_gravity: this pass adds m g to F first

    @staticmethod
    def _args(state, ctx):
        p = state.particles
        return p.v, p.omega, p.force, p.torque, p.inv_mass, p.inv_inertia, state.dt, ctx.rotate

    def setup(self, state, ctx):
        if self.with_gravity:
            self.g = np.asarray(ctx.gravity, dtype=np.float64)
            self.assign = ctx.assigning_force_stage == "gravity"

    def _gravity_args(self, state, ctx):
        p = state.particles
        return (p.v, p.omega, p.force, p.torque, p.inv_mass, p.inv_inertia, p.mass, self.g,
                self.assign, state.dt, ctx.rotate)

    def warm(self, state, ctx):
        n = state.particles.n_owned
        if self.with_gravity:
            cpu.verlet_final_gravity.warm(n, *self._gravity_args(state, ctx))
        else:
            cpu.verlet_final.warm(n, *self._args(state, ctx))

    def run(self, state, ctx):
        n = state.particles.n_owned
        if not n:
            return
        if self.with_gravity:
            cpu.verlet_final_gravity(n, *self._gravity_args(state, ctx))
        else:
            cpu.verlet_final(n, *self._args(state, ctx))


class PrimingOnly(Trigger):
    """A stage that runs in the set-up's force evaluation (:meth:`Pipeline.prime`, which
    runs the force stages whatever their trigger) and never in the time loop."""

    def __call__(self, state, ctx):
        return False

    def __repr__(self):
        return "in the set-up only"


def fold_gravity(stages) -> bool:
    """Where the CPU's gravity stage comes right before the final half-kick, let the
    half-kick add m g in its own pass over the rows (the force and velocity bits are those of
    the two passes; one read and write of F per row fewer, where the gravity pass took 2 % of
    the chute's step). The
    gravity stage stays for the set-up's force evaluation. A stage put in its place
    (``build(replace=)``) or a GPU rank's stages are left as they are."""
    from .walls import Gravity

    for a, b in zip(stages, stages[1:]):
        if type(a) is Gravity and type(b) is IntegrateFinal:
            a.trigger = PrimingOnly()
            b.with_gravity = True
            return True
    return False
