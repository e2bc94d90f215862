"""Energy conservation and the order of the integrator.

Given an elastic frictionless gas (e = 1, mu = 0) in a closed box of rigid walls,
when it runs through many collisions,
then the total energy (kinetic + Hertz elastic) stays within a bound derived from dt:
velocity Verlet applied to an oscillator of frequency w keeps the energy within a relative
band of order (w dt)^2 and has no secular drift (Hairer, Lubich and Wanner, Geometric
Numerical Integration, 2006, ch. IX). The stiffest contact of the run oscillates at
w = pi / t_c with t_c the Hertz contact time at the largest relative speed, so the test
asserts max |E - E0| / E0 < (pi dt / t_c)^2 at dt = t_c / 50 and at t_c / 25, and that the
error grows as dt^2 between the two (a ratio in (3, 5)). Only the few particles in contact at
a time carry the error, so the measured band lies well inside the bound.

Second order: a sphere that stays in contact with the floor under gravity (a smooth
problem: the Hertz force is smooth while delta > 0) is integrated with dt, dt/2 and dt/4
against a dt/64 reference; the observed order log2(err(dt)/err(dt/2)) must lie in [1.8, 2.2].
"""

import math

import numpy as np

from demflow import physics
from demflow.diagnostics import totals
from demflow.kernels import laws
from helpers import make_sim, particle, scene_dict, steps

E, NU, RHO = 1.0e7, 0.3, 2500.0


def gas(dt_fraction):
    cells, edge = 5, 0.02
    radius = 0.25 * edge
    v_max = 0.5
    mass = RHO * 4 / 3 * math.pi * radius ** 3
    e_star = laws.effective_modulus(E, NU, E, NU)
    t_c = physics.hertz_contact_time(e_star, radius / 2, mass / 2, 2 * v_max)
    dt = t_c * dt_fraction
    d = scene_dict(
        domain={"lo": [0, 0, 0], "hi": [cells * edge] * 3},
        walls={"box": True},
        time={"dt": dt, "steps": 1},
        particles=[{"lattice": {"region": {"lo": [0, 0, 0], "hi": [cells * edge] * 3},
                                "cells": [cells] * 3, "diameter_fraction": 0.5,
                                "speed": [0.25, v_max], "seed": 3, "material": "m"}}])
    return make_sim(d), dt, t_c


def energy_error(dt_fraction, duration):
    sim, dt, t_c = gas(dt_fraction)

    def energy(s):
        t = totals(s.state, s.ctx)
        return t["ke_trans"] + t["pe_elastic"], t["contacts"] + t["wall_contacts"]
    n = int(duration / dt)
    rec = np.array(steps(sim, n, energy))
    e0 = rec[0, 0]
    return np.abs(rec[:, 0] - e0).max() / e0, rec[:, 1].sum() * dt / t_c, dt, t_c


def test_elastic_gas_energy_bound(report):
    duration = 0.25   # s: each particle meets ~10 others or walls
    err_fine, contacts_fine, dt, t_c = energy_error(1 / 50, duration)
    err_coarse, _, dt2, _ = energy_error(1 / 25, duration)
    report("elastic gas max |dE|/E0, dt = t_c/50", err_fine, (math.pi * dt / t_c) ** 2, 1.0)
    report("elastic gas max |dE|/E0, dt = t_c/25", err_coarse, (math.pi * dt2 / t_c) ** 2, 1.0)
    report("elastic gas error ratio (2 dt)/(dt)", err_coarse / err_fine, 4.0, 0.25)
    assert contacts_fine > 50, "the gas must collide (contact-time sum in units of t_c)"
    assert err_fine < (math.pi * dt / t_c) ** 2
    assert err_coarse < (math.pi * dt2 / t_c) ** 2
    # second order: doubling dt multiplies the energy error by 4 (order 1.6 .. 2.3 accepted)
    assert 3.0 < err_coarse / err_fine < 5.0


def floor_oscillation(dt, duration):
    R = 0.005
    mass = RHO * 4 / 3 * math.pi * R ** 3
    e_star = laws.effective_modulus(E, NU, math.inf, 0.0)
    delta0 = (3 * mass * 9.81 / (4 * e_star * math.sqrt(R))) ** (2 / 3)
    d = scene_dict(
        domain={"lo": [-1, -1, -1], "hi": [1, 1, 1]},
        walls={"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}]},
        gravity=[0, 0, -9.81], time={"dt": dt, "steps": 1},
        checks={"max_initial_overlap": 0.01},
        particles=[{"list": [particle((0, 0, R - 1.3 * delta0), R)]}])
    sim = make_sim(d)
    out = np.array(steps(sim, int(round(duration / dt)),
                         lambda s: R - s.state.particles.x[0, 2]))
    assert out.min() > 0, "the sphere must stay in contact (smooth problem)"
    return sim.state.particles.x[0, 2], sim.state.particles.v[0, 2]


def test_velocity_verlet_is_second_order(report):
    dt = 2.0e-5
    duration = 256 * dt
    ref = np.array(floor_oscillation(dt / 64, duration))
    errs = [np.abs(np.array(floor_oscillation(dt / k, duration)) - ref)[0] for k in (1, 2, 4)]
    order1 = math.log2(errs[0] / errs[1])
    order2 = math.log2(errs[1] / errs[2])
    report("velocity Verlet order, dt -> dt/2", order1, 2.0, 0.1)
    report("velocity Verlet order, dt/2 -> dt/4", order2, 2.0, 0.1)
    assert 1.8 <= order1 <= 2.2
    assert 1.8 <= order2 <= 2.2
