"""The stage pipeline: only what the scene requires is built, data flow is checked, and any
stage can be replaced by key."""

import numpy as np
import pytest

from demflow.pipeline import DataFlowError, Pipeline, Stage
from demflow.stages.walls import Gravity
from helpers import by_gid, make_sim, particle, scene_dict, steps

TWO = [{"list": [particle((0, 0, 0), 0.01), particle((0.05, 0, 0), 0.01)]}]


def keys(**over):
    return make_sim(scene_dict(particles=TWO, **over)).pipeline.keys


def test_frictionless_builds_no_history_and_no_rotation():
    sim = make_sim(scene_dict(particles=TWO))
    assert "history_remap" not in sim.pipeline.keys
    assert not sim.ctx.history and not sim.ctx.rotate
    assert sim.state.particles.wall_spring.shape[1] == 0


def test_friction_builds_history_and_rotation():
    sim = make_sim(scene_dict(particles=TWO, contact={"friction": 0.4}))
    assert "history_remap" in sim.pipeline.keys and sim.ctx.history and sim.ctx.rotate


def test_no_history_option_and_rolling_only():
    sim = make_sim(scene_dict(particles=TWO, contact={"friction": 0.4, "tangential": "no_history"}))
    assert "history_remap" not in sim.pipeline.keys and sim.ctx.rotate
    sim = make_sim(scene_dict(particles=TWO, contact={"rolling_friction": 0.1}))
    assert sim.ctx.rotate and not sim.ctx.history


def test_walls_and_gravity_only_when_present():
    assert "walls" not in keys() and "gravity" not in keys()
    assert "walls" in keys(walls={"box": True}, domain={"lo": [-1] * 3, "hi": [1] * 3})
    assert "gravity" in keys(gravity=[0, 0, -9.81])


def test_single_particle_has_no_contact_stage_and_walls_assign_force():
    sim = make_sim(scene_dict(particles=[{"list": [particle((0, 0, 0.5), 0.01)]}],
                              walls={"box": True}, gravity=[0, 0, -9.81]))
    assert "contact_forces" not in sim.pipeline.keys
    assert sim.ctx.assigning_force_stage == "walls"
    steps(sim, 3)
    assert sim.state.particles.force[0, 2] == pytest.approx(-9.81 * sim.state.particles.mass[0])


def test_data_flow_check_names_the_stage_and_field():
    class Reader(Stage):
        key = "reader"
        reads = ("temperature",)

    with pytest.raises(DataFlowError, match="stage 'reader' reads temperature"):
        Pipeline([Reader()], initial_fields=("x",))


def test_replace_a_stage_by_key():
    class DoubleGravity(Gravity):
        def run(self, state, ctx):
            super().run(state, ctx)
            p = state.particles
            p.force[:p.n_owned] += p.mass[:p.n_owned, None] * self.g

    d = scene_dict(particles=[{"list": [particle((0, 0, 0.5), 0.01)]}], gravity=[0, 0, -9.81],
                   time={"dt": 1e-3, "steps": 1})
    plain = make_sim(d)
    double = make_sim(d, replace={"gravity": DoubleGravity()})
    assert isinstance(double.pipeline["gravity"], DoubleGravity)
    steps(plain, 10)
    steps(double, 10)
    assert double.state.particles.v[0, 2] == pytest.approx(2 * plain.state.particles.v[0, 2])
    with pytest.raises(KeyError):
        plain.pipeline.replace(type("X", (Stage,), {"key": "nonexistent"})())


def test_skeleton_order_and_timers():
    sim = make_sim(scene_dict(particles=TWO, contact={"friction": 0.3}))
    assert sim.pipeline.keys == ["integrate_first", "rebuild_check", "contact_search",
                                 "history_remap", "contact_forces", "integrate_final", "guards",
                                 "thermo"]
    steps(sim, 5)
    t = sim.ctx.timers
    assert t.calls["integrate_first"] == 5 and t.calls["contact_forces"] == 5
    assert t.calls["contact_search"] == 0   # no particle moved: no rebuild after set-up


def test_compilation_in_the_set_up_is_no_part_of_a_stages_prime_time():
    """The set-up's force evaluation times each stage (the balancer's stand-in for a
    repartition's cost before the first one); a kernel compiled at that first call (a fresh
    cache) is left out of it, as from the loop's stage times."""
    import numba

    @numba.njit
    def compiled_in_the_prime(x):
        return 3.0 * x

    class CompilingGravity(Gravity):
        def run(self, state, ctx):
            super().run(state, ctx)
            compiled_in_the_prime(1.0)

    d = scene_dict(particles=[{"list": [particle((0, 0, 0.5), 0.01)]}], gravity=[0, 0, -9.81],
                   time={"dt": 1e-3, "steps": 1})
    sim = make_sim(d, replace={"gravity": CompilingGravity()})
    from demflow import compile_clock
    before = compile_clock.clock().seconds
    sim.start(1)
    compiled = compile_clock.clock().seconds - before
    # a numba compilation takes milliseconds; one particle's m g microseconds
    assert compiled > 1e-3
    assert "gravity" in sim.ctx.prime_seconds
    assert sim.ctx.prime_seconds["gravity"] < 0.1 * compiled, sim.ctx.prime_seconds
    assert sim.ctx.prime_cpu_seconds["gravity"] < 0.1 * compiled, sim.ctx.prime_cpu_seconds


def run_compiling_in_a_stage(compile_once):
    """Three steps of one falling sphere whose gravity stage calls ``compile_once()`` at
    step 2 (the set-up's force evaluation ran the stage too); returns the simulation."""
    class CompilingGravity(Gravity):
        def run(self, state, ctx):
            super().run(state, ctx)
            if state.step == 2:
                compile_once()

    d = scene_dict(particles=[{"list": [particle((0, 0, 0.5), 0.01)]}], gravity=[0, 0, -9.81],
                   time={"dt": 1e-3, "steps": 3})
    sim = make_sim(d, replace={"gravity": CompilingGravity()})
    sim.start(3)
    sim.pipeline.run(sim.state, sim.ctx, 3)
    return sim


def test_compilation_inside_the_loop_is_booked_apart_from_the_stage():
    """numba compiling inside the time loop (here a function no earlier call compiled, in a
    stage) is not the stage's work: its seconds go to the ``compilation`` bucket, out of the
    stage's time and so out of the balancer's load, and the run names the kernel."""
    import numba

    @numba.njit
    def compiled_at_first_call(x):
        return 2.0 * x

    sim = run_compiling_in_a_stage(lambda: compiled_at_first_call(1.0))
    t = sim.ctx.timers
    # a numba compilation of even this function takes milliseconds; the stage's own work
    # (one particle's m g) microseconds
    assert t.seconds["compilation"] > 1e-3 and t.calls["compilation"] == 1
    assert t.seconds["gravity"] < 0.1 * t.seconds["compilation"], dict(t.seconds)
    assert sim.ctx.loop_compiled == ["compiled_at_first_call"]


def test_a_cuda_kernel_compilation_is_booked_apart_from_the_stage():
    """numba-cuda compiles a GPU kernel at its first launch holding its compiler lock, and
    raises no ``numba:compile`` event: a GPU rank's clock times that lock. Here a stage holds
    the lock for 50 ms (as such a compilation would, nested as numba-cuda's are) in one step:
    the seconds go to ``compilation``, not to the stage."""
    import time

    from numba.cuda.core import event as cuda_event

    from demflow import compile_clock

    compile_clock.listen_to_cuda()

    def hold_the_lock():
        with cuda_event.trigger_event(compile_clock.CUDA_LOCK):
            with cuda_event.trigger_event(compile_clock.CUDA_LOCK):
                time.sleep(0.05)

    sim = run_compiling_in_a_stage(hold_the_lock)
    t = sim.ctx.timers
    assert 0.05 <= t.seconds["compilation"] < 0.5 and t.calls["compilation"] == 1
    assert t.seconds["gravity"] < 0.01, dict(t.seconds)
    assert sim.ctx.loop_compiled == ["a CUDA kernel"]


@pytest.mark.parametrize("n_spheres", [1, 60])
def test_gravity_folded_into_the_final_half_kick_keeps_the_bits(n_spheres):
    """On the CPU, without walls, the final half-kick adds m g in its own pass. The forces,
    velocities and positions must be those of the separate gravity pass, bit for bit (a
    Gravity subclass put in the stage's place is not folded): with one sphere the fold
    assigns F = m g (no contact stage), with 60 it adds m g to the contacts' sums."""
    class SeparateGravity(Gravity):
        pass

    rng = np.random.default_rng(4)
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in (5, 4, 3)]), -1).reshape(-1, 3)
    spheres = [particle(0.0202 * c, 0.01, rng.normal(0, 0.5, 3)) for c in grid[:n_spheres]]
    d = scene_dict(particles=[{"list": spheres}], gravity=[0.3, -1.2, -9.81],
                   contact={"friction": 0.3, "restitution": 0.7},
                   guards={"max_overlap": 1.0}, time={"dt": 2e-6, "steps": 1})
    folded = make_sim(d)
    separate = make_sim(d, replace={"gravity": SeparateGravity()})
    assert folded.pipeline["integrate_final"].with_gravity
    assert not separate.pipeline["integrate_final"].with_gravity
    steps(folded, 300)
    steps(separate, 300)
    for name in ("force", "v", "x", "omega"):
        np.testing.assert_array_equal(by_gid(folded, name), by_gid(separate, name))
    assert folded.ctx.timers.seconds.get("gravity", 0.0) == 0.0    # not run in the loop
