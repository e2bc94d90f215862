"""The Python interface: drive a simulation from a script, as HOOMD and Yade users do.

::

    import demflow

    with demflow.load("configs/demo.yaml", out="out/scripted", overwrite=True) as sim:
        sim.every(100, lambda s: print(s.step, s.totals()["ke_trans"]))
        sim.run(1000)                           # steps of the scene's dt
        p = sim.particles()                     # numpy arrays ordered by particle id
        sim.set(v=p["v"] * 0.5)                 # change particle arrays between runs
        sim.run(1000)
        sim.checkpoint()                        # out/scripted/ckpt/step_0000002000.h5

Arrays are in SI units and ordered by particle id, whatever order the kernels keep them
in. A scene is a YAML file or a dict with the same keys. Changing positions, velocities or
angular velocities between runs makes the next run start as a new run does: the neighbour
list is rebuilt and the forces are evaluated at the changed state (LAMMPS' ``run`` setup);
an unchanged state continues bit for bit. One process (no MPI) here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from .errors import ConfigError

SETTABLE = ("x", "v", "omega")
READABLE = ("id", "x", "v", "omega", "force", "torque", "radius", "mass", "material")


def load(scene, out=None, overwrite: bool = False, device: str | None = None) -> "Sim":
    """A simulation of ``scene`` (a YAML path, or a dict of scene keys), writing into
    ``out`` (default: the scene's output.dir, else out/<name>). ``overwrite`` replaces
    another run's output there, as ``demflow run --overwrite`` does."""
    import yaml

    from .build import build
    from .config import load_scene, parse_scene

    if isinstance(scene, dict):
        text = yaml.safe_dump(scene, sort_keys=False)
        parsed, path = parse_scene(text, "<dict>"), "<dict>"
    elif isinstance(scene, (str, Path)):
        parsed, text = load_scene(scene)
        path = str(scene)
    else:
        raise ConfigError(f"expected a scene file or a dict of scene keys; got "
                          f"{type(scene).__name__}")
    return Sim(build(parsed, text, path, out_dir=out, device=device, overwrite=overwrite))


class Sim:
    """A running simulation: :meth:`run`, read and change particles, callbacks, checkpoints."""

    def __init__(self, simulation):
        self._sim = simulation
        self._callbacks: list[tuple[int, Callable]] = []
        self._changed = False
        self._closed = False

    def _open(self, what: str) -> None:
        """A closed simulation's output files are closed and final: no more steps, changes
        or checkpoints."""
        if self._closed:
            raise ConfigError(f"{what}: the simulation is closed (close() or the end of its "
                              f"with block); load the scene again, or resume from a "
                              f"checkpoint")

    # -- what the state is ------------------------------------------------------------------
    @property
    def step(self) -> int:
        return self._sim.state.step

    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return self._sim.state.time

    @property
    def dt(self) -> float:
        """The time step (s)."""
        return self._sim.state.dt

    @property
    def n(self) -> int:
        return self._sim.ctx.n_particles

    @property
    def out(self) -> Path:
        return Path(self._sim.ctx.out_dir)

    @property
    def stages(self) -> list[str]:
        return list(self._sim.pipeline.keys)

    # -- running -------------------------------------------------------------------------------
    def run(self, steps: int) -> "Sim":
        """Advance ``steps`` steps, calling the callbacks on their steps."""
        self._open("run")
        if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 0:
            raise ConfigError(f"run: expected a number of steps >= 0, got {steps!r}")
        sim = self._sim
        if not sim.started:
            sim.start(int(steps))
        elif self._changed:
            sim.pipeline.prime(sim.state, sim.ctx, forces=True)
        self._changed = False
        callbacks = self._callbacks
        progress = (lambda step: [fn(self) for every, fn in callbacks if step % every == 0]) \
            if callbacks else None
        sim.pipeline.run(sim.state, sim.ctx, int(steps), progress)
        return self

    def every(self, steps: int, callback: Callable[["Sim"], object]) -> "Sim":
        """Call ``callback(sim)`` after every step that is a multiple of ``steps``."""
        if not isinstance(steps, int) or steps < 1:
            raise ConfigError(f"every: expected steps >= 1, got {steps!r}")
        if not callable(callback):
            raise ConfigError(f"every: expected a function of the simulation, got "
                              f"{type(callback).__name__}")
        self._callbacks.append((steps, callback))
        return self

    # -- particles ---------------------------------------------------------------------------
    def _host(self):
        sim = self._sim
        sim.pipeline.sync_host(sim.state)
        p = sim.state.particles
        return p, np.argsort(p.gid[:p.n_owned], kind="stable")

    def particles(self, *names: str) -> dict:
        """Copies of particle arrays ordered by id (all of :data:`READABLE` by default)."""
        names = names or READABLE
        unknown = [k for k in names if k not in READABLE]
        if unknown:
            raise ConfigError(f"particles: unknown array(s) {unknown}; expected some of "
                              f"{', '.join(READABLE)}")
        p, order = self._host()
        field = {"id": "gid"}
        return {k: getattr(p, field.get(k, k))[:p.n_owned][order].copy() for k in names}

    def set(self, **arrays) -> "Sim":
        """Replace particle arrays (x in m, v in m/s, omega in rad/s), ordered by id; the
        next :meth:`run` rebuilds the list and evaluates the forces at the new state."""
        self._open("set")
        p, order = self._host()
        n = p.n_owned
        for k, value in arrays.items():
            if k not in SETTABLE:
                raise ConfigError(f"set: '{k}' cannot be set; expected some of "
                                  f"{', '.join(SETTABLE)}")
            a = np.asarray(value, dtype=np.float64)
            if a.shape != (n, 3) or not np.isfinite(a).all():
                got = (f"shape {a.shape}" if a.shape != (n, 3) else
                       f"{int((~np.isfinite(a)).any(axis=1).sum())} non-finite rows")
                raise ConfigError(f"set: '{k}' must be a finite ({n}, 3) array ordered by "
                                  f"particle id; got {got}")
            if k == "x":
                lo, hi = (np.asarray(b) for b in (self._sim.ctx.scene.domain.lo,
                                                  self._sim.ctx.scene.domain.hi))
                if ((a < lo) | (a > hi)).any():
                    raise ConfigError("set: every position must lie inside the domain")
            getattr(p, k)[:n][order] = a
        if self._sim.state.device is not None:
            self._sim.state.device.host_dirty = True
        if self._sim.state.neighbours is not None:
            self._sim.state.neighbours.touching_step = -1   # its flags are the old positions'
        self._changed = True
        return self

    # -- output --------------------------------------------------------------------------------
    def totals(self) -> dict:
        """Energies (J) and contact counts of the current state."""
        from .diagnostics import totals

        self._host()
        return totals(self._sim.state, self._sim.ctx)

    def checkpoint(self, path=None) -> Path:
        """Write a checkpoint (default: ckpt/step_N.h5 in the output folder); ``demflow
        resume`` continues from it."""
        from .io.checkpoint import write_checkpoint

        self._open("checkpoint")
        sim = self._sim
        if not sim.claimed:
            sim.claim_output()
        self._host()
        path = Path(path) if path is not None else (
            Path(sim.ctx.out_dir) / "ckpt" / f"step_{sim.state.step:010d}.h5")
        return write_checkpoint(path, sim.state, sim.ctx)

    def close(self) -> None:
        """Finish the output files (a second call does nothing)."""
        if self._sim.started and not self._closed:
            self._sim.close()
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
