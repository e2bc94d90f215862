"""The scene schema: what a YAML scene may say, with units and allowed ranges.

Every quantity is in SI units. Models are frozen and forbid unknown keys, so a misspelt key
is an error (with the near miss suggested by :mod:`demflow.config.load`), never ignored.
"""

from __future__ import annotations

import math
from typing import Annotated, List, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Strict as _Exact, Tag, \
    field_validator, model_validator

# scalars as YAML gives them, never converted: "100" or true is not a number, 1 is not a
# boolean; every real number finite (.inf and .nan are refused wherever a number is expected)
Real = Annotated[float, _Exact(), Field(allow_inf_nan=False)]
Int = Annotated[int, _Exact()]
Bool = Annotated[bool, _Exact()]
Text = Annotated[str, _Exact(), Field(min_length=1)]
PositiveFloat = Annotated[Real, Field(gt=0.0)]
NonNegativeFloat = Annotated[Real, Field(ge=0.0)]
FiniteFloat = Real
FiniteVec3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
# a scene name becomes a folder name under out/: one plain path component
SceneName = Annotated[str, _Exact(), Field(pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.+-]{0,127}$")]

# The branches of a key that takes a number or something else are chosen from the value's
# kind, so that a wrong value is reported against the branch it was meant for, not against
# every branch; load.py leaves these tags out of the key paths it reports.
BRANCH_TAGS = ("(number)", "(word)", "(distribution)")


def _number_or(other: str):
    def kind(value):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return "(number)"
        return other
    return Discriminator(kind)


SecondsOrAuto = Annotated[Union[Annotated[PositiveFloat, Tag("(number)")],
                                Annotated[Literal["auto"], Tag("(word)")]], _number_or("(word)")]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class Box(Strict):
    """An axis-aligned box [lo, hi] in metres."""

    lo: FiniteVec3
    hi: FiniteVec3

    @model_validator(mode="after")
    def _ordered(self):
        for axis, (a, b) in enumerate(zip(self.lo, self.hi)):
            if not b > a:
                raise ValueError(f"hi[{axis}] = {b} must be greater than lo[{axis}] = {a}")
        return self


class Domain(Box):
    """The domain [lo, hi] (m); along the axes named in ``periodic`` it repeats with period
    hi - lo (a particle leaving at one face comes back at the other, and contacts reach
    across). Along a periodic axis the domain must be longer than twice the contact reach
    2 r_max + skin, so that a particle meets at most one image of each partner."""

    periodic: List[Literal["x", "y", "z"]] = Field(default_factory=list)

    @field_validator("periodic")
    @classmethod
    def _distinct(cls, axes):
        if len(set(axes)) != len(axes):
            raise ValueError(f"periodic = {list(axes)} names an axis twice")
        return sorted(axes)

    @property
    def periodic_axes(self) -> tuple[int, ...]:
        """The periodic axes as indices (0, 1, 2)."""
        return tuple("xyz".index(a) for a in self.periodic)


class Material(Strict):
    """Bulk properties of a particle or wall material."""

    density: PositiveFloat = Field(description="kg/m^3")
    youngs_modulus: PositiveFloat = Field(description="Pa")
    poisson_ratio: Annotated[Real, Field(ge=0.0, lt=0.5)] = Field(description="dimensionless, [0, 0.5)")


class LinearStiffness(Strict):
    """Constant spring stiffnesses of the linear spring-dashpot law, in N/m."""

    normal: PositiveFloat
    tangential: Optional[PositiveFloat] = Field(
        default=None, description="N/m; default 2/7 of the normal stiffness")


class LinearDamping(Strict):
    """Damping coefficients of the linear law per unit effective mass, in 1/s: the normal
    and tangential dashpots are m* gamma_n and m* gamma_t (kg/s), as ``gamma_n`` and
    ``gamma_t`` of LAMMPS' ``pair gran/hooke/history``."""

    normal: NonNegativeFloat = Field(description="1/s")
    tangential: Optional[NonNegativeFloat] = Field(
        default=None, description="1/s; default half the normal (LAMMPS' NULL)")


class Contact(Strict):
    """Contact law between particles and between particles and walls.

    ``hertz_mindlin`` is LIGGGHTS' ``gran model hertz tangential history``; ``linear`` is a
    spring-dashpot law with constant stiffnesses. Damping follows from the restitution
    coefficient in both.
    """

    law: Literal["hertz_mindlin", "linear"] = "hertz_mindlin"
    restitution: Annotated[Real, Field(gt=0.0, le=1.0)] = 0.5
    friction: NonNegativeFloat = 0.5
    rolling_friction: NonNegativeFloat = 0.0
    tangential: Literal["history", "no_history"] = "history"
    clip_attraction: Bool = Field(
        default=True, description="clip the normal force to be repulsive (LIGGGHTS limitForce)")
    tangential_damping: Bool = True
    coulomb_cap: Literal["total", "elastic"] = Field(
        default="total",
        description="total: |elastic + damping| <= mu |Fn| (LAMMPS granular); "
                    "elastic: only the spring is capped (LIGGGHTS tangential history)")
    stiffness: Optional[LinearStiffness] = None
    damping: Optional[LinearDamping] = Field(
        default=None, description="linear law only: damping per unit effective mass (1/s) "
                                  "in place of the restitution's")

    @model_validator(mode="after")
    def _law_parameters(self):
        if self.law == "linear" and self.stiffness is None:
            raise ValueError("the linear law needs 'stiffness: {normal: <N/m>}'")
        if self.damping is not None:
            if self.law != "linear":
                raise ValueError("'damping' (coefficients per unit mass) belongs to the linear "
                                 "law; Hertz-Mindlin damps from the restitution")
            if "restitution" in self.model_fields_set:
                raise ValueError("give 'restitution' or 'damping', not both: each sets the "
                                 "dashpots")
        if self.law == "hertz_mindlin" and self.stiffness is not None:
            raise ValueError("'stiffness' belongs to the linear law; Hertz-Mindlin derives it "
                             "from the materials")
        return self


class Motion(Strict):
    """Prescribed rigid motion of a wall: translation at ``velocity`` (m/s) and rotation about
    ``axis`` through ``origin`` (m) at ``angular_velocity`` (rad/s, positive counter-clockwise
    about the axis) or ``rpm`` (revolutions per minute), from time ``start`` until ``stop``
    (s; the wall rests before and after). The pose at time t is the reference pose rotated by
    angle_velocity * tau about the axis and moved by velocity * tau, tau = clip(t, start,
    stop) - start."""

    velocity: FiniteVec3 = (0.0, 0.0, 0.0)
    angular_velocity: Optional[Real] = None
    rpm: Optional[Real] = None
    axis: Optional[FiniteVec3] = None
    origin: Optional[FiniteVec3] = None
    start: NonNegativeFloat = 0.0
    stop: Optional[NonNegativeFloat] = None

    @model_validator(mode="after")
    def _consistent(self):
        if self.angular_velocity is not None and self.rpm is not None:
            raise ValueError("give angular_velocity (rad/s) or rpm, not both")
        if self.axis is not None and math.sqrt(sum(c * c for c in self.axis)) == 0.0:
            raise ValueError("the axis must not be the zero vector")
        if self.stop is not None and not self.stop > self.start:
            raise ValueError(f"stop = {self.stop} s must be after start = {self.start} s")
        return self

    @property
    def omega(self) -> float:
        """The angular speed (rad/s)."""
        if self.rpm is not None:
            return self.rpm * 2.0 * math.pi / 60.0
        return self.angular_velocity or 0.0


def _unit_vector(n):
    norm = math.sqrt(sum(c * c for c in n))
    if norm == 0.0:
        raise ValueError("must not be the zero vector")
    return tuple(c / norm for c in n)


class Plane(Strict):
    """An infinite plane wall through ``point`` whose ``normal`` points into the domain."""

    point: FiniteVec3
    normal: FiniteVec3
    motion: Optional[Motion] = None

    @field_validator("normal")
    @classmethod
    def _unit(cls, n):
        return _unit_vector(n)


class _Axial(Strict):
    """The checks of a shape about an axis: ``axis`` made a unit vector, ``length`` [lo, hi]
    (where given) ordered."""

    @field_validator("axis", check_fields=False)
    @classmethod
    def _unit(cls, n):
        return _unit_vector(n)

    @model_validator(mode="after")
    def _ordered(self):
        if self.length is not None and not self.length[1] > self.length[0]:
            raise ValueError(f"length = {list(self.length)}: the second bound must be greater")
        return self


class Cylinder(_Axial):
    """A cylindrical wall: the axis through ``point`` along ``axis``, radius ``radius`` (m);
    particles ``inside`` it (a silo, a drum) or outside it (a post). ``length`` [lo, hi]
    bounds it along the axis, measured from ``point`` (m); without it the cylinder is
    infinite. By default a rotation turns about the cylinder's own axis."""

    point: FiniteVec3
    axis: FiniteVec3
    radius: PositiveFloat
    inside: Bool = True
    length: Optional[tuple[FiniteFloat, FiniteFloat]] = None
    motion: Optional[Motion] = None


class Rotation(Strict):
    """A rotation by ``angle`` degrees about ``axis`` (through the origin)."""

    axis: FiniteVec3
    angle: FiniteFloat

    @field_validator("axis")
    @classmethod
    def _unit(cls, n):
        return _unit_vector(n)


class MeshWall(Strict):
    """A triangle-mesh wall read from an STL file (ASCII or binary; the path relative to the
    scene file). Its vertices are scaled by ``scale`` (to metres), rotated by ``rotate``, then
    moved by ``translate`` (m). Degenerate triangles (zero area) are dropped with a warning."""

    file: Text
    scale: PositiveFloat = 1.0
    rotate: Optional[Rotation] = None
    translate: FiniteVec3 = (0.0, 0.0, 0.0)
    motion: Optional[Motion] = None


class Walls(Strict):
    """Walls: the planes of the domain box (its faces on the axes that are not periodic), a
    list of planes, cylinders and triangle meshes.

    Without ``material`` the walls are rigid (E = infinity); with it, every wall is of that
    material (an infinite sphere of it in the contact law).
    """

    box: Bool = False
    planes: list[Plane] = Field(default_factory=list)
    cylinders: list[Cylinder] = Field(default_factory=list)
    meshes: list[MeshWall] = Field(default_factory=list)
    material: Optional[Text] = None

    @model_validator(mode="after")
    def _at_most_64(self):
        n = 6 * self.box + len(self.planes) + len(self.cylinders)
        if n > 64:
            raise ValueError(f"at most 64 planes and cylinders (the box counts 6); got {n}")
        return self


class AutoStep(Strict):
    """How ``time.dt: auto`` chooses the step (DESIGN section 5; defaults from
    ``benchmarks/tradeoff.md``): dt = min(rayleigh_fraction T_R, t_c / steps_per_contact), with
    t_c the Hertz contact time of the smallest particles at ``impact_speed``."""

    rayleigh_fraction: Annotated[Real, Field(gt=0.0, le=1.0)] = 0.15
    steps_per_contact: Annotated[Real, Field(ge=5.0)] = 30.0
    impact_speed: Optional[PositiveFloat] = Field(
        default=None, description="m/s; default: the larger of twice the fastest initial speed "
                                  "and the free-fall speed over the domain height")


class Time(Strict):
    """The time step: in seconds, as a fraction of the Rayleigh time, or ``auto``; the run
    length in steps or seconds."""

    dt: Optional[SecondsOrAuto] = Field(default=None, description="s")
    rayleigh_fraction: Optional[Annotated[Real, Field(gt=0.0, le=1.0)]] = None
    auto: AutoStep = Field(default_factory=AutoStep)
    steps: Optional[Annotated[Int, Field(ge=0)]] = None
    end_time: Optional[PositiveFloat] = Field(default=None, description="s")

    @model_validator(mode="after")
    def _one_of_each(self):
        if (self.dt is None) == (self.rayleigh_fraction is None):
            raise ValueError("give exactly one of 'dt' (s or auto) and 'rayleigh_fraction'")
        if (self.steps is None) == (self.end_time is None):
            raise ValueError("give exactly one of 'steps' and 'end_time' (s)")
        return self


class Neighbour(Strict):
    """Neighbour-list settings. ``skin`` in metres; default 0.1 of the largest diameter."""

    skin: Optional[PositiveFloat] = None
    kernel: Literal["two_pass", "gather"] = Field(
        default="two_pass",
        description="two_pass: each pair once into a pair buffer, then a gather; "
                    "gather: each particle computes each of its pairs itself")


class SizeDistribution(Strict):
    """Radii drawn from a distribution (m; :mod:`demflow.scenes.distributions`): ``uniform``
    in [min, max]; ``normal`` and ``lognormal`` with the radius's ``mean`` and ``std``,
    truncated to [min, max]; ``discrete`` ``values`` with ``fractions`` by number or mass."""

    kind: Literal["uniform", "normal", "lognormal", "discrete"]
    min: Optional[PositiveFloat] = Field(default=None, description="m")
    max: Optional[PositiveFloat] = Field(default=None, description="m")
    mean: Optional[PositiveFloat] = Field(default=None, description="m")
    std: Optional[PositiveFloat] = Field(default=None, description="m")
    values: Optional[List[PositiveFloat]] = Field(default=None, description="m")
    fractions: Optional[List[Annotated[Real, Field(ge=0.0)]]] = None
    by: Literal["number", "mass"] = "number"

    @model_validator(mode="after")
    def _parameters(self):
        given = {k for k in ("min", "max", "mean", "std", "values", "fractions")
                 if getattr(self, k) is not None}
        need = {"uniform": {"min", "max"}, "normal": {"min", "max", "mean", "std"},
                "lognormal": {"min", "max", "mean", "std"},
                "discrete": {"values", "fractions"}}[self.kind]
        if given != need:
            raise ValueError(f"a {self.kind} distribution takes exactly "
                             f"{', '.join(sorted(need))}; got {', '.join(sorted(given)) or 'none'}")
        if self.kind == "discrete":
            if len(self.values) != len(self.fractions) or not self.values:
                raise ValueError("values and fractions must be lists of the same length")
            if not sum(self.fractions) > 0.0:
                raise ValueError("the fractions must not all be 0")
        elif not self.min < self.max:
            raise ValueError(f"min = {self.min} must be less than max = {self.max}")
        if self.kind in ("normal", "lognormal") and not self.min < self.mean < self.max:
            raise ValueError(f"mean = {self.mean} must lie between min and max")
        return self

    @property
    def largest(self) -> float:
        """The largest radius the distribution can give (m)."""
        return float(max(self.values)) if self.kind == "discrete" else float(self.max)


class Lattice(Strict):
    """Spheres at the centres of the cubic cells that fill ``region``.

    The reference gravity-packing generator: ``cells`` per axis, diameter = ``diameter_fraction``
    times the smallest cell edge, or radii drawn from ``radius`` (a size distribution whose
    largest radius fits the cell), speeds uniform in ``speed`` = [a, b] m/s in uniformly
    random directions, drawn from a PCG64 generator seeded with ``seed``.
    """

    region: Box
    cells: tuple[Annotated[Int, Field(ge=1)], Annotated[Int, Field(ge=1)], Annotated[Int, Field(ge=1)]]
    diameter_fraction: Annotated[Real, Field(gt=0.0, le=1.0)] = 0.9
    radius: Optional[SizeDistribution] = None
    speed: tuple[NonNegativeFloat, NonNegativeFloat] = (0.0, 0.0)
    seed: Annotated[Int, Field(ge=0)] = 0
    material: Text

    @model_validator(mode="after")
    def _fits(self):
        if self.radius is None:
            return self
        if "diameter_fraction" in self.model_fields_set:
            raise ValueError("give either diameter_fraction or radius (a distribution)")
        edge = min((h - l) / c for l, h, c in zip(self.region.lo, self.region.hi, self.cells))
        if self.radius.largest > 0.5 * edge:
            raise ValueError(f"radii up to {self.radius.largest:g} m do not fit cells of "
                             f"edge {edge:g} m (at most {0.5 * edge:g} m): fewer cells or "
                             f"smaller radii")
        return self

    @field_validator("speed")
    @classmethod
    def _interval(cls, s):
        if s[1] < s[0]:
            raise ValueError(f"speed = [{s[0]}, {s[1]}] must satisfy a <= b")
        return s


class ExplicitParticle(Strict):
    position: FiniteVec3
    velocity: FiniteVec3 = (0.0, 0.0, 0.0)
    angular_velocity: FiniteVec3 = (0.0, 0.0, 0.0)
    radius: PositiveFloat
    material: Text


class ParticleFile(Strict):
    """Particles from an HDF5 (datasets x, radius, optional v, omega) or CSV file."""

    path: Text
    material: Text
    group: Optional[Text] = Field(default=None, description="HDF5 group holding the datasets")


class RegionCylinder(_Axial):
    """A cylinder: the axis through ``point`` along ``axis``, ``radius`` (m), from
    length[0] to length[1] along the axis from ``point`` (m)."""

    point: FiniteVec3
    axis: FiniteVec3
    radius: PositiveFloat
    length: tuple[FiniteFloat, FiniteFloat]


class Region(Strict):
    """A region of space: exactly one of ``box`` and ``cylinder``."""

    box: Optional[Box] = None
    cylinder: Optional[RegionCylinder] = None

    @model_validator(mode="after")
    def _exactly_one(self):
        if (self.box is None) == (self.cylinder is None):
            raise ValueError("a region is exactly one of 'box' and 'cylinder'")
        return self

    def bounds(self) -> tuple[list[float], list[float]]:
        """(lo, hi) of the region's bounding box (m)."""
        if self.box is not None:
            return list(self.box.lo), list(self.box.hi)
        c = self.cylinder
        ends = [[p + t * a for p, a in zip(c.point, c.axis)] for t in c.length]
        # a disc of radius R about the unit axis a spans R sqrt(1 - a_d^2) along axis d
        reach = [c.radius * math.sqrt(max(1.0 - a * a, 0.0)) for a in c.axis]
        return ([min(e0, e1) - r for e0, e1, r in zip(*ends, reach)],
                [max(e0, e1) + r for e0, e1, r in zip(*ends, reach)])

    def misfit(self, radius: float) -> str | None:
        """Why a sphere of ``radius`` (m) cannot lie whole inside the region, or None."""
        if self.box is not None:
            for axis, (a, b) in enumerate(zip(self.box.lo, self.box.hi)):
                if b - a < 2.0 * radius:
                    return (f"the box is {b - a:g} m wide along {'xyz'[axis]}, less than the "
                            f"diameter {2.0 * radius:g} m")
            return None
        c = self.cylinder
        if c.radius < radius:
            return f"the cylinder's radius {c.radius:g} m is less than {radius:g} m"
        if c.length[1] - c.length[0] < 2.0 * radius:
            return (f"the cylinder is {c.length[1] - c.length[0]:g} m long, less than the "
                    f"diameter {2.0 * radius:g} m")
        return None


class Insertion(Strict):
    """Particles added while the run goes (:mod:`demflow.scenes.insertion`): every
    ``interval`` seconds from ``start``, an insertion places its share of ``rate``
    (particles/s) or ``mass_rate`` (kg/s) in ``region`` (inside the domain, large enough
    for the largest sphere), each sphere whole inside it and overlapping no particle (nor
    its periodic images) and no wall, with ``velocity`` (m/s) and radii of ``radius`` (m,
    or a distribution); it stops at ``count`` particles, ``mass`` (kg) or time ``until``
    (s), whichever comes first (none given: at the end of the run). Candidates come from a
    stream seeded with (``seed``, insertion number), the same on every rank; at most
    ``attempts`` candidates per sphere wanted are tried, and an insertion that finds too
    little room places what fits, says so in the log, and the next one tries again."""

    region: Region
    rate: Optional[PositiveFloat] = Field(default=None, description="particles/s")
    mass_rate: Optional[PositiveFloat] = Field(default=None, description="kg/s")
    count: Optional[Annotated[Int, Field(ge=1)]] = None
    mass: Optional[PositiveFloat] = Field(default=None, description="kg")
    until: Optional[PositiveFloat] = Field(default=None, description="s")
    start: NonNegativeFloat = Field(default=0.0, description="s")
    interval: PositiveFloat = Field(default=0.01, description="s between insertions")
    velocity: FiniteVec3 = (0.0, 0.0, 0.0)
    radius: Annotated[Union[Annotated[PositiveFloat, Tag("(number)")],
                            Annotated[SizeDistribution, Tag("(distribution)")]],
                      _number_or("(distribution)")]
    material: Text
    seed: Annotated[Int, Field(ge=0)] = 0
    attempts: Annotated[Int, Field(ge=1)] = 20

    @model_validator(mode="after")
    def _one_rate(self):
        if (self.rate is None) == (self.mass_rate is None):
            raise ValueError("give exactly one of 'rate' (particles/s) and 'mass_rate' (kg/s)")
        if self.until is not None and not self.until > self.start:
            raise ValueError(f"until = {self.until} s must be after start = {self.start} s")
        # each sphere is placed whole inside the region: one that can never fit would leave
        # every insertion empty
        why = self.region.misfit(self.largest)
        if why is not None:
            raise ValueError(f"the region cannot hold a sphere of the largest radius "
                             f"{self.largest:g} m: {why}")
        return self

    @property
    def largest(self) -> float:
        return float(self.radius) if isinstance(self.radius, float) else self.radius.largest

    @property
    def smallest(self) -> float:
        r = self.radius
        if isinstance(r, float):
            return float(r)
        return float(min(r.values)) if r.kind == "discrete" else float(r.min)


class ParticleSource(Strict):
    """One source of particles: exactly one of ``lattice``, ``list``, ``file`` or ``insert``
    (particles added during the run). With
    ``fixed`` its particles never move (a rough base, a wall made of spheres; LAMMPS' ``fix
    freeze``): they exert contacts as spheres of infinite mass and inertia (the partner's
    mass is the contact's effective mass, as at a wall), take no force updates, and two
    fixed particles have no contact."""

    lattice: Optional[Lattice] = None
    list: Optional[List[ExplicitParticle]] = None
    file: Optional[ParticleFile] = None
    insert: Optional[Insertion] = None
    fixed: Bool = False

    @model_validator(mode="after")
    def _exactly_one(self):
        given = [k for k in ("lattice", "list", "file", "insert") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("each particle source needs exactly one of 'lattice', 'list', "
                             f"'file', 'insert' (got {given or 'none'})")
        if self.fixed and self.insert is not None and any(self.insert.velocity):
            raise ValueError("fixed particles never move: an insertion of fixed particles "
                             "takes no velocity")
        return self


Face = Literal["x-lo", "x-hi", "y-lo", "y-hi", "z-lo", "z-hi"]


class Outlets(Strict):
    """Where particles leave a run (:mod:`demflow.stages.flows`): past an open face of the
    domain (``faces``; ``walls.box`` puts no plane there), or inside one of ``regions``.
    They are removed at the next list rebuild (within skin/2 of travel), counted, and their
    mass summed in the snapshots' totals, ``timings.h5`` and the thermo log."""

    faces: List[Face] = Field(default_factory=list)
    regions: List[Region] = Field(default_factory=list)

    @field_validator("faces")
    @classmethod
    def _distinct(cls, faces):
        if len(set(faces)) != len(faces):
            raise ValueError(f"faces = {list(faces)} names a face twice")
        return faces

    @property
    def any(self) -> bool:
        return bool(self.faces or self.regions)


class Snapshots(Strict):
    """HDF5 snapshots every ``every`` steps (plus the first and the last step); optional
    per-particle ``fields`` (force in N, torque in N m, contacts: partners and walls
    touching), the contact ``network`` (pairs, normal and tangential forces) and VTK files
    (``vtk/step_N.vtp`` and the series ``snapshots.pvd``; needs ``pip install vtk``)."""

    every: Annotated[Int, Field(ge=1)]
    fields: List[Literal["force", "torque", "contacts"]] = Field(default_factory=list)
    network: Bool = False
    vtk: Bool = False


class Checkpoints(Strict):
    """Checkpoints every ``every`` steps (0: only at the end and on SIGINT/SIGTERM); the last
    ``keep`` are kept."""

    every: Annotated[Int, Field(ge=0)] = 0
    keep: Annotated[Int, Field(ge=1)] = 2


class Rerun(Strict):
    """A rerun recording (``run.rrd``) every ``every`` steps: particles (decimated to
    ``points`` in all, coloured by owning rank or by speed), the RCB boxes at each
    repartition, the walls, and per-rank timings, load, weights and counts; the same series
    go to ``timings.h5`` for ``demflow plot``."""

    every: Annotated[Int, Field(ge=1)] = 100
    points: Annotated[Int, Field(ge=0)] = 200_000
    colour: Literal["rank", "speed"] = "rank"
    ranks: Literal["gather", "merge"] = Field(
        default="gather", description="gather: rank 0 logs every rank's points; merge: each "
                                      "rank writes its own file, merged into run.rrd at the end")
    recording: Bool = Field(
        default=True, description="false: only timings.h5 (no rerun-sdk needed), for "
                                  "machines without it; demflow plot reads it")


class Output(Strict):
    dir: Optional[Text] = Field(default=None, description="default: out/<scene name>")
    thermo: Optional[Annotated[Int, Field(ge=1)]] = Field(
        default=None, description="steps between thermo lines (console and log.txt); "
                                  "default: a tenth of the run")
    snapshots: Optional[Snapshots] = None
    checkpoints: Optional[Checkpoints] = None
    rerun: Optional[Rerun] = None


class Guards(Strict):
    """Run guards (cheap checks that stop a run gone wrong with exit status 3)."""

    every: Annotated[Int, Field(ge=1)] = Field(default=10, description="steps between checks")
    max_overlap: Annotated[Real, Field(gt=0.0, le=1.0)] = Field(
        default=0.2, description="largest overlap allowed, as a fraction of the smaller radius")


class Repartition(Strict):
    """When and how MPI ranks repartition (DESIGN section 6)."""

    weighted: Bool = Field(default=True, description="weights follow measured rank loads")
    period: Annotated[Int, Field(ge=0)] = Field(
        default=1000, description="steps between repartitions; 0: never by period")
    imbalance_threshold: Annotated[Real, Field(gt=0.0, lt=1.0)] = Field(
        default=0.1, description="repartition when lambda = (L_max - L_avg)/L_max exceeds this")
    hysteresis: Annotated[Real, Field(ge=0.0, lt=1.0)] = Field(
        default=0.05, description="after an imbalance repartition, lambda must fall below "
                                  "threshold - hysteresis before it can trigger again")
    check_every: Annotated[Int, Field(ge=1)] = Field(default=100, description="steps between "
                                                     "imbalance checks")
    first_check: Annotated[Int, Field(ge=0)] = Field(
        default=5, description="steps after the start of a run to the first imbalance check, "
                               "when sooner than check_every; from there lambda is checked "
                               "every step until the first repartition, a balanced check or "
                               "check_every: the initial partition knows nothing of the "
                               "ranks' speeds; 0: none before check_every")
    on_rebuild: Bool = Field(default=False, description="repartition whenever the skin is "
                                                        "used up")
    alpha: Annotated[Real, Field(gt=0.0, le=1.0)] = Field(default=1.0,
                                                           description="damping exponent")
    cost_model: Literal["proportional", "affine"] = Field(
        default="proportional",
        description="proportional: a rank's time per step taken as proportional to its "
                    "particles (weights by particles over kernel time); affine: t = a + b n "
                    "fitted per rank over its last windows between repartitions, a being the "
                    "fixed cost of a step's kernel calls, and shares chosen so that every "
                    "rank's a + b n is equal (falls back to proportional until the windows "
                    "differ enough in n to fit)")
    fastest_alone: Literal["warn", "take", "try", "off"] = Field(
        default="warn",
        description="when the measured speeds say that one rank alone would run the whole "
                    "scene faster than the mix runs it (waits and exchanges included), "
                    "judged from the first check on (first_check steps after a "
                    "repartition): warn says so in the run's output and balance.json; take "
                    "(weighted only) also gives that rank every particle, the others none, at "
                    "once, where the estimated saving over the steps left repays the last "
                    "repartition's cost; try (weighted only) gives it every particle for one "
                    "check interval already where its estimate is below try_factor times the "
                    "mix's step, measures its step alone, and keeps it alone only where that "
                    "beats the mix's, else restores the mix (a GPU rank's speed grows with its "
                    "share, which the estimate from a small share misses); off: none of these")
    alone_steps: Bool = Field(
        default=True,
        description="once fastest_alone has given one rank every particle, that rank runs the "
                    "steps between two that need every rank (a balance check, an output, the "
                    "last) alone, and the empty ranks sleep instead of waiting in each step's "
                    "reductions; the same results; false: every rank runs every step")
    try_factor: Annotated[Real, Field(ge=1.0)] = Field(
        default=8.0,
        description="fastest_alone: try tries the fastest rank alone where its estimated step "
                    "for every particle is below this many times the mix's measured step (a "
                    "GPU rank's estimate from a seventh of a hopper's particles was 3.3-6 times "
                    "its step alone on an H200, 8.5 times on an H100, "
                    "benchmarks/balance_flows.md)")
    cost_aware: Bool = Field(
        default=True, description="a repartition for lambda only where the time lost to "
                                  "imbalance since the last one, L_max - L_avg (s), scaled "
                                  "to the steps the new partition would serve (to the end "
                                  "or the next period repartition), exceeds what the last "
                                  "repartition cost; unless lambda is above the threshold "
                                  "over a full check interval (else it may be noise), "
                                  "L_max - L_avg itself too (Nicol and Saltz 1988)")


    @property
    def may_take(self) -> bool:
        """Whether the balancer may give one rank every particle (fastest_alone: take or
        try, weighted)."""
        return self.weighted and self.fastest_alone in ("take", "try")


class Parallel(Strict):
    """MPI settings; ignored on one rank."""

    repartition: Repartition = Field(default_factory=Repartition)
    threads: Optional[List[Annotated[Int, Field(ge=1)]]] = Field(
        default=None, description="numba threads of each rank (rank order)")
    pin: Bool = Field(
        default=False, description="pin the ranks of each node to disjoint blocks of its "
                                   "cores, as many as each rank's threads, in rank order "
                                   "(a GPU rank's host thread then never waits for a core); "
                                   "not where the ranks ask for more threads than the node "
                                   "has cores (the run says so)")
    devices: Optional[List[Literal["cpu", "cuda", "auto"]]] = Field(
        default=None, description="the device of each rank (rank order); auto: local rank i "
                                  "takes GPU i when there is one, else the CPU")
    slow: dict[Int, Annotated[Real, Field(ge=1.0)]] = Field(
        default_factory=dict, description="test aid: rank -> factor by which it is slowed")
    slow_wait: Literal["sleep", "spin"] = Field(
        default="sleep", description="how a slowed rank spends its extra time: sleep frees "
                                     "its core (a slower machine of its own); spin keeps it "
                                     "busy (a slower machine among ranks that share cores, "
                                     "as when ranks outnumber cores)")
    load_clock: Literal["wall", "cpu", "work"] = Field(
        default="wall", description="wall: kernel wall time; cpu: kernel process CPU time "
                                    "(for more ranks than cores, where wall time includes "
                                    "waiting for a core); work: owned rows plus list entries "
                                    "per step, times the slow factor (a test aid: the "
                                    "balancer without timing noise)")
    weights: Optional[List[Annotated[Real, Field(ge=0.0)]]] = Field(
        default=None, description="the first partition's rank weights, one per rank (rank "
                                  "order; default: equal), in proportion to which the ranks "
                                  "share the particles at the start; 0 leaves a rank empty, "
                                  "which needs fastest_alone: take or try (the weighted rule "
                                  "never grows a weight of 0): a single positive weight "
                                  "starts that rank with every particle, as after a take "
                                  "(for a scene that an earlier run found faster on it "
                                  "alone)")

    @model_validator(mode="after")
    def _weights_usable(self):
        w = self.weights
        if w is None:
            return self
        if not sum(w) > 0:
            raise ValueError("weights: at least one rank's weight must be positive")
        if min(w) == 0 and not self.repartition.may_take:
            raise ValueError("weights: a weight of 0 leaves its rank empty for good under "
                             "the weighted rule; give every rank a positive weight, or set "
                             "repartition.fastest_alone: take (or try)")
        return self


class Checks(Strict):
    """Tolerances of the load-time checks, as fractions of the smaller radius."""

    max_initial_overlap: Annotated[Real, Field(ge=0.0, lt=1.0)] = 1e-3


class Scene(Strict):
    """A whole scene. Units: SI throughout."""

    name: SceneName = "scene"
    domain: Domain
    materials: dict[str, Material]
    contact: Contact = Field(default_factory=Contact)
    walls: Walls = Field(default_factory=Walls)
    gravity: FiniteVec3 = (0.0, 0.0, -9.81)
    time: Time
    neighbour: Neighbour = Field(default_factory=Neighbour)
    precision: Literal["float64", "float32"] = "float64"
    particles: list[ParticleSource]
    outlets: Outlets = Field(default_factory=Outlets)
    output: Output = Field(default_factory=Output)
    checks: Checks = Field(default_factory=Checks)
    guards: Guards = Field(default_factory=Guards)
    parallel: Parallel = Field(default_factory=Parallel)

    def box_face_names(self) -> list[str]:
        """The faces of ``walls.box`` (``x-lo`` ..): not on a periodic axis, not open."""
        if not self.walls.box:
            return []
        return [f"{a}-{side}" for a in "xyz" if a not in self.domain.periodic
                for side in ("lo", "hi") if f"{a}-{side}" not in self.outlets.faces]

    @property
    def box_faces(self) -> int:
        """The planes of ``walls.box``: the faces neither periodic nor open."""
        return len(self.box_face_names())

    @property
    def n_analytic_walls(self) -> int:
        """The box's planes, the listed planes and the cylinders."""
        return self.box_faces + len(self.walls.planes) + len(self.walls.cylinders)

    @model_validator(mode="after")
    def _references(self):
        if not self.materials:
            raise ValueError("at least one material is needed")
        if not self.particles:
            raise ValueError("at least one particle source is needed")
        periodic_open = [f for f in self.outlets.faces if f[0] in self.domain.periodic]
        if periodic_open:
            raise ValueError(f"outlets.faces {periodic_open}: a face of a periodic axis "
                             f"cannot be open")
        return self
