"""Output: thermo lines, as LAMMPS' ``thermo`` prints them, to the console and the run's log.

Every ``output.thermo`` steps (default: a tenth of the run) and at the end, one line::

    step  time (s)  E_kin trans (J)  E_kin rot (J)  contacts  max overlap  [lambda]  particle-steps/s

E_kin = sum 1/2 m v^2 and sum 1/2 I omega^2 over all particles; contacts counts each
touching particle pair once; max overlap is the largest overlap of a pair or with a wall, as
a fraction of the smaller radius (the guards' measure); lambda = (L_max - L_avg)/L_max is the
imbalance of the ranks' loads (MPI); particle-steps/s is the rate since the previous line.
The numbers are reduced over all ranks (collective); rank 0 prints them. A GPU rank
computes its terms on the device (stages/cuda.py's CudaThermo): its state stays there.
"""

from __future__ import annotations

import time

import numpy as np

from ..pipeline import Periodic, Stage

COLUMNS = ("step", "time/s", "ke_trans/J", "ke_rot/J", "contacts", "max_overlap", "lambda",
           "particle-steps/s")


class ThermoDue(Periodic):
    """Every N steps and at the end; N a tenth of the run where the scene gives none."""

    def __init__(self, every: int | None):
        super().__init__(every or 1)
        self.auto = every is None

    def __repr__(self):
        return ("every tenth of the run" if self.auto else f"every {self.period} steps") + \
            " and at the end"


class Thermo(Stage):
    key = "thermo"
    reads = ("x", "v", "omega", "radius", "neighbours")
    writes = ()

    @classmethod
    def needed(cls, scene, ctx):
        every = scene.output.thermo
        return True, (f"every {every} steps" if every else "every tenth of the run") + \
            " -> console and log.txt"

    def __init__(self, every: int | None):
        self.every = every
        self.trigger = ThermoDue(every)

    def setup(self, state, ctx):
        from .guards import StateScan

        # the default interval: a tenth of the steps this run makes (known at setup)
        self.trigger.period = self.every or max(1, (ctx.last_step - state.step) // 10)
        self.scan = StateScan(ctx)
        self.no_gravity = np.zeros(3)        # the line has no potential energy
        self.mpi = ctx.size > 1
        self.last = (state.step, time.perf_counter())
        self.header_done = False

    def warm(self, state, ctx):
        """Compile the totals' and the scan's kernels in the set-up (the snapshots share
        them), on no rows."""
        from ..diagnostics import warm

        warm(state, ctx)
        self.scan.warm(state, ctx)

    def local_terms(self, state, ctx) -> tuple[float, float, int, float]:
        """This rank's (E_kin trans (J), E_kin rot (J), touching pairs, largest overlap over
        the smaller radius), from the host arrays."""
        from ..diagnostics import pair_contacts
        from ..kernels import cpu

        p = state.particles
        ke_t, ke_r, _ = cpu.body_energies(p.n_owned, p.mass, p.radius, p.x, p.v, p.omega,
                                          self.no_gravity)
        self.scan.failure(state, ctx)        # fills the overlap ratios of the owned rows
        worst = float(self.scan.ratio[:p.n_owned].max()) if p.n_owned else 0.0
        return float(ke_t), float(ke_r), pair_contacts(state), worst

    def values(self, state, ctx) -> dict:
        """The line's numbers (collective under MPI: the same two reductions on every rank,
        whatever its device)."""
        ke_t, ke_r, contacts, worst = self.local_terms(state, ctx)
        if self.mpi:
            from mpi4py import MPI

            ke_t, ke_r, c = ctx.comm.allreduce(np.array([ke_t, ke_r, float(contacts)]),
                                               op=MPI.SUM)
            contacts = int(c)
            worst = ctx.comm.allreduce(worst, op=MPI.MAX)
        sums = {"ke_trans": float(ke_t), "ke_rot": float(ke_r), "contacts": int(contacts)}
        step0, t0 = self.last
        now = time.perf_counter()
        rate = (state.step - step0) * ctx.n_particles / (now - t0) if now > t0 else 0.0
        self.last = (state.step, now)
        return {"step": state.step, "time/s": state.time, "ke_trans/J": sums["ke_trans"],
                "ke_rot/J": sums["ke_rot"], "contacts": sums["contacts"],
                "max_overlap": max(worst, 0.0), "lambda": ctx.lam,
                "particle-steps/s": rate if state.step > step0 else float("nan")}

    def run(self, state, ctx):
        row = self.values(state, ctx)
        echo = getattr(ctx, "echo", None)
        if ctx.rank != 0 or echo is None:
            return
        cols = [c for c in COLUMNS if c != "lambda" or self.mpi]
        if not self.header_done:
            echo("thermo: " + "  ".join(f"{c:>13}" for c in cols))
            self.header_done = True
        fmt = {"step": "{:>13,d}", "contacts": "{:>13,d}"}
        echo("thermo: " + "  ".join(fmt.get(c, "{:>13.6g}").format(row[c]) for c in cols))
