"""Periodic boundaries (demflow.geometry.periodic): a gas in a fully periodic box conserves
momentum and energy, a periodic scene shifted by part of its period runs the same, and a
contact across a periodic face keeps its history when a partner wraps.

References. Momentum: with no wall and no gravity the only forces are pair forces, which
demflow computes once per pair in one orientation and negates (DESIGN 2.1), images included
(their shifts are exact: demflow.geometry.periodic), so the total momentum changes only by
the rounding of the per-particle velocity updates: ~1e-16 of the momenta's sum per step,
bounded by 1e-12 after 10,000 steps. Energy: velocity Verlet keeps an elastic gas's energy
within (pi dt / t_c)^2 (tests/physics/test_energy.py), with or without walls. Shift: along a
periodic axis the physics sees only differences of positions, and those are exact, so a
scene shifted by a multiple of the quantum gives the same bits in shifted coordinates.
"""

import math

import numpy as np
import pytest

from demflow import physics
from demflow.diagnostics import totals
from demflow.errors import ConfigError
from demflow.kernels import laws
from helpers import make_sim, particle, scene_dict, steps

E, NU, RHO = 1.0e7, 0.3, 2500.0
L = 0.1                     # m, the period
CELLS = 5
RADIUS = 0.45 * L / CELLS   # m: neighbours 0.1 radius apart on the lattice, images too


def gas(friction=0.0, shift=(0.0, 0.0, 0.0), n_steps=1, v_max=1.0):
    mass = RHO * 4 / 3 * math.pi * RADIUS ** 3
    t_c = physics.hertz_contact_time(laws.effective_modulus(E, NU, E, NU), RADIUS / 2,
                                     mass / 2, 2 * v_max)
    dt = t_c / 50
    d = scene_dict(domain={"lo": [0, 0, 0], "hi": [L] * 3, "periodic": ["x", "y", "z"]},
                   contact={"restitution": 1.0, "friction": friction},
                   time={"dt": dt, "steps": n_steps},
                   particles=[{"lattice": {"region": {"lo": [0, 0, 0], "hi": [L] * 3},
                                           "cells": [CELLS] * 3, "diameter_fraction": 0.9,
                                           "speed": [0.5 * v_max, v_max], "seed": 3,
                                           "material": "m"}}])
    sim = make_sim(d)
    if any(shift):
        p = sim.state.particles
        p.x[:p.n_owned] += np.asarray(shift)
        sim.ctx.periodic.wrap(p.x, p.n_owned)
        p.x_ref[:] = p.x
    return sim, dt, t_c


def test_periodic_gas_conserves_momentum_and_energy(report):
    """10,000 steps of an elastic frictionless gas of 125 spheres in a box periodic along
    x, y and z (no wall): each sphere meets many others, across the faces too."""
    sim, dt, t_c = gas()
    n = sim.state.particles.n_owned

    def record(s):
        p = s.state.particles
        t = totals(s.state, s.ctx)
        m = (p.mass[:n, None] * p.v[:n]).sum(axis=0)
        return [*m, t["ke_trans"] + t["pe_elastic"], t["contacts"], int(p.n_ghost)]
    p = sim.state.particles
    scale = float(np.abs(p.mass[:n, None] * p.v[:n]).sum())
    rec = np.array(steps(sim, 10_000, record))
    drift = float(np.abs(rec[:, :3] - rec[0, :3]).max()) / scale
    energy = float(np.abs(rec[:, 3] - rec[0, 3]).max() / rec[0, 3])
    report("periodic gas: momentum drift / sum |m v| (10k steps)", drift, 0.0, 1e-12)
    report("periodic gas: max |dE|/E0 (10k steps, dt = t_c/50)", energy,
           (math.pi * dt / t_c) ** 2, 1.0)
    assert rec[:, 4].sum() * dt / t_c > 100, "the gas must collide"
    # the lattice's spheres start a cutoff apart, across the faces as inside: images come
    # with the first moves and stay
    assert (rec[:, 5] > 0).mean() > 0.9, "images must exist for most of the run"
    assert drift < 1e-12
    assert energy < (math.pi * dt / t_c) ** 2


def test_shifted_scene_runs_the_same_bits():
    """The gas with friction (tangential history across the faces), shifted by about 0.37
    and 0.61 of the period along x and y (rounded to the quantum) and wrapped: after 1,500
    steps the positions, shifted back and wrapped, and the velocities and spins are the
    unshifted run's, bit for bit; particles crossed the faces meanwhile."""
    ref, _, _ = gas(friction=0.5)
    q = ref.ctx.periodic.q
    shift = np.round(np.array([0.37 * L, 0.61 * L, 0.0]) / np.where(q > 0, q, 1.0)) * q
    moved, _, _ = gas(friction=0.5, shift=shift)
    assert moved.state.particles.x[:125].tobytes() != ref.state.particles.x[:125].tobytes()
    start = ref.owned_sorted()["x"]
    steps(ref, 1500)
    steps(moved, 1500)
    a, b = ref.owned_sorted(), moved.owned_sorted()
    back = moved.ctx.periodic.wrapped(b["x"] - shift)
    assert np.array_equal(a["x"], back)
    for k in ("v", "omega", "force", "torque"):
        assert a[k].tobytes() == b[k].tobytes(), k
    travelled = np.abs(a["x"] - start).max(axis=1)
    assert (travelled > 0.5 * L).any(), "some particle must have crossed a face"


def pair_across(x0, n_steps):
    """Two spheres pressed together (they approach at 0.2 m/s along z) and sheared (0.5 m/s
    apart along x) with friction, the pair travelling at 2 m/s along x from ``x0``: their
    contact lasts the run, sliding and sticking, while the pair moves 2 mm."""
    r = 0.004
    d = scene_dict(domain={"lo": [0, 0, 0], "hi": [0.05, 0.05, 0.05], "periodic": ["x"]},
                   contact={"restitution": 0.5, "friction": 0.3},
                   time={"dt": 1e-6, "steps": n_steps},
                   neighbour={"skin": 0.0002},
                   particles=[{"list": [
                       particle((x0, 0.025, 0.025 - r), r, velocity=(1.75, 0, 0.1)),
                       particle((x0, 0.025, 0.025 + r), r, velocity=(2.25, 0, -0.1)),
                   ]}])
    sim = make_sim(d)
    start = sim.owned_sorted()["x"]          # on the quantum
    rec = steps(sim, n_steps, lambda s: (s.owned_sorted()["x"][:, 0].copy(),
                                         s.state.neighbours.spring.copy()))
    return sim, rec, start


def test_contact_across_a_face_keeps_its_history():
    """The sheared pair crosses the face x = 0.05 m (both spheres wrap to x near 0) in the
    middle of its contact: its trajectory, forces and spin equal those of the same pair in
    the middle of the domain, bit for bit, in shifted coordinates. Were the tangential
    spring lost at the wrap or at the image, the spins would differ."""
    n = 1000
    across, rec, start_a = pair_across(0.049, n)
    inside, _, start_b = pair_across(0.024, n)
    shift = start_a - start_b             # a multiple of the quantum: exact
    assert (shift[:, 1:] == 0).all() and shift[0, 0] == shift[1, 0]
    xs = np.array([r[0] for r in rec])
    assert (xs[0] > 0.048).all() and (xs[-1] < 0.002).all(), "both spheres must cross"
    springs = [np.abs(r[1]).max() if r[1].size else 0.0 for r in rec]
    assert min(springs[5:]) > 0.0, "the contact's spring must persist throughout"
    a, b = across.owned_sorted(), inside.owned_sorted()
    q = across.ctx.periodic.q
    assert np.array_equal(a["x"], across.ctx.periodic.wrapped(b["x"] + shift))
    for k in ("v", "omega", "force", "torque"):
        assert a[k].tobytes() == b[k].tobytes(), k
    assert np.abs(a["omega"]).max() > 1.0, "the friction must spin the spheres"
    assert (q[1:] == 0).all() and q[0] > 0


@pytest.mark.parametrize("length, message", [
    (0.015, "a periodic length must exceed twice the contact reach"),
])
def test_a_period_shorter_than_twice_the_reach_is_refused(length, message):
    d = scene_dict(domain={"lo": [0, 0, 0], "hi": [length, 0.05, 0.05], "periodic": ["x"]},
                   particles=[{"list": [particle((0.007, 0.025, 0.025), 0.004)]}])
    with pytest.raises(ConfigError, match=message):
        make_sim(d)
