"""Error types and the exit status each maps to.

``ConfigError`` (status 2) is raised before any output is touched; ``PhysicsError``
(status 3) stops a running simulation and names the step, the particle and the rank;
``OutputError`` (status 4) says that the output folder or a file in it cannot be written
(not a folder, read-only, full, in use by another run), naming the path.
"""

from __future__ import annotations

EXIT_CONFIG = 2
EXIT_PHYSICS = 3
EXIT_OUTPUT = 4


class DemflowError(Exception):
    """Base of all errors that demflow reports to the user without a traceback."""

    exit_status = 1


class ConfigError(DemflowError):
    """A scene, a particle file or a command-line value is invalid.

    The message names the file, the key path, what was expected and what was found.
    """

    exit_status = EXIT_CONFIG

    def __init__(self, problems: list[str] | str):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


class PhysicsError(DemflowError):
    """The simulation reached a state it cannot continue from (NaN, coincident particles, ...)."""

    exit_status = EXIT_PHYSICS

    def __init__(self, message: str, *, step: int | None = None, particle: int | None = None,
                 rank: int = 0, cause: str = "", fix: str = "", collective: bool = False):
        # collective: every rank raises this same error at the same point (a guard decided
        # by all ranks), so the ranks can end together without MPI_Abort
        self.step, self.particle, self.rank = step, particle, rank
        self.collective = collective
        # what raises the same error on another rank (demflow.parallel.alone)
        self.fields = dict(message=message, step=step, particle=particle, rank=rank,
                           cause=cause, fix=fix)
        parts = [message]
        where = []
        if step is not None:
            where.append(f"step {step}")
        if particle is not None:
            where.append(f"particle id {particle}")
        where.append(f"rank {rank}")
        parts.append("at " + ", ".join(where))
        if cause:
            parts.append(f"likely cause: {cause}")
        if fix:
            parts.append(f"fix: {fix}")
        super().__init__("; ".join(parts))


class OutputError(DemflowError):
    """The output cannot be written: the path, what was tried and the system's reason."""

    exit_status = EXIT_OUTPUT

    @classmethod
    def from_os(cls, what: str, path, exc: OSError) -> "OutputError":
        reason = exc.strerror or str(exc)
        hint = {28: "the disk is full", 122: "the disk quota is used up",
                27: "the file-size limit (ulimit -f) is reached",
                30: "the file system is read-only",
                13: "no write permission"}.get(exc.errno)
        return cls(f"cannot {what} '{path}': {reason}" + (f" ({hint})" if hint else ""))
