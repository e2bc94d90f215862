"""Under mpiexec: a stage raises on one rank mid-run; the abort hook must end every rank."""

import sys

import yaml
from mpi4py import MPI

from demflow.build import build
from demflow.config import parse_scene
from demflow.parallel.comm import install_abort_hook
from demflow.stages.walls import Gravity

comm = MPI.COMM_WORLD
install_abort_hook(comm)
bad_rank = int(sys.argv[1])


class FailingGravity(Gravity):
    """Injects the failure (the only mock: it makes the failure happen)."""

    def run(self, state, ctx):
        super().run(state, ctx)
        if ctx.rank == bad_rank and state.step == 5:
            raise RuntimeError(f"deliberate failure on rank {ctx.rank}")


d = {"name": "fail", "domain": {"lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1]},
     "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
     "time": {"dt": 1e-5, "steps": 100000},
     "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1]},
                                "cells": [8, 8, 8], "material": "m"}}]}
text = yaml.safe_dump(d)
sim = build(parse_scene(text, "<fail>"), text, comm=comm, replace={"gravity": FailingGravity()})
sim.run()
