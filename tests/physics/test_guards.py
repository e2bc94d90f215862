"""Run guards stop a run gone wrong: non-finite state, particles leaving the domain, runaway
overlaps from a time step too large; the CLI exits with status 3 and says where and why."""

import math

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from demflow import physics
from demflow.cli import cli
from demflow.errors import PhysicsError
from demflow.kernels import laws
from helpers import make_sim, particle, scene_dict, steps

E, NU, RHO, R, V = 1.0e7, 0.3, 2500.0, 0.01, 1.0
MASS = RHO * 4.0 / 3.0 * math.pi * R ** 3
T_C = physics.hertz_contact_time(laws.effective_modulus(E, NU, E, NU), R / 2, MASS / 2, 2 * V)


def impact(dt_per_contact, **over):
    return scene_dict(time={"dt": T_C * dt_per_contact, "steps": 1}, guards={"every": 1},
                      particles=[{"list": [particle((-R - 1e-6, 0, 0), R, (V, 0, 0)),
                                           particle((R + 1e-6, 0, 0), R, (-V, 0, 0))]}], **over)


def test_resolved_impact_passes_the_guards():
    sim = make_sim(impact(1 / 50))
    steps(sim, 150)          # the whole contact and the rebound
    assert sim.state.particles.v[0, 0] < 0


@pytest.mark.parametrize("fraction", [1.0, 2.0, 5.0])
def test_time_step_of_a_contact_or_more_is_stopped(fraction):
    """With dt >= t_c the spheres jump deep into each other within one step."""
    sim = make_sim(impact(fraction))
    with pytest.raises(PhysicsError, match="overlap reached .* of the smaller") as exc:
        steps(sim, 10)
    assert "lower time.dt" in str(exc.value) and "rank 0" in str(exc.value)


def test_non_finite_state_is_stopped():
    sim = make_sim(impact(1 / 50))
    steps(sim, 2)
    sim.state.particles.v[1, 2] = np.nan
    with pytest.raises(PhysicsError, match="became non-finite") as exc:
        steps(sim, 2)
    assert f"particle id {int(sim.state.particles.gid[1])}" in str(exc.value)


def test_particle_leaving_the_domain_exits_with_status_3(tmp_path):
    d = scene_dict(domain={"lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1]},
                   time={"dt": 1e-3, "steps": 200},
                   particles=[{"list": [particle((0.05, 0.05, 0.05), 0.005, (1.0, 0, 0))]}])
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(d))
    res = CliRunner().invoke(cli, ["run", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    assert res.exit_code == 3, res.output
    assert "left the domain" in res.output and "particle id 0" in res.output
    # it reaches the domain edge after 0.05 m at 1 m/s (step 50); checks run every 10 steps
    import re
    step = int(re.search(r"at step (\d+)", res.output).group(1))
    assert step in (50, 60)
    # the failed state is kept for inspection
    assert (tmp_path / "o" / "ckpt" / f"failure_step_{step:010d}.h5").exists()


def dense_gas(kernel):
    """A periodic gas of 1,000 spheres on a lattice of their diameter, fast enough that
    contacts open and close every few steps: the pair pass's touch flags change."""
    return scene_dict(domain={"lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1], "periodic": ["x", "y", "z"]},
                      contact={"restitution": 0.8, "friction": 0.3},
                      time={"dt": 2.0e-6, "steps": 1}, neighbour={"kernel": kernel},
                      particles=[{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.1] * 3},
                                              "cells": [10, 10, 10], "diameter_fraction": 1.0,
                                              "speed": [0.0, 2.0], "seed": 3,
                                              "material": "m"}}])


@pytest.mark.parametrize("kernel", ["two_pass", "gather"])
def test_the_scan_skipping_entries_out_of_contact_finds_every_overlap(kernel):
    """The guards' scan reads the partner of an entry only where the pair pass of the same
    step flagged a contact. Its overlap ratios must equal those of the scan that measures
    every entry, particle by particle, at each of 30 steps; a kernel whose flag at the
    higher-id row were stale would drop pairs there."""
    sim = make_sim(dense_gas(kernel))
    overlapping = []
    for _ in range(30):
        steps(sim, 1)
        st, scan = sim.state, sim.pipeline["guards"].scanner
        assert st.neighbours.touching_step == st.step
        scan.failure(st, sim.ctx)
        flagged = scan.ratio.copy()
        st.neighbours.touching_step = -1
        scan.failure(st, sim.ctx)
        np.testing.assert_array_equal(flagged, scan.ratio)
        overlapping.append(int((flagged > 0).sum()))
    assert min(overlapping) > 0 and max(overlapping) > 100, overlapping


def test_positions_set_between_runs_are_scanned_in_full():
    """Sim.set moves particles after the last pair pass: an overlap it makes must be seen
    (the flags describe the old positions)."""
    import demflow

    # 1e-3 R apart: listed neighbours, not in contact (their entry's flag is 0)
    d = scene_dict(particles=[{"list": [particle((-R - 5e-4 * R, 0, 0), R),
                                        particle((R + 5e-4 * R, 0, 0), R)]}])
    sim = demflow.api.Sim(make_sim(d))
    sim.run(2)
    assert sim._sim.state.neighbours.n_entries == 2
    x = sim.particles("x")["x"]
    x[1] = x[0] + [1.5 * R, 0, 0]      # an overlap of half a radius
    sim.set(x=x)
    scan = sim._sim.pipeline["guards"].scanner
    scan.failure(sim._sim.state, sim._sim.ctx)
    assert scan.ratio.max() == pytest.approx(0.5, rel=1e-9)
