"""Kernel 3: contact forces and moments between particles (DESIGN section 5).

Hertz-Mindlin with tangential history, Coulomb cap and restitution damping, or a linear
spring-dashpot; optional rolling resistance. The laws live in :mod:`demflow.kernels.laws`.
"""

from __future__ import annotations

from ..errors import PhysicsError
from ..kernels import cpu
from ..pipeline import Stage


class ContactForces(Stage):
    key = "contact_forces"
    reads = ("x", "v", "omega", "radius", "mass", "material", "gid", "neighbours")
    writes = ("force", "torque", "spring")

    @classmethod
    def needed(cls, scene, ctx):
        if ctx["n_particles"] < 2:
            return False, "a single particle has no partner"
        return True, f"{scene.contact.law} law, {scene.neighbour.kernel} kernel"

    def setup(self, state, ctx):
        self.prm = ctx.tables.prm.copy()
        self.opt = ctx.tables.opt.copy()
        self.opt_setup = self.opt.copy()
        self.opt_setup[cpu.O_UPDATE] = 0
        if ctx.scene.neighbour.kernel == "two_pass":
            from ..kernels import specialize

            # ranks of a parallel run, and any run with periodic images, may have ghosts at
            # any step: one compilation for all
            self.with_ghosts = ctx.size > 1 or ctx.periodic is not None
            self.pair_pass = specialize.pair_pass(*specialize.options(self.opt, self.prm),
                                                  ghosts=self.with_ghosts)

    def run(self, state, ctx):
        p = state.particles
        nl = state.neighbours
        t = ctx.tables
        if nl.n_rows == 0:      # a rank without particles: nothing to launch
            return
        opt = self.opt_setup if ctx.priming else self.opt
        if ctx.scene.neighbour.kernel == "two_pass":
            pb = state.pairs
            if p.n_ghost and not self.with_ghosts:
                raise RuntimeError("ghosts in a run without ghosts: its pair pass skips them")
            self.pair_pass(nl.n_rows, p.gid, p.x, p.v, p.omega, p.radius, p.mass, p.material,
                           nl.offsets, nl.split, nl.compute_end, p.n_ghost > 0, nl.nbr,
                           nl.slot, nl.buffer_slot, t.e_star, t.g_star, self.prm, opt,
                           nl.spring, pb.rows, nl.touching, state.status, p.force, p.torque)
            cpu.gather_pass(nl.n_rows, nl.offsets, nl.split, nl.buffer_base, pb.rows, p.force,
                            p.torque)
        else:
            cpu.gather_contacts(nl.n_rows, p.gid, p.x, p.v, p.omega, p.radius, p.mass, p.material,
                                nl.offsets, nl.nbr, nl.nbr_gid, t.e_star, t.g_star, self.prm, opt,
                                nl.spring, nl.touching, p.force, p.torque, state.status)
        nl.touching_step = state.step
        check_contact_status(state.status, state.step, ctx.rank)


def check_contact_status(status, step: int, rank: int) -> None:
    """The contact kernel's status word (code, particle id) as the run's error: two centres at
    one point have no contact normal, and the kernel skipped the pair rather than divide by
    zero."""
    if status[0] == cpu.STATUS_COINCIDENT:
        raise PhysicsError(
            "two particles have coincident centres", step=step, particle=int(status[1]),
            rank=rank, cause="particles placed at the same position",
            fix="move one of the particles")
