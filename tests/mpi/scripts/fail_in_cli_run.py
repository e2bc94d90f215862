"""Under mpiexec: ``demflow run`` (the real CLI) where one rank's first half-kick raises at
step 5 (the only mock: it makes the failure happen). The run's teardown must make no
collective call on that rank, which the others, inside the step's reductions, would never
answer; the abort hook then ends every rank."""

import sys

from demflow import cli
from demflow.stages.integrate import IntegrateFirst

bad_rank, scene, out = int(sys.argv[1]), sys.argv[2], sys.argv[3]
original = IntegrateFirst.run


def failing(self, state, ctx):
    original(self, state, ctx)
    if ctx.rank == bad_rank and state.step == 5:
        raise RuntimeError(f"deliberate failure on rank {ctx.rank}")


IntegrateFirst.run = failing
sys.argv = ["demflow", "run", scene, "--out", out, "--quiet"]
cli.main()
