"""Moving walls against rigid-body mechanics: a conveyor (a plane or a mesh translating in
its own plane) and a rotating drum (an analytic cylinder).

Material as in tests/physics/test_friction.py (E = 1e7 Pa, nu = 0.3, rho = 2500 kg/m^3,
R = 5 mm, dt = T_R/100); the tolerance is the issue's 1 %: the time step makes the
discretisation error well below 0.1 %, and the rest is the contact's compliance.
"""

import math

import numpy as np
import pytest

from demflow import physics
from demflow.diagnostics import wall_loads
from demflow.kernels import laws
from helpers import make_sim, particle, scene_dict, steps
from meshes import square, write_stl

E, NU, RHO, R, G = 1.0e7, 0.3, 2500.0, 0.005, 9.81
MASS = RHO * 4.0 / 3.0 * math.pi * R ** 3
DT = 0.01 * physics.rayleigh_time(R, RHO, E, NU)
E_WALL = laws.effective_modulus(E, NU, math.inf, 0.0)


def hertz_overlap(load):
    """The overlap (m) at which a Hertz wall contact carries the normal load (N)."""
    return (3.0 * load / (4.0 * E_WALL * math.sqrt(R))) ** (2.0 / 3.0)


DELTA0 = hertz_overlap(MASS * G)   # static overlap


def sim_of(walls, centre, mu, rolling=0.0, velocity=(0, 0, 0), spin=(0, 0, 0), dt=DT):
    return make_sim(scene_dict(
        domain={"lo": [-1, -1, -1], "hi": [1, 1, 1]},
        contact={"restitution": 0.5, "friction": mu, "rolling_friction": rolling},
        walls=walls, gravity=[0.0, 0.0, -G], time={"dt": dt, "steps": 1},
        checks={"max_initial_overlap": 0.01},
        particles=[{"list": [particle(centre, R, velocity, spin)]}]))


@pytest.mark.parametrize("kind", ["plane", "mesh"])
def test_conveyor(tmp_path, kind, report):
    """A sphere at rest on a belt moving at U: friction mu m g accelerates it and spins it
    backwards until its contact point moves with the belt, at t = 2U/(7 mu g), after which
    it rolls at 2U/7 (v = mu g t, R omega = 5/2 mu g t, v + R omega = U)."""
    u, mu = 0.1, 0.3
    motion = {"velocity": [u, 0.0, 0.0]}
    if kind == "plane":
        walls = {"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1], "motion": motion}]}
    else:
        walls = {"meshes": [{"file": write_stl(tmp_path / "belt.stl", square(0.5)),
                             "motion": motion}]}
    sim = sim_of(walls, (0.0, 0.0, R - DELTA0), mu)
    t_roll = 2.0 * u / (7.0 * mu * G)

    def rec(s):
        p = s.state.particles
        # the contact point's velocity, v - omega x (R z), against the belt's
        return s.state.time, p.v[0, 0], u - (p.v[0, 0] - p.omega[0, 1] * R)
    t, v, slip = np.array(steps(sim, int(2.0 * t_roll / DT), rec)).T
    first = t[np.argmax(slip <= 1e-3 * u)]
    report(f"conveyor ({kind}): rolling from (s)", first, t_roll, 0.01)
    report(f"conveyor ({kind}): rolling speed (m/s)", v[-1], 2.0 * u / 7.0, 0.01)
    assert first == pytest.approx(t_roll, rel=0.01)
    assert v[-1] == pytest.approx(2.0 * u / 7.0, rel=0.01)


def drum(omega=0.0, mu=0.3, rolling=0.0, radius=0.05, dt=DT):
    """A sphere resting at the bottom of a drum about +y, moving with it (velocity
    Omega y x r, spin Omega y) at the overlap that carries m (g + Omega^2 r), so that no
    start-up slide or bounce excites the contact's springs."""
    walls = {"cylinders": [{"point": [0, 0, 0], "axis": [0, 1, 0], "radius": radius,
                            "inside": True, "motion": {"angular_velocity": omega}}]}
    depth = radius - R
    depth += hertz_overlap(MASS * (G + omega * omega * depth))
    return sim_of(walls, (0.0, 0.0, -depth), mu, rolling, velocity=(-omega * depth, 0.0, 0.0),
                  spin=(0.0, omega, 0.0), dt=dt)


def test_drum_at_rest_carries_the_weight():
    """A sphere resting at the bottom of a drum at rest: the drum's load is the weight
    (to 1e-9: started at the static overlap, the sphere stays in equilibrium)."""
    sim = drum()
    steps(sim, 2000)
    load = wall_loads(sim.state, sim.ctx)
    weight = MASS * G
    assert load.shape == (1, 6)
    assert load[0, 2] == pytest.approx(-weight, rel=1e-9)
    assert abs(load[0, 0]) < 1e-9 * weight and abs(load[0, 1]) < 1e-9 * weight


def test_rotating_drum_carries_then_slides(report):
    """A sphere that cannot roll (rolling resistance mu_r > mu) in a drum turning at Omega
    is carried up the wall until friction no longer holds it: sliding starts at the angle
    phi where m g sin(phi) = mu m (g cos(phi) + Omega^2 (R_d - R)) (the normal force includes
    the centripetal term; Omega^2 (R_d - R) / g = 0.46 here).

    The constant rolling torque -mu_r R |Fn| w/|w| flips sign about w = 0 each step, a
    chatter of the spin whose amplitude is proportional to dt (Ai et al. 2011, Powder
    Technol. 206, 269); it rings the tangential spring. At dt = T_R/100 it moved the slide
    angle by 1.2 %, at T_R/400 by 0.3 %: this test runs at T_R/400 for the 1 % tolerance.
    """
    omega, mu, rd = 10.0, 0.3, 0.05
    sim = drum(omega=omega, mu=mu, rolling=0.6, radius=rd, dt=0.25 * DT)

    def rec(s):
        p = s.state.particles
        x = p.x[0]
        out = np.array([x[0], 0.0, x[2]]) / math.hypot(x[0], x[2])   # from the axis outwards
        wall = p.force[0] - MASS * np.array([0.0, 0.0, -G])         # the drum's force on it
        fn = abs(wall @ out)
        ft = np.linalg.norm(wall - (wall @ out) * out)
        return math.atan2(-x[0], -x[2]), ft / fn   # carried towards -x by a turn about +y
    phi, ratio = np.array(steps(sim, int(0.06 / (0.25 * DT)), rec)).T
    # carried from the bottom, the friction needed grows with phi until it reaches mu
    slides = np.argmax(ratio >= mu * (1.0 - 1e-9))
    assert 0 < slides < len(phi) - 1
    c = mu * omega ** 2 * (rd - R) / G
    # sin(phi) - mu cos(phi) = c  ->  phi = asin(c / sqrt(1 + mu^2)) + atan(mu)
    ref = math.asin(c / math.sqrt(1.0 + mu * mu)) + math.atan(mu)
    report("drum: angle where the carried sphere slides (rad)", phi[slides], ref, 0.01)
    assert phi[slides] == pytest.approx(ref, rel=0.01)
