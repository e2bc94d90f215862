"""Stability and accuracy at the numerical extremes (DESIGN section 8).

Each test compares with a closed-form result or an exact invariant and says why its tolerance
is what it is. Stable settings must stay bounded; unstable ones must be stopped by the guards
with a PhysicsError, never produce silent garbage.
"""

import math

import numpy as np
import pytest

from demflow import physics
from demflow.errors import PhysicsError
from demflow.kernels import laws
from helpers import make_sim, particle, scene_dict, steps

RHO, NU, G = 2500.0, 0.3, 9.81


def sphere_mass(r):
    return RHO * 4.0 / 3.0 * math.pi * r ** 3


# --- the critical time step ---------------------------------------------------------------

R_OSC, KN = 0.01, 1.0e3
M_OSC = sphere_mass(R_OSC)
OMEGA = math.sqrt(KN / M_OSC)           # linear contact with a rigid floor: m* = m
DT_CRIT = 2.0 / OMEGA                    # velocity Verlet is stable for omega dt < 2
DELTA_S = M_OSC * G / KN                 # static overlap
AMPLITUDE = 0.5 * DELTA_S


def oscillator(dt_factor):
    """An undamped sphere pressed into the floor (linear law, e = 1), released at 1.5 times
    its static overlap: a harmonic oscillator that never leaves contact."""
    return make_sim(scene_dict(
        domain={"lo": [-1, -1, -1], "hi": [1, 1, 1]},
        contact={"law": "linear", "stiffness": {"normal": KN}, "restitution": 1.0},
        walls={"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}]},
        gravity=[0, 0, -G], time={"dt": dt_factor * DT_CRIT, "steps": 1},
        guards={"every": 1}, checks={"max_initial_overlap": 0.05},
        particles=[{"list": [particle((0, 0, R_OSC - DELTA_S - AMPLITUDE), R_OSC)]}]))


def oscillate(dt_factor, n=2000):
    sim = oscillator(dt_factor)
    try:
        out = np.array(steps(sim, n, lambda s: R_OSC - s.state.particles.x[0, 2]))
    except PhysicsError as exc:
        return None, exc
    return out, None


def test_half_the_critical_step_stays_bounded():
    """Velocity Verlet on a harmonic oscillator conserves
    omega^2 q_n^2 + v_n^2 / (1 - (omega dt / 2)^2) at whole steps; released at rest, the
    amplitude therefore never exceeds its initial value. 1e-6 covers the rounding of the
    equilibrium offset (delta_s is computed from the floats of the run)."""
    out, exc = oscillate(0.5)
    assert exc is None
    assert np.abs(out - DELTA_S).max() <= AMPLITUDE * (1 + 1e-6)
    assert out.min() > 0     # contact is never lost


def test_at_the_critical_step_bounded_or_stopped():
    """omega dt = 2 is the double root of the Verlet recurrence: the run either stays within
    the guard's overlap bound or is stopped, never leaves garbage behind."""
    out, exc = oscillate(1.0)
    if exc is None:
        assert np.isfinite(out).all() and out.max() < 0.2 * R_OSC
    else:
        assert "overlap" in str(exc) or "domain" in str(exc) or "non-finite" in str(exc)


@pytest.mark.parametrize("factor", [2.0, 5.0])
def test_beyond_the_critical_step_is_stopped(factor):
    """Beyond omega dt = 2 the amplitude grows geometrically (by 14x per step at 2 dt_crit):
    the guards must stop the run long before 2,000 steps."""
    out, exc = oscillate(factor)
    assert exc is not None, "an unstable time step ran on unnoticed"
    assert "rank 0" in str(exc) and "particle id 0" in str(exc)


# --- restitution, stiffness and size --------------------------------------------------------

def head_on(youngs=1.0e7, radius=0.01, speed=0.1, restitution=1.0, per_contact=500,
            contacts=3.0):
    """Two equal spheres meeting head-on; returns (overlap history, rebound ratio, t_c, dt).

    Lengths scale with the radius (gap, domain), time with the Hertz contact time."""
    e_star = laws.effective_modulus(youngs, NU, youngs, NU)
    m = sphere_mass(radius)
    t_c = physics.hertz_contact_time(e_star, radius / 2, m / 2, 2 * speed)
    dt = t_c / per_contact
    gap = 1e-4 * radius
    sim = make_sim(scene_dict(
        domain={"lo": [-4 * radius] * 3, "hi": [4 * radius] * 3},
        materials={"m": {"density": RHO, "youngs_modulus": youngs, "poisson_ratio": NU}},
        contact={"restitution": restitution, "clip_attraction": False},
        time={"dt": dt, "steps": 1},
        particles=[{"list": [particle((-radius - gap, 0, 0), radius, (speed, 0, 0)),
                             particle((radius + gap, 0, 0), radius, (-speed, 0, 0))]}]))

    def rec(s):
        p = s.state.particles
        o = np.argsort(p.gid[:2])
        return 2 * radius - (p.x[o[1], 0] - p.x[o[0], 0]), p.v[o[1], 0] - p.v[o[0], 0]
    out = np.array(steps(sim, int(contacts * t_c / dt), rec))
    return out[:, 0], out[-1, 1] / (2 * speed), t_c, dt


def test_elastic_extreme_restitution_one(report):
    """e = 1: no dissipation, so the rebound ratio is 1 up to the integrator's energy error,
    O((dt/t_c)^2) ~ 1e-5 at 500 steps per contact; 0.5 % is the restitution tolerance of the
    impact tests."""
    overlap, ratio, _, _ = head_on(restitution=1.0)
    assert overlap[-1] < 0
    report("restitution at the extreme e = 1", ratio, 1.0, 0.005)
    assert ratio == pytest.approx(1.0, rel=0.005)


def test_overdamped_extreme_restitution_converges(report):
    """e = 0.01: the damping force dominates, and velocity Verlet's half-step velocity makes
    its error first order in dt (the measured errors fall 4x when dt falls 4x). The input e is
    the limit: the Richardson extrapolation of 500 and 2,000 steps per contact must meet it
    within 0.1 % (the second-order remainder), and the error ratio must be first order (3..5).
    The contact lasts longer than t_c (its overdamped end), so each run covers 6 t_c."""
    e = 0.01
    coarse = head_on(restitution=e, contacts=6.0, per_contact=500)
    fine = head_on(restitution=e, contacts=6.0, per_contact=2000)
    assert coarse[0][-1] < 0 and fine[0][-1] < 0, "the spheres must have separated"
    err_c, err_f = abs(coarse[1] - e), abs(fine[1] - e)
    assert 3.0 < err_c / err_f < 5.0
    extrapolated = fine[1] + (fine[1] - coarse[1]) / 3.0
    report("restitution e = 0.01, extrapolated to dt -> 0", extrapolated, e, 1e-3)
    assert extrapolated == pytest.approx(e, rel=1e-3)


@pytest.mark.parametrize("youngs", [1.0e5, 1.0e7, 1.0e9, 1.0e11])
def test_stiffness_over_six_decades(youngs, report):
    """Hertz's maximum overlap and contact time hold from rubber to steel. 500 steps per
    contact sample the contact time to 0.2 % and the peak overlap to ~1e-5; the tolerance is
    the 1 % of the impact tests. The speed is 0.01 m/s so that the softest overlap stays
    within the guard's 20 % of the radius."""
    r, v = 0.01, 0.01
    overlap, ratio, t_c, dt = head_on(youngs=youngs, radius=r, speed=v)
    e_star = laws.effective_modulus(youngs, NU, youngs, NU)
    d_max = physics.hertz_max_overlap(e_star, r / 2, sphere_mass(r) / 2, 2 * v)
    report(f"max overlap at E = {youngs:g} Pa (m)", overlap.max(), d_max, 0.01)
    assert overlap.max() == pytest.approx(d_max, rel=0.01)
    assert (overlap > 0).sum() * dt == pytest.approx(t_c, rel=0.01)
    assert ratio == pytest.approx(1.0, rel=1e-3)


def test_one_dimensionless_result_at_every_scale(report):
    """Hertz impacts at fixed speed are self-similar in the radius: delta/R, the steps in
    contact and the rebound ratio are the same for R = 1e-5 m and R = 1 m when dt scales with
    t_c. Rounding differs between scales (different exponents), ~1e-16 per operation over
    ~1,500 steps; 1e-9 is far above that and far below any physical difference."""
    results = []
    for r in (1e-5, 1e-3, 1.0):
        overlap, ratio, _, _ = head_on(radius=r, restitution=0.5)
        results.append((overlap.max() / r, int((overlap > 0).sum()), ratio))
    ref = results[-1]
    for scaled_overlap, n_touch, ratio in results:
        assert n_touch == ref[1]
        assert scaled_overlap == pytest.approx(ref[0], rel=1e-9)
        assert ratio == pytest.approx(ref[2], rel=1e-9)
    report("delta_max/R at R = 1e-5 m against R = 1 m", results[0][0], ref[0], 1e-9)


# --- friction extremes ---------------------------------------------------------------------

E_FLOOR = 1.0e7
DT_FLOOR = 0.01 * physics.rayleigh_time(0.01, RHO, E_FLOOR, NU)


def sliding(friction, v0=0.1, n=3000):
    r = 0.01
    e_wall = laws.effective_modulus(E_FLOOR, NU, math.inf, 0.0)
    delta0 = (3.0 * sphere_mass(r) * G / (4.0 * e_wall * math.sqrt(r))) ** (2.0 / 3.0)
    sim = make_sim(scene_dict(
        domain={"lo": [-10, -10, -10], "hi": [10, 10, 10]},
        contact={"restitution": 0.5, "friction": friction},
        walls={"planes": [{"point": [0, 0, 0], "normal": [0, 0, 1]}]},
        gravity=[0, 0, -G], time={"dt": DT_FLOOR, "steps": 1},
        checks={"max_initial_overlap": 0.01},
        particles=[{"list": [particle((0, 0, r - delta0), r, (v0, 0, 0))]}]))
    steps(sim, n)
    return sim.state.particles, r


def test_frictionless_sphere_slides_forever():
    """mu = 0: no tangential force at all, so the horizontal speed and the spin keep their
    initial values exactly (bit for bit: nothing is added to them)."""
    p, _ = sliding(0.0)
    assert p.v[0, 0] == 0.1 and p.v[0, 1] == 0.0
    assert not np.any(p.omega[0])


def test_friction_ten_rolls_at_five_sevenths(report):
    """mu = 10 sticks almost at once (2 v0 / (7 mu g) = 0.3 ms); angular momentum about the
    contact line is conserved, so the rolling speed is 5/7 v0 whatever mu is. 1 %: the
    tangential spring is still ringing down after 3,000 steps."""
    p, r = sliding(10.0)
    report("rolling speed with mu = 10 (m/s)", p.v[0, 0], 5.0 / 7.0 * 0.1, 0.01)
    assert p.v[0, 0] == pytest.approx(5.0 / 7.0 * 0.1, rel=0.01)
    assert p.omega[0, 1] * r == pytest.approx(p.v[0, 0], rel=0.01)


# --- geometry extremes ---------------------------------------------------------------------

def test_exactly_touching_spheres_exert_no_force():
    """|x_b - x_a| = R_a + R_b exactly: the overlap is zero, so no force acts and both stay at
    rest bit for bit."""
    r = 0.25                  # 0.25 + 0.25 = 0.5 exactly in binary
    sim = make_sim(scene_dict(particles=[{"list": [particle((-r, 0, 0), r),
                                                   particle((r, 0, 0), r)]}]))
    steps(sim, 50)
    p = sim.state.particles
    assert not np.any(p.force[:2]) and not np.any(p.v[:2])
    assert sorted(p.x[:2, 0]) == [-r, r]


def test_touching_spheres_approaching_start_contact():
    r, v, dt = 0.25, 1e-3, 1e-4
    sim = make_sim(scene_dict(time={"dt": dt, "steps": 1},
                              particles=[{"list": [particle((-r, 0, 0), r, (v, 0, 0)),
                                                   particle((r, 0, 0), r, (-v, 0, 0))]}]))
    steps(sim, 1)
    p = sim.state.particles
    o = np.argsort(p.gid[:2])
    assert p.force[o[0], 0] < 0 < p.force[o[1], 0]    # repulsion after the first step


def test_coincident_centres_stop_the_run_without_nan():
    """Two centres at one point have no contact normal: a clear error, no division by zero."""
    sim = make_sim(scene_dict(particles=[{"list": [particle((-0.1, 0, 0), 0.05),
                                                   particle((0.1, 0, 0), 0.05)]}]))
    steps(sim, 1)
    p = sim.state.particles
    p.x[1] = p.x[0]
    with pytest.raises(PhysicsError, match="coincident centres") as exc:
        steps(sim, 1)
    assert "particle id 0" in str(exc.value)
    assert np.isfinite(p.force[:2]).all() and np.isfinite(p.v[:2]).all()


def test_single_particle_falls_exactly():
    """Velocity Verlet is exact for a constant force: z(t) = z0 - g t^2 / 2 to rounding
    (1e-12 relative over 1,000 steps of ~1e-16 each)."""
    dt, n = 1e-4, 1000
    sim = make_sim(scene_dict(gravity=[0, 0, -G], time={"dt": dt, "steps": 1},
                              particles=[{"list": [particle((0, 0, 0.5), 0.01)]}]))
    steps(sim, n)
    t = n * dt
    p = sim.state.particles
    assert p.x[0, 2] == pytest.approx(0.5 - 0.5 * G * t * t, rel=1e-12)
    assert p.v[0, 2] == pytest.approx(-G * t, rel=1e-12)


def test_dt_auto_is_the_smaller_of_its_two_limits():
    """time.dt: auto = min(f T_R, t_c / N), T_R and t_c from their closed forms (DESIGN 5):
    a slow scene is limited by the Rayleigh time, a fast one by the contact time."""
    r = 0.01
    e_star = laws.effective_modulus(1.0e7, NU, 1.0e7, NU)
    t_r = physics.rayleigh_time(r, RHO, 1.0e7, NU)
    for speed in (1e-3, 10.0):
        d = scene_dict(time={"dt": "auto", "steps": 1,
                             "auto": {"rayleigh_fraction": 0.15, "steps_per_contact": 30}},
                       particles=[{"list": [particle((-0.5, 0, 0), r, (speed, 0, 0)),
                                            particle((0.5, 0, 0), r, (-speed, 0, 0))]}])
        t_c = physics.hertz_contact_time(e_star, r / 2, sphere_mass(r) / 2, 2 * speed)
        want = min(0.15 * t_r, t_c / 30)
        assert make_sim(d).state.dt == pytest.approx(want, rel=1e-12)
    # the slow pair is Rayleigh-limited, the fast one contact-limited
    slow_tc = physics.hertz_contact_time(e_star, r / 2, sphere_mass(r) / 2, 2e-3)
    fast_tc = physics.hertz_contact_time(e_star, r / 2, sphere_mass(r) / 2, 20.0)
    assert slow_tc / 30 > 0.15 * t_r > fast_tc / 30
