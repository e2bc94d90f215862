"""Head-on elastic impacts against Hertz's closed-form solution, and restitution.

Given two spheres (or a sphere and a rigid wall) approaching head-on,
when they collide with e = 1,
then contact time, maximum overlap and maximum force match Hertz theory within 1 %.
The time step resolves a contact in ~2,000 steps, so the sampling error of each quantity is
about 0.05 %; 1 % is the issue's requirement and leaves room for the lever/contact-point
approximations of the law (delta/R ~ 1e-3 here).
"""

import math

import numpy as np
import pytest

from demflow import physics
from demflow.kernels import laws
from helpers import make_sim, particle, scene_dict, steps

E, NU, RHO, R, V = 1.0e7, 0.3, 2500.0, 0.01, 0.1
MASS = RHO * 4.0 / 3.0 * math.pi * R ** 3


def pair_scene(restitution=1.0, clip=True, dt=None, speed=V):
    e_star = laws.effective_modulus(E, NU, E, NU)
    t_c = physics.hertz_contact_time(e_star, R / 2, MASS / 2, 2 * speed)
    dt = dt or t_c / 2000
    gap = 1e-6
    d = scene_dict(
        contact={"restitution": restitution, "clip_attraction": clip},
        time={"dt": dt, "steps": 1},
        particles=[{"list": [particle((-R - gap, 0, 0), R, (speed, 0, 0)),
                             particle((R + gap, 0, 0), R, (-speed, 0, 0))]}])
    return make_sim(d), e_star, t_c, dt


def run_pair(sim, dt, t_end):
    def rec(s):
        p = s.state.particles
        o = np.argsort(p.gid[:2])
        x, v, f = p.x[o], p.v[o], p.force[o]
        return (2 * R - (x[1, 0] - x[0, 0]), abs(f[0, 0]), v[1, 0] - v[0, 0])
    return np.array(steps(sim, int(t_end / dt), rec))


def test_sphere_sphere_hertz_elastic(report):
    sim, e_star, t_c, dt = pair_scene()
    rec = run_pair(sim, dt, 1.5 * t_c)
    delta, force = rec[:, 0], rec[:, 1]
    touching = delta > 0
    t_contact = touching.sum() * dt
    d_max = physics.hertz_max_overlap(e_star, R / 2, MASS / 2, 2 * V)
    f_max = physics.hertz_max_force(e_star, R / 2, d_max)
    report("sphere-sphere contact time (s)", t_contact, t_c, 0.01)
    report("sphere-sphere max overlap (m)", delta.max(), d_max, 0.01)
    report("sphere-sphere max force (N)", force.max(), f_max, 0.01)
    assert t_contact == pytest.approx(t_c, rel=0.01)
    assert delta.max() == pytest.approx(d_max, rel=0.01)
    assert force.max() == pytest.approx(f_max, rel=0.01)
    # elastic: the separation speed equals the approach speed
    assert rec[-1, 2] == pytest.approx(2 * V, rel=1e-3)


def test_sphere_wall_hertz_elastic(report):
    e_star = laws.effective_modulus(E, NU, math.inf, 0.0)   # rigid wall
    t_c = physics.hertz_contact_time(e_star, R, MASS, V)
    dt = t_c / 2000
    d = scene_dict(
        walls={"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}]},
        time={"dt": dt, "steps": 1},
        particles=[{"list": [particle((0, 0, R + 1e-6), R, (0, 0, -V))]}])
    sim = make_sim(d)

    def rec(s):
        p = s.state.particles
        return (R - p.x[0, 2], p.force[0, 2], p.v[0, 2])
    out = np.array(steps(sim, int(1.5 * t_c / dt), rec))
    d_max = physics.hertz_max_overlap(e_star, R, MASS, V)
    f_max = physics.hertz_max_force(e_star, R, d_max)
    report("sphere-wall contact time (s)", (out[:, 0] > 0).sum() * dt, t_c, 0.01)
    report("sphere-wall max overlap (m)", out[:, 0].max(), d_max, 0.01)
    report("sphere-wall max force (N)", out[:, 1].max(), f_max, 0.01)
    assert (out[:, 0] > 0).sum() * dt == pytest.approx(t_c, rel=0.01)
    assert out[:, 0].max() == pytest.approx(d_max, rel=0.01)
    assert out[:, 1].max() == pytest.approx(physics.hertz_max_force(e_star, R, d_max), rel=0.01)
    assert out[-1, 2] == pytest.approx(V, rel=1e-3)


RESTITUTIONS = [0.1, 0.3, 0.5, 0.7, 0.9, 0.99]


def rebound(restitution, clip):
    sim, _, t_c, dt = pair_scene(restitution, clip)
    rec = run_pair(sim, dt, 3 * t_c)
    assert rec[-1, 0] < 0, "the spheres must have separated"
    return rec[-1, 2] / (2 * V)


@pytest.mark.parametrize("e", RESTITUTIONS)
def test_restitution_with_attraction_equals_input(e, report):
    """With attraction allowed the damping of DESIGN 5 gives e exactly (Antypov & Elliott
    2011); 0.5 % is the issue's tolerance, ~10x the O(dt) error of detecting separation
    with 2,000 steps per contact."""
    value = rebound(e, clip=False)
    report(f"restitution, attraction allowed, e = {e}", value, e, 0.005)
    assert value == pytest.approx(e, rel=0.005)


@pytest.mark.parametrize("e", RESTITUTIONS)
def test_restitution_with_clip_is_higher(e, report):
    """Clipping removes the attractive end of the contact, so less energy is dissipated."""
    clipped, free = rebound(e, clip=True), rebound(e, clip=False)
    report(f"restitution, clipped (> unclipped), e = {e}", clipped, free, 0.0, relation=">")
    assert clipped > free


def test_restitution_against_wall(report):
    e = 0.5
    e_star = laws.effective_modulus(E, NU, math.inf, 0.0)
    t_c = physics.hertz_contact_time(e_star, R, MASS, V)
    dt = t_c / 2000
    d = scene_dict(
        contact={"restitution": e, "clip_attraction": False},
        walls={"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}]},
        time={"dt": dt, "steps": 1},
        particles=[{"list": [particle((0, 0, R + 1e-6), R, (0, 0, -V))]}])
    sim = make_sim(d)
    steps(sim, int(3 * t_c / dt))
    value = sim.state.particles.v[0, 2] / V
    report("restitution against a wall, e = 0.5", value, e, 0.005)
    assert value == pytest.approx(e, rel=0.005)


def test_linear_law_contact_time_and_restitution(report):
    """Linear spring-dashpot: a damped oscillator of m* = m/2; with attraction allowed
    e_out = e and t_c = pi / sqrt(kn/m* - (gamma_n / 2 m*)^2) exactly (to O(dt))."""
    kn, e = 2.0e3, 0.6
    m_star = MASS / 2
    beta = laws.damping_beta(e)
    gamma = -2 * beta * math.sqrt(kn * m_star)
    t_c = math.pi / math.sqrt(kn / m_star - (gamma / (2 * m_star)) ** 2)
    dt = t_c / 2000
    d = scene_dict(
        contact={"law": "linear", "restitution": e, "clip_attraction": False,
                 "stiffness": {"normal": kn}},
        time={"dt": dt, "steps": 1},
        particles=[{"list": [particle((-R - 1e-6, 0, 0), R, (V, 0, 0)),
                             particle((R + 1e-6, 0, 0), R, (-V, 0, 0))]}])
    sim = make_sim(d)
    rec = run_pair(sim, dt, 2 * t_c)
    t_contact = (rec[:, 0] > 0).sum() * dt
    report("linear law contact time (s)", t_contact, t_c, 0.01)
    report("linear law restitution, e = 0.6", rec[-1, 2] / (2 * V), e, 0.005)
    assert t_contact == pytest.approx(t_c, rel=0.01)
    assert rec[-1, 2] / (2 * V) == pytest.approx(e, rel=0.005)


def test_float32_impact_within_float32_tolerance(report):
    """float32 state: the same impact within 1 % (float32 keeps ~7 digits; overlaps are
    1e-2 of R, so positions near 1e-2 m resolve delta to ~1e-4 of itself)."""
    e_star = laws.effective_modulus(E, NU, E, NU)
    t_c = physics.hertz_contact_time(e_star, R / 2, MASS / 2, 2 * V)
    dt = t_c / 1000
    d = scene_dict(precision="float32", time={"dt": dt, "steps": 1},
                   particles=[{"list": [particle((-R - 1e-6, 0, 0), R, (V, 0, 0)),
                                        particle((R + 1e-6, 0, 0), R, (-V, 0, 0))]}])
    sim = make_sim(d)
    assert sim.state.particles.x.dtype == np.float32
    rec = run_pair(sim, dt, 1.5 * t_c)
    d_max = physics.hertz_max_overlap(e_star, R / 2, MASS / 2, 2 * V)
    report("float32 sphere-sphere max overlap (m)", rec[:, 0].max(), d_max, 0.01)
    assert rec[:, 0].max() == pytest.approx(d_max, rel=0.01)
    assert (rec[:, 0] > 0).sum() * dt == pytest.approx(t_c, rel=0.01)


@pytest.mark.parametrize("partner", ["sphere", "wall"])
def test_linear_law_with_damping_coefficients(partner, report):
    """The linear law with LAMMPS' damping coefficients per unit effective mass
    (``contact.damping``, pair gran/hooke/history's gamma_n): the dashpot is m* gamma_n, so
    the impact is a damped oscillator of m* (m/2 for two spheres, m at a wall) with
    zeta = gamma_n / (2 sqrt(kn/m*)): e = exp(-pi zeta / sqrt(1 - zeta^2)) and
    t_c = pi / (sqrt(kn/m*) sqrt(1 - zeta^2)), exactly with attraction allowed (to O(dt):
    the tolerances of the restitution-damped law above)."""
    kn, gamma_n = 2.0e3, 100.0         # N/m, 1/s: e = 0.77 (spheres), 0.70 (wall)
    m_star = MASS / 2 if partner == "sphere" else MASS
    w0 = math.sqrt(kn / m_star)
    zeta = gamma_n / (2 * w0)
    e = math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
    t_c = math.pi / (w0 * math.sqrt(1 - zeta ** 2))
    dt = t_c / 2000
    if partner == "sphere":
        extra = {"particles": [{"list": [particle((-R - 1e-6, 0, 0), R, (V, 0, 0)),
                                         particle((R + 1e-6, 0, 0), R, (-V, 0, 0))]}]}
    else:
        extra = {"walls": {"planes": [{"point": [R + 1e-6, 0, 0], "normal": [-1, 0, 0]}]},
                 "particles": [{"list": [particle((0, 0, 0), R, (2 * V, 0, 0))]}]}
    d = scene_dict(
        contact={"law": "linear", "damping": {"normal": gamma_n}, "clip_attraction": False,
                 "stiffness": {"normal": kn}},
        time={"dt": dt, "steps": 1}, **extra)
    del d["contact"]["restitution"]        # the damping coefficient replaces it
    sim = make_sim(d)
    n = int(2 * t_c / dt)
    rec = np.array(steps(sim, n, lambda s: (s.state.particles.v[0, 0],
                                            np.abs(s.state.particles.force[0, 0]))))
    t_contact = (rec[:, 1] > 0).sum() * dt
    out = abs(rec[-1, 0]) / (2 * V) if partner == "wall" else abs(rec[-1, 0]) / V
    report(f"linear law, damping coefficient, {partner}: restitution", out, e, 0.005)
    report(f"linear law, damping coefficient, {partner}: contact time (s)", t_contact, t_c,
           0.01)
    assert e < 0.9, "the damping must be felt"
    assert out == pytest.approx(e, rel=0.005)
    assert t_contact == pytest.approx(t_c, rel=0.01)


def test_damping_coefficients_need_the_linear_law_and_no_restitution():
    from demflow.errors import ConfigError

    base = {"law": "linear", "stiffness": {"normal": 1e3}, "damping": {"normal": 10.0}}
    for bad in ({"restitution": 0.5}, {"law": "hertz_mindlin", "stiffness": None}):
        d = scene_dict(particles=[{"list": [particle((0, 0, 0), R)]}])
        d["contact"] = {k: v for k, v in {**base, **bad}.items() if v is not None}
        with pytest.raises(ConfigError, match="damping|restitution"):
            make_sim(d)
