"""Fixed particles (a source with ``fixed: true``): they never move, take no force updates,
meet neither walls nor each other, and are contact partners of infinite mass.

References. A sphere of mass m meeting a fixed sphere head-on under the linear
spring-dashpot law (damping from the restitution e, attraction allowed) is a damped
oscillator of effective mass m* = m (a fixed partner has infinite mass, as a wall; LAMMPS'
pair gran styles with ``fix freeze`` use the same m*): the contact lasts
t_c = pi / (w0 sqrt(1 - zeta^2)), w0 = sqrt(kn / m), zeta = -ln e / sqrt(ln^2 e + pi^2),
and the sphere leaves at e v0 (closed form). Velocity Verlet resolves the contact in 200
steps here: the contact time is measured to one step (0.5 %, tolerance 1 %); the rebound
speed carries the first-order error of damping with the half-step velocity, about
zeta w0 dt = 2.5e-3 relative here (tolerance 0.5 %, as tests/physics/test_impact.py). Two free spheres would have m* = m/2 and a contact
sqrt(2) shorter: the test tells them apart.
"""

import math

import numpy as np
import pytest

from demflow.diagnostics import totals
from demflow.errors import ConfigError
from helpers import make_sim, particle, scene_dict, steps

KN = 1.0e4          # N/m
E_REST = 0.6
R = 0.005           # m
RHO = 2500.0


def head_on(v0=0.5):
    m = RHO * 4 / 3 * math.pi * R ** 3
    zeta = -math.log(E_REST) / math.sqrt(math.log(E_REST) ** 2 + math.pi ** 2)
    t_c = math.pi / (math.sqrt(KN / m) * math.sqrt(1 - zeta ** 2))
    dt = t_c / 200
    d = scene_dict(
        contact={"law": "linear", "stiffness": {"normal": KN}, "restitution": E_REST,
                 "friction": 0.0, "clip_attraction": False},
        time={"dt": dt, "steps": 1},
        particles=[{"list": [particle((0.0, 0.0, 0.0), R, velocity=(v0, 0.0, 0.0))]},
                   {"list": [particle((2 * R + 1e-6, 0.0, 0.0), R)], "fixed": True}])
    return make_sim(d), dt, t_c


def test_a_sphere_rebounds_from_a_fixed_sphere_as_from_infinite_mass(report):
    v0 = 0.5
    sim, dt, t_c = head_on(v0)
    rec = np.array(steps(sim, int(1.5 * t_c / dt) + 20, lambda s: (
        s.state.particles.x[:2, 0].copy(), s.state.particles.v[:2, 0].copy())),
        dtype=object)
    x = np.array([r[0] for r in rec])
    v = np.array([r[1] for r in rec])
    gid = sim.state.particles.gid[:2]
    free, fixed = int(np.argmin(gid)), int(np.argmax(gid))
    gap = x[:, fixed] - x[:, free] - 2 * R
    touching = gap < 0
    duration = touching.sum() * dt
    rebound = -v[-1, free]
    report("free sphere on a fixed one: contact time (m* = m)", duration, t_c, 0.01)
    report("free sphere on a fixed one: rebound speed / e v0", rebound, E_REST * v0, 5e-3)
    assert touching.any() and not touching[-1]
    assert abs(duration - t_c) < 0.01 * t_c
    assert abs(rebound - E_REST * v0) < 5e-3 * E_REST * v0
    assert (x[:, fixed] == x[0, fixed]).all() and (v[:, fixed] == 0.0).all()


def base_scene(**over):
    """96 fixed spheres on the floor (a rough base, touching their neighbours) under 384
    free ones dropped on it, in a closed box under gravity."""
    d = scene_dict(
        domain={"lo": [0, 0, 0], "hi": [0.03, 0.02, 0.03]},
        materials={"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
        contact={"restitution": 0.4, "friction": 0.5, "rolling_friction": 0.05},
        walls={"box": True}, gravity=[0.0, 0.0, -9.81],
        time={"dt": 2e-5, "steps": 1}, neighbour={"skin": 0.0004},
        particles=[{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.03, 0.02, 0.0025]},
                                "cells": [12, 8, 1], "diameter_fraction": 1.0,
                                "material": "m"}, "fixed": True},
                   {"lattice": {"region": {"lo": [0, 0, 0.003], "hi": [0.03, 0.02, 0.013]},
                                "cells": [12, 8, 4], "diameter_fraction": 0.9,
                                "speed": [0.1, 0.3], "seed": 2, "material": "m"}}])
    d.update(over)
    return d


def test_a_fixed_base_never_moves_and_carries_the_bed():
    """After 1,500 steps (30 ms) the base is where it started, to the bit, at rest; no pair
    of two base spheres is listed (they touch: the list would hold them); the free spheres
    rest on it, none below its top; the potential energy counts the free spheres only."""
    sim = make_sim(base_scene())
    start = sim.owned_sorted()
    steps(sim, 1500)
    end = sim.owned_sorted()
    base = start["gid"] < 96
    assert np.array_equal(start["x"][base], end["x"][base])
    assert (end["v"][base] == 0).all() and (end["omega"][base] == 0).all()
    p, nl = sim.state.particles, sim.state.neighbours
    fixed_row = p.mass[:p.n_owned] < 0
    rows = np.repeat(np.arange(nl.n_rows), np.diff(nl.offsets))
    assert not (fixed_row[rows] & fixed_row[nl.nbr]).any()
    assert (fixed_row[rows] & ~fixed_row[nl.nbr]).any(), "base-bed contacts must be listed"
    assert end["x"][~base, 2].min() > 0.0025, "no free sphere may fall through the base"
    t = totals(sim.state, sim.ctx)
    free_mass = p.mass[:p.n_owned][~fixed_row]
    z = p.x[:p.n_owned][~fixed_row, 2]
    assert t["pe_grav"] == pytest.approx(float((free_mass * 9.81 * z).sum()), rel=1e-12)


def test_a_moving_fixed_particle_is_refused():
    d = base_scene()
    d["particles"][0]["lattice"]["speed"] = [0.1, 0.2]
    with pytest.raises(ConfigError, match="fixed particles never move"):
        make_sim(d)
