"""Insertion sources and outlets (demflow.scenes.insertion, demflow.stages.flows).

References. The rate: insertion k of a source places floor(q (k + 1)) - floor(q k) spheres
(q = rate x interval) while there is room, so after K insertions K q spheres to within one
(the floor), here within 1 % of the rate over the run. No overlap: a candidate overlapping a
sphere, a wall or an earlier candidate is refused, so at its step no new sphere overlaps
anything by more than rounding (1e-6 of a radius). Mass: the outlets' removed mass is the
sum of the removed spheres' masses rho 4/3 pi r^3 (to rounding).
"""

import math

import numpy as np
import pytest

from demflow.config import parse_scene
from demflow.errors import ConfigError
from helpers import make_sim, scene_dict, steps

RHO = 2500.0


def pour(**insert):
    spec = {"region": {"box": {"lo": [0.002, 0.002, 0.046], "hi": [0.038, 0.038, 0.058]}},
            "rate": 40000.0, "interval": 0.005, "velocity": [0.0, 0.0, -1.0],
            "radius": {"kind": "uniform", "min": 0.0008, "max": 0.0012},
            "material": "m", "seed": 7}
    spec.update(insert)
    return scene_dict(
        domain={"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.06]},
        materials={"m": {"density": RHO, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
        contact={"restitution": 0.5, "friction": 0.5}, walls={"box": True},
        gravity=[0.0, 0.0, -9.81], time={"dt": 2e-5, "steps": 1},
        neighbour={"skin": 0.0004}, particles=[{"insert": spec}])


def gaps_of_new(sim, before):
    """The smallest gap (m, negative: overlap) of the spheres inserted at this step to every
    other sphere and to the box's walls, over their radius."""
    p = sim.state.particles
    n = p.n_owned
    new = p.gid[:n] >= before
    x, r = p.x[:n].astype(float), p.radius[:n].astype(float)
    d = np.linalg.norm(x[new][:, None] - x[None], axis=2) - r[new][:, None] - r[None]
    d[np.arange(new.sum()), np.flatnonzero(new)] = np.inf
    lo, hi = np.asarray(sim.ctx.scene.domain.lo), np.asarray(sim.ctx.scene.domain.hi)
    walls = np.minimum(x[new] - lo, hi - x[new]).min(axis=1) - r[new]
    return float(min(d.min(axis=1).min() / r[new].min(), (walls / r[new]).min()))


def test_insertion_keeps_its_rate_and_never_overlaps(report):
    """0.1 s of a pour of 40,000 spheres/s every 5 ms into a region that has room (the
    spheres leave it downwards at 1 m/s; at most about 5 % of its volume is taken): each
    insertion places its 200, none overlapping anything; the rate over the run is the
    scene's; the radii are the distribution's (mean within 3 standard errors)."""
    sim = make_sim(pour())
    worst = math.inf
    counts = []
    for _ in range(5000):
        before = sim.ctx.flows.next_gid
        steps(sim, 1)
        if sim.ctx.flows.next_gid > before:
            worst = min(worst, gaps_of_new(sim, before))
            counts.append((sim.state.time, sim.ctx.flows.next_gid))
    t, n = counts[-1]
    rate = n / (len(counts) * 0.005)
    report("insertion: rate achieved (spheres/s)", rate, 40000.0, 0.01)
    report("insertion: smallest gap of a new sphere / its radius", worst, 0.0, 1e-6, ">")
    assert len(counts) == 20 and all(b - a == 200 for (_, a), (_, b) in
                                     zip([(0, 0)] + counts, counts))
    assert abs(rate - 40000.0) <= 0.01 * 40000.0
    assert worst > -1e-6
    # the spheres' radii are the distribution's: uniform on [0.8, 1.2] mm
    r = sim.state.particles.radius[:sim.state.particles.n_owned]
    assert r.min() >= 0.0008 and r.max() <= 0.0012
    assert abs(r.mean() - 0.001) < 3 * (0.0004 / math.sqrt(12)) / math.sqrt(len(r))


def test_a_full_region_places_what_fits_and_says_so():
    """A region with room for a few dozen spheres asked for 5,000 at once: it places what
    fits (fewer), each one clear of the others, and logs how many of how many."""
    lines = []
    d = pour(rate=1.0e6, count=5000,
             region={"box": {"lo": [0.01, 0.01, 0.04], "hi": [0.02, 0.02, 0.045]}})
    sim = make_sim(d)
    sim.ctx.echo = lines.append
    steps(sim, 1)
    placed = sim.ctx.flows.next_gid
    assert 0 < placed < 5000
    assert gaps_of_new(sim, 0) > -1e-6
    assert any(f"placed {placed} of 5000 spheres" in line for line in lines), lines


def test_outlets_count_what_leaves_and_its_mass():
    """A lattice falls through an open floor (z-lo): every sphere that leaves is counted at
    the step it crosses, with its mass; what stays plus what left is what there was."""
    d = scene_dict(
        domain={"lo": [0, 0, 0], "hi": [0.02, 0.02, 0.04]},
        contact={"restitution": 0.5, "friction": 0.3}, walls={"box": True},
        gravity=[0.0, 0.0, -9.81], time={"dt": 2e-5, "steps": 1},
        outlets={"faces": ["z-lo"]},
        particles=[{"lattice": {"region": {"lo": [0, 0, 0.001], "hi": [0.02, 0.02, 0.011]},
                                "cells": [5, 5, 3], "diameter_fraction": 0.8,
                                "speed": [0.0, 0.1], "seed": 1, "material": "m"}}])
    sim = make_sim(d)
    start = sim.owned_sorted()
    mass0 = {int(g): RHO * 4 / 3 * math.pi * r ** 3
             for g, r in zip(start["gid"], sim.state.particles.radius[np.argsort(
                 sim.state.particles.gid[:sim.state.particles.n_owned])])}
    assert "box z-lo" not in sim.ctx.walls.names
    steps(sim, 3000)
    left = set(mass0) - set(sim.owned_sorted()["gid"].tolist())
    f = sim.ctx.flows
    assert f.removed == len(left) > 10
    assert sim.ctx.n_particles == len(mass0) - len(left)
    assert f.removed_mass == pytest.approx(sum(mass0[g] for g in left), rel=1e-12)
    assert (sim.owned_sorted()["x"][:, 2] >= 0).all()


def test_insertion_across_a_periodic_face_overlaps_no_image(report):
    """A pour into a slice periodic along x, the region its whole period, beside a row of
    fixed spheres that reach through the far face: a candidate near the near face meets
    their images. No new sphere overlaps the nearest image of any other (1e-6 of a radius;
    before the images were tested, new spheres overlapped them by up to 0.4 of a radius),
    and every new position lies on the periodic quantum along x, as the initial ones do
    (geometry.periodic: the two sides of a pair across the face then compute the same
    bits)."""
    fixed = [{"position": [0.0194, y, z], "radius": 0.0008, "material": "m"}
             for y in (0.004, 0.008, 0.012, 0.016) for z in (0.004, 0.008, 0.012)]
    d = pour(region={"box": {"lo": [0.0, 0.001, 0.001], "hi": [0.02, 0.019, 0.016]}},
             rate=4.0e6, count=2000, interval=0.005, velocity=[0.0, 0.0, 0.0])
    d["domain"] = {"lo": [0, 0, 0], "hi": [0.02, 0.02, 0.02], "periodic": ["x"]}
    d["gravity"] = [0.0, 0.0, 0.0]
    d["particles"] = [{"list": fixed, "fixed": True}] + d["particles"]
    sim = make_sim(d)
    steps(sim, 1)
    p = sim.state.particles
    n = p.n_owned
    x, r, gid = p.x[:n].astype(float), p.radius[:n].astype(float), p.gid[:n]
    new = gid >= len(fixed)
    assert new.sum() > 100
    # nearest-image gaps of each new sphere to every other sphere
    e = x[new][:, None] - x[None]
    e[..., 0] -= 0.02 * np.round(e[..., 0] / 0.02)
    gap = np.linalg.norm(e, axis=2) - r[new][:, None] - r[None]
    gap[np.arange(new.sum()), np.flatnonzero(new)] = np.inf
    worst = float((gap.min(axis=1) / r[new]).min())
    # some of them sit where the fixed row's images reach (within 0.0006 + 2 r_max of the
    # near face), where only the images' test keeps them clear
    near_images = (x[new, 0] < 0.003) & (np.abs(x[new, 1] - 0.01) < 0.007) & (x[new, 2] < 0.013)
    assert near_images.sum() >= 10
    report("periodic insertion: smallest gap to a nearest image / radius", worst, 0.0, 1e-6,
           ">")
    assert worst > -1e-6, worst
    q = sim.ctx.periodic.q[0]
    assert np.array_equal(x[new, 0] / q, np.round(x[new, 0] / q))


def test_bad_insertions_fail_at_load_not_in_the_run():
    """An insertion whose spheres can never be placed (a region smaller than its largest
    sphere, or outside the domain) or whose material is not defined, or an outlet region
    that lies wholly outside the domain, ends the run before it starts (ConfigError,
    status 2), naming the key; the run would otherwise insert or remove nothing, step
    after step."""
    small = {"box": {"lo": [0.01, 0.01, 0.04], "hi": [0.03, 0.03, 0.041]}}
    outside = {"box": {"lo": [0.01, 0.01, 0.05], "hi": [0.03, 0.03, 0.07]}}
    cases = [(pour(region=small), "cannot hold a sphere of the largest radius 0.0012 m"),
             (pour(region=outside), "particles[0].insert.region': the region reaches "
                                    "outside the domain along z"),
             (pour(material="steel"), "particles[0].insert.material': unknown material"),
             (pour(radius={"kind": "uniform", "min": 0.001, "max": -1.0}),
              "in key 'particles[0].insert.radius.max': expected: greater than 0"),
             (dict(pour(), outlets={"regions": [{"box": {"lo": [1, 1, 1], "hi": [2, 2, 2]}}]}),
              "outlets.regions[0]': the region lies outside the domain along x")]
    for d, message in cases:
        with pytest.raises(ConfigError) as exc:
            make_sim(d)
        assert message in str(exc.value), str(exc.value)
        assert "function-after" not in str(exc.value)


@pytest.mark.parametrize("insert, message", [
    ({"rate": 10.0, "mass_rate": 1.0}, "exactly one of 'rate'"),
    ({"until": 0.0}, "greater than 0"),
])
def test_bad_insertions_are_refused(insert, message):
    import yaml

    with pytest.raises(ConfigError, match=message):
        parse_scene(yaml.safe_dump(pour(**insert)), "<test>")
