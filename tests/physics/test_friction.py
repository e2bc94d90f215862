"""Resting, sliding, rolling: a sphere on a floor or an incline against rigid-body mechanics.

Material: E = 1e7 Pa, nu = 0.3, rho = 2500 kg/m^3, R = 5 mm, rigid walls. Each quantity is
compared within 1 % (the issue's tolerance); the time step (1/100 of the Rayleigh time) makes
the discretisation error of each well below 0.1 %, and the remaining gap is the Hertz-Mindlin
compliance of the contact, which the long time windows average out.
"""

import math

import numpy as np
import pytest

from demflow import physics
from demflow.kernels import laws
from helpers import make_sim, particle, scene_dict, steps

E, NU, RHO, R, G = 1.0e7, 0.3, 2500.0, 0.005, 9.81
MASS = RHO * 4.0 / 3.0 * math.pi * R ** 3
E_WALL = laws.effective_modulus(E, NU, math.inf, 0.0)
DT = 0.01 * physics.rayleigh_time(R, RHO, E, NU)


def static_overlap():
    """delta_0 = (3 m g / (4 E* sqrt(R)))^(2/3): Hertz force balancing the weight."""
    return (3.0 * MASS * G / (4.0 * E_WALL * math.sqrt(R))) ** (2.0 / 3.0)


def floor_scene(friction, restitution=0.5, velocity=(0, 0, 0), z0=None, normal=(0, 0, 1),
                gravity=(0, 0, -G), rolling=0.0):
    z0 = R - static_overlap() if z0 is None else z0
    n = np.asarray(normal, dtype=float)
    n /= np.linalg.norm(n)
    return make_sim(scene_dict(
        domain={"lo": [-10, -10, -10], "hi": [10, 10, 10]},
        contact={"restitution": restitution, "friction": friction, "rolling_friction": rolling},
        walls={"planes": [{"point": [0, 0, 0], "normal": n.tolist()}]},
        gravity=list(gravity), time={"dt": DT, "steps": 1}, checks={"max_initial_overlap": 0.01},
        particles=[{"list": [particle(z0 * n, R, velocity)]}]))


def test_resting_sphere_static_overlap(report):
    """Dropped from touching with e = 0.3, the sphere settles at the Hertz static overlap."""
    sim = floor_scene(friction=0.5, restitution=0.3, z0=R)
    steps(sim, 20000)
    delta = R - sim.state.particles.x[0, 2]
    report("static overlap on the floor (m)", delta, static_overlap(), 0.01)
    assert delta == pytest.approx(static_overlap(), rel=0.01)
    assert abs(sim.state.particles.v[0, 2]) < 1e-6


def _slide_to_roll():
    """v0 without spin, friction mu: rolling starts at t = 2 v0 / (7 mu g) at 5/7 v0."""
    mu, v0 = 0.3, 0.1
    sim = floor_scene(friction=mu, velocity=(v0, 0, 0))
    t_roll = 2.0 * v0 / (7.0 * mu * G)

    def rec(s):
        p = s.state.particles
        slip = p.v[0, 0] - p.omega[0, 1] * R   # contact-point velocity; rolling in +x has omega_y > 0
        return s.state.time, p.v[0, 0], slip
    out = np.array(steps(sim, int(2.5 * t_roll / DT), rec))
    t, v, slip = out.T
    first_stick = t[np.argmax(slip <= 1e-3 * v0)]
    return t_roll, first_stick, v[-1], v0


def test_slide_to_roll_time_and_speed(report):
    t_roll, first_stick, v_end, v0 = _slide_to_roll()
    report("slide-to-roll time (s)", first_stick, t_roll, 0.01)
    report("rolling speed after sliding (m/s)", v_end, 5.0 / 7.0 * v0, 0.01)
    assert first_stick == pytest.approx(t_roll, rel=0.01)
    assert v_end == pytest.approx(5.0 / 7.0 * v0, rel=0.01)


def incline_acceleration(theta_deg, mu, duration=0.1):
    th = math.radians(theta_deg)
    normal = (-math.sin(th), 0.0, math.cos(th))
    sim = floor_scene(friction=mu, normal=normal)
    down = np.array([-math.cos(th), 0.0, -math.sin(th)])   # down the slope

    def rec(s):
        return s.state.time, float(s.state.particles.v[0] @ down)
    out = np.array(steps(sim, int(duration / DT), rec))
    t, v = out.T
    half = len(t) // 4          # skip the first quarter: the tangential spring settles
    return np.polyfit(t[half:], v[half:], 1)[0]


@pytest.mark.parametrize("theta", [10.0, 20.0, 30.0])
def test_incline_rolls(theta, report):
    """tan(theta) < 7/2 mu: rolling without slip, a = 5/7 g sin(theta)."""
    mu = 0.3
    assert math.tan(math.radians(theta)) < 3.5 * mu
    a = incline_acceleration(theta, mu)
    ref = 5.0 / 7.0 * G * math.sin(math.radians(theta))
    report(f"incline rolling acceleration, {theta:g} deg (m/s^2)", a, ref, 0.01)
    assert a == pytest.approx(ref, rel=0.01)


@pytest.mark.parametrize("theta", [50.0, 60.0])
def test_incline_slides(theta, report):
    """tan(theta) > 7/2 mu: sliding, a = g (sin(theta) - mu cos(theta))."""
    mu = 0.3
    th = math.radians(theta)
    assert math.tan(th) > 3.5 * mu
    a = incline_acceleration(theta, mu)
    ref = G * (math.sin(th) - mu * math.cos(th))
    report(f"incline sliding acceleration, {theta:g} deg (m/s^2)", a, ref, 0.01)
    assert a == pytest.approx(ref, rel=0.01)


def test_rolling_resistance_deceleration(report):
    """A sphere rolling without slip under a constant directional rolling torque
    mu_r R |Fn| decelerates at a = 5/7 mu_r g (I = 2/5 m R^2, no-slip constraint)."""
    mu_r, v0 = 0.05, 0.2
    sim = floor_scene(friction=0.5, velocity=(v0, 0, 0), rolling=mu_r)
    sim.state.particles.omega[0] = (0.0, v0 / R, 0.0)
    duration = 0.1                      # stops after v0 / a = 0.58 s
    out = np.array(steps(sim, int(duration / DT),
                         lambda s: (s.state.time, s.state.particles.v[0, 0])))
    t, v = out.T
    q = len(t) // 4
    a = -np.polyfit(t[q:], v[q:], 1)[0]
    ref = 5.0 / 7.0 * mu_r * G
    report("rolling-resistance deceleration (m/s^2)", a, ref, 0.01)
    assert a == pytest.approx(ref, rel=0.01)
