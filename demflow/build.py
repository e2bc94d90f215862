"""Assemble a simulation from a scene: particles, derived numbers and the stage pipeline.

Only what the scene requires is built: each registered stage is asked ``needed(scene, facts)``
and says why; :func:`describe` prints the result.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import physics
from .kernels import laws
from .config.schema import Scene
from .pipeline import STEP_ORDER, Pipeline
from .geometry.periodic import PeriodicBox
from .geometry.walls import MESH_SLOTS, WallSet, wall_gaps
from .scenes import INITIAL_BYTES, InitialParticles, fixed_marks, generate
from .stages.forces import ContactForces
from .stages.checkpoint import Checkpoint
from .stages.guards import Guards
from .stages.integrate import IntegrateFinal, IntegrateFirst, fold_gravity
from .stages.neighbours import ContactSearch, HistoryRemap, RebuildCheck
from .stages.parallel import (DecideRepartition, EmulatedSlowdown, GhostExchange, MeasureLoad,
                              RcbMigrate)
from .stages.flows import FlowState, Insert, OutletCount, Outlets
from .stages.periodic import PeriodicWrap
from .stages.rerun_log import RerunLog
from .stages.snapshots import Snapshots
from .stages.thermo import Thermo
from .stages.walls import Gravity, Walls
from .state import NeighbourList, Particles, RunContext, SimState

# registered stage classes; their order in the step is STEP_ORDER
REGISTRY = {cls.key: cls for cls in (IntegrateFirst, Insert, RebuildCheck, MeasureLoad,
                                     DecideRepartition, Outlets, OutletCount, PeriodicWrap,
                                     RcbMigrate, GhostExchange, ContactSearch, HistoryRemap,
                                     ContactForces, Walls, Gravity, IntegrateFinal,
                                     EmulatedSlowdown, Guards, Thermo, Snapshots, Checkpoint,
                                     RerunLog)}

FORCE_WRITERS = ("contact_forces", "walls", "gravity")
# the stages that write into the output folder
OUTPUT_KEYS = ("snapshots", "checkpoint", "rerun_log")

# fields present before any stage runs
INITIAL_FIELDS = ("gid", "x", "v", "omega", "radius", "mass", "inv_mass", "inv_inertia",
                  "material", "x_ref", "force", "torque", "spring", "wall_spring", "order",
                  "neighbours", "weights")


def _make_stage(cls, scene: Scene):
    if cls is Snapshots:
        return Snapshots(scene.output.snapshots.every)
    if cls is RerunLog:
        return RerunLog(scene.output.rerun.every)
    if issubclass(cls, Guards):
        return cls(scene.guards.every)
    if cls is Checkpoint:
        c = scene.output.checkpoints
        return Checkpoint(c.every, c.keep)
    if issubclass(cls, Thermo):
        return cls(scene.output.thermo)
    return cls()


def time_step(scene: Scene, init: InitialParticles) -> float:
    """dt (s): given; a fraction of the smallest Rayleigh time of the particles; or ``auto``,
    min(f T_R, t_c / N) with t_c the contact time at the expected impact speed."""
    t = scene.time
    if t.dt == "auto":
        dt = t.auto.rayleigh_fraction * min_rayleigh_time(scene, init)
        speed, _ = expected_impact_speed(scene, init, t.auto.impact_speed)
        if speed > 0.0:
            dt = min(dt, smallest_contact_time(scene, init, speed)[0] / t.auto.steps_per_contact)
        return dt
    if t.dt is not None:
        return float(t.dt)
    return t.rayleigh_fraction * min_rayleigh_time(scene, init)


def expected_impact_speed(scene: Scene, init: InitialParticles, given=None):
    """The largest relative speed expected at a contact (m/s) and where it comes from: the
    larger of twice the fastest initial speed (head-on) and the free-fall speed over the domain
    height, unless given."""
    if given is not None:
        return float(given), "given"
    fastest = float(np.linalg.norm(init.v, axis=1).max()) if init.n else 0.0
    g = float(np.linalg.norm(scene.gravity))
    height = float(np.asarray(scene.domain.hi)[2] - np.asarray(scene.domain.lo)[2])
    speed, note = 2.0 * fastest, "twice the fastest initial speed (head-on)"
    if g > 0.0 and math.sqrt(2.0 * g * height) > speed:
        speed, note = math.sqrt(2.0 * g * height), "free fall over the domain height"
    return speed, note


def smallest_contact_time(scene: Scene, init: InitialParticles, speed: float):
    """Contact time (s) of two of the smallest particles meeting at ``speed`` (m/s), and the
    name of their material: Hertz t_c = 2.9432 delta_max / v, or pi sqrt(m*/kn) for the
    linear law (undamped)."""
    k = int(np.argmin(init.radius))
    name = list(scene.materials)[int(init.material[k])]
    mat = scene.materials[name]
    r = float(init.radius[k])
    m = mat.density * 4.0 / 3.0 * math.pi * r ** 3
    if scene.contact.law == "hertz_mindlin":
        e_star = laws.effective_modulus(mat.youngs_modulus, mat.poisson_ratio,
                                        mat.youngs_modulus, mat.poisson_ratio)
        return physics.hertz_contact_time(e_star, r / 2, m / 2, speed), name
    return math.pi / math.sqrt(scene.contact.stiffness.normal / (m / 2)), name


def min_rayleigh_time(scene: Scene, init: InitialParticles) -> float:
    return physics.smallest_rayleigh_time(scene, init.material, init.radius)


def n_steps(scene: Scene, dt: float) -> int:
    if scene.time.steps is not None:
        return int(scene.time.steps)
    return int(round(scene.time.end_time / dt))


@dataclass
class Simulation:
    pipeline: Pipeline
    state: SimState
    ctx: RunContext
    reasons: dict
    steps: int
    init: InitialParticles
    started: bool = False
    mine: np.ndarray = None       # the global ids this rank took from the initial state
    # the initial particles and a sphere of each insertion's extreme radii: what the time
    # step, the grid and the derived numbers serve (init itself without insertions)
    sized: InitialParticles = None

    resumed: bool = False
    claimed: bool = False         # the output folder is this run's (claim_output)
    process_bytes: int = 0        # resident memory before the scene's arrays (build)

    def claim_output(self, say=None) -> None:
        """Collective: make the output folder this run's (:mod:`demflow.io.run_folder`)."""
        from .io.run_folder import claim

        ctx = self.ctx
        claim(ctx.out_dir, ctx.run_id, continuing=self.resumed, overwrite=ctx.overwrite,
              scene_name=ctx.scene.name, scene_path=ctx.scene_path, step=self.state.step,
              comm=ctx.comm, say=say, command=ctx.command)
        self.claimed = True

    def writes_output(self) -> bool:
        return any(k in self.pipeline for k in OUTPUT_KEYS)

    def start(self, n_steps: int) -> None:
        # the whole scene's initial arrays (about 100 B per particle, on every rank) serve
        # only the build and describe(): freed before the state's first list is built
        self.init = self.sized = None
        if not self.claimed and self.writes_output():
            self.claim_output()
        self.ctx.last_step = self.state.step + n_steps
        if self.ctx.device != "cpu" and self.state.device is None:
            from .device import DeviceMirror, activate

            activate(self.ctx.device)
            self.state.device = DeviceMirror(self.state, self.ctx)
        self.pipeline.setup(self.state, self.ctx)
        self.pipeline.prime(self.state, self.ctx, forces=not self.resumed)
        for s in self.pipeline.stages:
            if s.key in ("snapshots", "rerun_log") and s.trigger(self.state, self.ctx):
                self.pipeline.run_stage(s, self.state, self.ctx)   # host data made current first
        if self.ctx.size > 1:
            # every rank's set-up (its compilation included) ends before any rank's loop
            # starts: the loop's first collective would otherwise charge the slowest
            # rank's set-up to every other rank's loop time
            self.ctx.comm.Barrier()
        self.started = True

    def run(self, n_steps: int | None = None, progress=None) -> None:
        n_steps = self.steps if n_steps is None else n_steps
        if not self.started:
            self.start(n_steps)
        self.pipeline.run(self.state, self.ctx, n_steps, progress)

    def close(self) -> None:
        from .io.run_folder import release

        self.pipeline.teardown(self.state, self.ctx)
        if self.claimed and self.ctx.rank == 0:
            release(self.ctx.out_dir)

    def owned_sorted(self):
        """Owned particle arrays ordered by global id (for tests and output)."""
        p = self.state.particles
        n = p.n_owned
        order = np.argsort(p.gid[:n], kind="stable")
        out = {k: getattr(p, k)[:n][order] for k in ("gid", "x", "v", "omega", "force", "torque")}
        if self.ctx.periodic is not None:    # in the domain whatever the rebuild schedule
            out["x"] = self.ctx.periodic.wrapped(out["x"])
        return out


def initial_partition(scene: Scene, init: InitialParticles, size: int, weights):
    """The weighted RCB of all particles into ``size`` parts (a
    :class:`demflow.parallel.rcb.Partition`: every particle's rank, the boxes, the cuts),
    computed identically by every rank (each holds the whole initial state)."""
    from mpi4py import MPI

    from .parallel.rcb import weighted_rcb

    return weighted_rcb(MPI.COMM_SELF, init.x, np.ones(init.n), np.arange(init.n), weights,
                        scene.domain.lo, scene.domain.hi, parts=size)


def _run_id(comm) -> str:
    """A new run id, the same on every rank."""
    from .io.run_folder import new_run_id

    rid = new_run_id()
    return comm.bcast(rid, root=0) if comm is not None and comm.size > 1 else rid


def build(scene: Scene, scene_text: str = "", scene_path: str = "<scene>",
          out_dir: str | Path | None = None, init: InitialParticles | None = None,
          replace: dict | None = None, comm=None, weights=None,
          device: str | None = None, overwrite: bool = False,
          dt: float | None = None, meshes=None, resumed: bool = False,
          flows=None) -> Simulation:
    """Build the simulation of a validated scene on this rank of ``comm`` (None: one rank).
    ``replace`` maps stage keys to stage objects; ``device`` is cpu, cuda or auto (default:
    the scene's ``parallel.devices``, else cpu); ``dt`` overrides the scene's (s); ``meshes``
    gives the placed triangles of ``walls.meshes`` (a checkpoint's), else they are read from
    their files; ``resumed`` says that ``init`` comes from a checkpoint (its particles may rest
    on the walls, and the initial-overlap checks are not made); ``flows`` the insertion
    and outlet counters to continue from (:class:`demflow.stages.flows.FlowState`)."""
    from .device import choose_device
    from .memory import return_large_blocks

    return_large_blocks()
    before = resident_bytes()           # the process before the scene's arrays exist
    base = Path(scene_path).parent if scene_path and not scene_path.startswith("<") else Path(".")
    size = comm.size if comm is not None else 1
    rank = comm.rank if comm is not None else 0
    if init is None:
        init = generate(scene, base, scene_path)
    # the particles the time step and the grid serve: these and those insertions will add
    sized = init.with_inserted_sizes(scene)
    # a resumed run keeps the dt its run chose at its start (dt: auto and rayleigh_fraction
    # derive it from the initial particles, which a checkpoint no longer holds)
    dt = time_step(scene, sized) if dt is None else float(dt)
    on = choose_device(device, scene, comm)
    real = np.float64 if scene.precision == "float64" else np.float32
    r_max = float(sized.radius.max())
    skin = float(scene.neighbour.skin if scene.neighbour.skin is not None else 0.2 * r_max)
    periodic = PeriodicBox.from_scene(scene, r_max, skin, real)
    if periodic is not None:
        # fixed-point positions along the periodic axes from the start; a new run's inside
        # the domain (a resumed run's as its checkpoint holds them: its next rebuild wraps)
        periodic.snap(init.x, init.n)
        if not resumed:
            periodic.wrap(init.x, init.n)
    walls = WallSet(scene, base, meshes=meshes)
    if not resumed:
        walls.check_initial(init.x, init.radius, scene.checks.max_initial_overlap,
                            float(init.radius.max()) if init.n else 0.0)
    history = physics.needs_history(scene)
    rotate = physics.needs_rotation(scene)
    if weights is None and scene.parallel.weights is not None \
            and len(scene.parallel.weights) == size:
        weights = scene.parallel.weights    # (a run of another rank count starts equal)
    weights = (np.full(size, 1.0 / size) if weights is None
               else np.asarray(weights, dtype=np.float64) / np.sum(weights))
    boxes = axes = None
    if size > 1:
        part = initial_partition(scene, init, size, weights)
        boxes, axes = part.boxes, part.axes
        mine = np.nonzero(part.dest == rank)[0]
    else:
        mine = np.arange(init.n)
    p = Particles(len(mine), real=real, n_walls=walls.n_analytic, wall_history=history,
                  mesh_slots=MESH_SLOTS if walls.mesh is not None else 0)
    p.gid[:] = init.gid[mine]
    p.x[:] = init.x[mine]
    p.v[:] = init.v[mine]
    p.omega[:] = init.omega[mine]
    p.radius[:] = init.radius[mine]
    p.material[:] = init.material[mine]
    tables = physics.contact_tables(scene, dt)
    p.set_mass_properties(tables.density, init.fixed[mine])
    p.x_ref[:] = p.x
    state = SimState(particles=p, dt=dt)
    out = Path(out_dir) if out_dir is not None else Path(scene.output.dir or f"out/{scene.name}")
    ctx = RunContext(scene=scene, scene_text=scene_text, scene_path=scene_path, tables=tables,
                     walls=walls,
                     gravity=np.asarray(scene.gravity, dtype=np.float64), out_dir=out,
                     history=history, rotate=rotate, rank=rank, size=size, comm=comm,
                     weights=weights, boxes=boxes, rcb_axes=axes, device=on,
                     run_id=_run_id(comm),
                     overwrite=overwrite)
    ctx.r_max = r_max
    ctx.n_particles = init.n
    ctx.flows = (flows if flows is not None else
                 FlowState(int(init.gid[-1]) + 1 if init.n else 0))
    ctx.skin = skin
    ctx.periodic = periodic
    ctx.quantum = periodic.q if periodic is not None else np.zeros(3)
    state.neighbours = NeighbourList.empty(p.n_owned, p.real, history, ctx.skin)
    facts = {"n_particles": sized.n, "n_walls": walls.n_walls, "size": size,
             "periodic": periodic is not None}
    stages, reasons = [], {}
    for key in STEP_ORDER:
        cls = REGISTRY.get(key)
        if cls is None:
            continue
        ok, why = cls.needed(scene, facts)
        reasons[key] = (ok, why)
        if ok:
            if on != "cpu":
                from .stages.cuda import CUDA_STAGES

                cls = CUDA_STAGES.get(key, cls)
            stage = (replace or {}).get(key) or _make_stage(cls, scene)
            stages.append(stage)
    if fold_gravity(stages):      # the CPU's own stages only (a GPU rank's are subclasses)
        ok, why = reasons["gravity"]
        reasons["gravity"] = (ok, why + ", added in integrate_final's pass (set-up: here)")
    ctx.stage_keys = [s.key for s in stages]
    ctx.assigning_force_stage = next((s.key for s in stages if s.key in FORCE_WRITERS), "")
    pipeline = Pipeline(stages, INITIAL_FIELDS)
    sim = Simulation(pipeline, state, ctx, reasons, n_steps(scene, dt), init, sized=sized)
    sim.mine = mine
    sim.process_bytes = before
    return sim


def resident_bytes() -> int:
    """This process's resident memory now (bytes; 0 where /proc is missing)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


# compiled kernels loaded by a run beyond what describe's process holds (measured: a run of
# 8,000 particles peaks at 183 MiB, its build starts at about 150 MiB)
KERNEL_BYTES = 30 * 2**20


def memory_estimate(sim: Simulation) -> dict:
    """The peak resident memory of running ``sim`` on this rank (bytes), from what it holds:

    * the process itself (interpreter, numpy, numba, h5py: its resident memory now);
    * per particle, the state's arrays (the wall springs for the particles that start near a
      wall: the others' pages are never written); then the larger of the initial arrays (104 B, held
      by the build and freed before the first list) and a list build: the cell grid
      (cell, order, permutation, cell starts) and the entries;
    * per neighbour-list entry, counted at the initial positions (cutoff r_i + r_j + skin):
      the index (4 B, 8 past 2^31 rows), the partner id (8), the touching flag (1), with
      history the spring (3 reals, and the old springs again while a rebuild remaps them),
      with the two-pass kernel the pair slot (4) and half a pair-buffer row (4.5 reals).
    For a run whose kernels are in the cache: compiling them costs a first run about
    100 MiB more for a while. Checked against measured peaks in
    tests/test_memory_estimate.py (within 30 %)."""
    from .kernels import cells

    init, p, ctx = sim.init, sim.state.particles, sim.ctx
    real = p.real.itemsize
    n = init.n
    arrays = p.per_particle_arrays()
    per_particle = sum(a.itemsize * (a.size // max(p.n_owned, 1))
                       for k, a in arrays.items() if k not in ("wall_spring", "mesh_hist",
                                                                "mesh_tag"))
    # the wall springs are zeroed pages that only the rows touching a wall ever write: count
    # them for the particles that start within a cell of a wall
    wall_row = arrays["wall_spring"].itemsize * (arrays["wall_spring"].size // max(p.n_owned, 1))
    if wall_row:
        reach = init.radius + 2.0 * ctx.r_max + ctx.skin
        near = np.zeros(n, dtype=bool)
        for q in range(ctx.walls.n_analytic):
            near |= wall_gaps(ctx.walls.geo, q, init.x) < reach
        per_particle += wall_row * float(near.mean()) if n else 0
    per_particle = int(round(per_particle))
    grid = 8 + 8 + 8 + 4 * 8
    lo, inv_h, dims = cells.grid_for(init.x, n, 2.0 * ctx.r_max + ctx.skin)
    cell = cells.cell_index(n, init.x, lo, inv_h, dims)
    start, order = cells.bin_by_cell(cell, int(np.prod(dims)))
    entries = int(cells.count_neighbours(n, init.x, init.radius, fixed_marks(init.fixed),
                                         ctx.skin, cell, start, order,
                                         dims).sum())
    per_entry = (4 if n < 2**31 else 8) + 8 + 1
    if ctx.history:
        per_entry += 3 * real * 2
    if ctx.scene.neighbour.kernel == "two_pass":
        per_entry += 4 + 4.5 * real
    base = sim.process_bytes + KERNEL_BYTES
    # the initial arrays are freed before the first list is built: the peak is the larger
    # of the build (state + initial arrays) and a list build (state + grid + list)
    data = n * per_particle + max(n * INITIAL_BYTES, n * grid + entries * per_entry)
    return {"total": base + data, "note": f"{base / 2**20:.0f} MiB the process, "
            f"{per_particle} B/particle, then the larger of {INITIAL_BYTES} B/particle of "
            f"initial arrays and a list build: {grid} B/particle of grid + "
            f"{entries / max(n, 1):.1f} entries/particle x {per_entry:g} B"}


# the stable and accurate fractions that run and describe warn beyond (DESIGN section 5)
RAYLEIGH_LIMIT = 0.2
MIN_STEPS_PER_CONTACT = 20.0


def dt_warnings(scene: Scene, init: InitialParticles, dt: float) -> list[str]:
    """What is wrong with dt against the Rayleigh time and the contact time, in words;
    ``init``: the particles dt serves, those insertions will add among them
    (:attr:`Simulation.sized`)."""
    out = []
    t_r = min_rayleigh_time(scene, init)
    if dt > RAYLEIGH_LIMIT * t_r:
        out.append(f"dt = {dt:.3g} s is {dt / t_r:.2f} of the Rayleigh time T_R = {t_r:.3g} s; "
                   f"above {RAYLEIGH_LIMIT} the packing may be inaccurate or unstable"
                   + (" (above 1: unstable)" if dt > t_r else ""))
    impact, _ = expected_impact_speed(
        scene, init, scene.time.auto.impact_speed if scene.time.dt == "auto" else None)
    if impact > 0.0:
        t_c, _ = smallest_contact_time(scene, init, impact)
        if dt > t_c / MIN_STEPS_PER_CONTACT:
            out.append(f"dt = {dt:.3g} s resolves a contact (t_c = {t_c:.3g} s at {impact:.3g} "
                       f"m/s) in only {t_c / dt:.1f} steps (fewer than "
                       f"{MIN_STEPS_PER_CONTACT:g})")
    return out


def inserted_note(scene) -> str:
    """What the insertion sources add, in words."""
    parts = []
    for s, src in enumerate(scene.particles):
        ins = src.insert
        if ins is None:
            continue
        rate = f"{ins.rate:g} /s" if ins.rate is not None else f"{ins.mass_rate:g} kg/s"
        until = [f"{ins.count:,} spheres"] if ins.count is not None else []
        until += [f"{ins.mass:g} kg"] if ins.mass is not None else []
        until += [f"t = {ins.until:g} s"] if ins.until is not None else []
        parts.append(f"particles[{s}]: {rate} from t = {ins.start:g} s every "
                     f"{ins.interval:g} s until " + (" or ".join(until) or "the end"))
    return "; ".join(parts)


def describe(sim: Simulation) -> str:
    """The assembled pipeline and the derived numbers of a scene, in SI units."""
    scene, init, p = sim.ctx.scene, sim.init, sim.state.particles
    dt = sim.state.dt
    lines = [f"scene '{scene.name}' ({sim.ctx.scene_path})", "", "pipeline (in step order):"]
    for key, (ok, why) in sim.reasons.items():
        mark = "+" if ok else "-"
        stage = sim.pipeline[key] if ok else None
        when = f" [{stage.trigger!r}]" if stage is not None else ""
        lines.append(f"  {mark} {key:<16}{when}  {why}")
    lines.append(f"  rotation: {'integrated' if sim.ctx.rotate else 'off (no friction or rolling resistance: no torque can arise)'}")
    lines.append(f"  contact history: {'per contact, remapped at rebuilds' if sim.ctx.history else 'none'}")
    m = p.mass[:p.n_owned]
    mass = float(m[m > 0].sum())
    n_fixed = int((m < 0).sum())
    n_initial = init.n
    init = sim.sized     # the particles to come count for the numbers
    t_r = min_rayleigh_time(scene, init)
    impact, impact_note = expected_impact_speed(
        scene, init, scene.time.auto.impact_speed if scene.time.dt == "auto" else None)
    how = {"auto": f"auto: min({scene.time.auto.rayleigh_fraction} T_R, t_c/"
                   f"{scene.time.auto.steps_per_contact:g})"}.get(scene.time.dt, "")
    lines += ["", "derived numbers:",
              f"  particles            {n_initial:,}" + (
                  f" at the start; insertions add {inserted_note(scene)}"
                  if init.n > n_initial else ""),
              f"  total mass           {mass:.6g} kg" + (
                  f" (free particles; {n_fixed:,} fixed, {float(-m[m < 0].sum()):.6g} kg)"
                  if n_fixed else ""),
              f"  radius               {init.radius.min():.6g} .. {init.radius.max():.6g} m",
              f"  time step dt         {dt:.6g} s ({sim.steps:,} steps, {sim.steps * dt:.6g} s)"
              + (f" [{how}]" if how else ""),
              f"  Rayleigh time T_R    {t_r:.6g} s (dt = {dt / t_r:.3g} T_R)"]
    warnings = dt_warnings(scene, init, dt)
    if sim.ctx.scene.outlets.any:
        o = sim.ctx.scene.outlets
        lines.append("  outlets              " + ", ".join(
            ([f"open faces {', '.join(o.faces)}"] if o.faces else [])
            + ([f"{len(o.regions)} region(s)"] if o.regions else []))
            + " (removed counts and mass in snapshots.h5 /totals)")
    if impact > 0.0:
        t_c, name = smallest_contact_time(scene, init, impact)
        lines.append(f"  contact time t_c     {t_c:.6g} s at {impact:.3g} m/s ({impact_note}; "
                     f"smallest '{name}' particles) (dt = {dt / t_c:.3g} t_c)")
    est = memory_estimate(sim)
    lines.append(f"  memory estimate      {est['total'] / 2**20:.1f} MiB peak ({est['note']})")
    lines.append(f"  precision            {scene.precision}")
    if sim.ctx.periodic is not None:
        lines.append(f"  periodic             {sim.ctx.periodic.describe()}")
    walls = sim.ctx.walls.describe()
    if walls:
        lines += ["", "walls (their forces and torques are in snapshots.h5 /totals/wall_load):"]
        lines += [f"  {w}" for w in walls]
    if warnings:
        lines += ["", "warnings:"] + [f"  ! {w}" for w in warnings]
    return "\n".join(lines)
