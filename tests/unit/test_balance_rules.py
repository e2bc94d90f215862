"""The balancer's rules on given loads: lambda, the weight update and the cost-aware trigger
(exact arithmetic on chosen numbers, so every comparison is exact)."""

import numpy as np
import pytest

from demflow.parallel.balance import (affine_fit, affine_shares, affine_weights,
                                      fastest_alone, imbalance, imbalance_due, new_weights)


def test_lambda_of_given_loads():
    # (L_max - L_avg) / L_max = (4 - 2.5) / 4
    assert imbalance([1.0, 2.0, 3.0, 4.0]) == 0.375
    assert imbalance([2.0, 2.0]) == 0.0
    assert imbalance([0.0, 0.0]) == 0.0


def test_weights_follow_the_measured_speeds():
    # equal weights, rank 1 twice as slow: alpha = 1 gives it half the weight of rank 0
    w = new_weights(np.array([0.5, 0.5]), np.array([1.0, 2.0]), 1.0)
    assert np.allclose(w, [2 / 3, 1 / 3], rtol=1e-15)


def test_weights_follow_the_speeds_of_the_particles_each_rank_held():
    """Two ranks of equal speed given equal weights, of which rank 0 held 3/4 of the
    window's particle-steps (an insertion put its spheres in rank 0's box) and so took 3
    times as long: their speeds are equal, and so are the new weights. From the old weights
    alone rank 0 would look 3 times slower and get 1/4. A rank that held nothing keeps its
    old weight (it has no measured speed), times the factor for an idle rank."""
    w = new_weights(np.array([0.5, 0.5]), np.array([3.0, 1.0]), 1.0,
                    held=np.array([7500.0, 2500.0]))
    assert np.allclose(w, [0.5, 0.5], rtol=1e-15)
    assert np.allclose(new_weights(np.array([0.5, 0.5]), np.array([3.0, 1.0]), 1.0),
                       [0.25, 0.75], rtol=1e-15)
    # held as given (every rank its weight's share): the old rule's weights
    same = new_weights(np.array([0.25, 0.75]), np.array([1.0, 2.0]), 0.5,
                       held=np.array([250.0, 750.0]))
    assert np.allclose(same, new_weights(np.array([0.25, 0.75]), np.array([1.0, 2.0]), 0.5),
                       rtol=1e-14)
    # rank 1 held nothing and had no load: its old weight 0.2 times the factor limit 4
    idle = new_weights(np.array([0.8, 0.2]), np.array([2.0, 0.0]), 1.0,
                       held=np.array([1000.0, 0.0]))
    assert np.allclose(idle, np.array([1.0 * 0.5, 0.2 * 4.0]) / 1.3, rtol=1e-15)


def test_affine_fit_recovers_fixed_and_per_particle_costs():
    """Samples on exact lines t = a + b n (two windows of different shares) give back a and
    b to rounding (1e-12 relative: a least-squares fit of two exact points)."""
    a = np.array([1e-4, 1e-4, 2e-4, 4e-4])         # s per step, fixed
    b = np.array([1e-6, 1e-6, 2e-6, 4e-6])         # s per particle-step
    n = np.array([[2000.0, 2000.0, 2000.0, 2000.0], [2600.0, 2700.0, 1500.0, 1200.0]])
    fa, fb = affine_fit(n, a + b * n)
    assert np.allclose(fa, a, rtol=1e-9) and np.allclose(fb, b, rtol=1e-12)


def test_affine_shares_make_every_rank_finish_together():
    """The shares sum to N and give every rank the same a + b n (exact arithmetic up to
    rounding, 1e-12); proportional shares from the same ranks' measured speeds at equal
    counts do not: the slowest rank, whose fixed cost is large, gets too little."""
    a = np.array([1e-4, 1e-4, 2e-4, 4e-4])
    b = np.array([1e-6, 1e-6, 2e-6, 4e-6])
    n = affine_shares(a, b, 8000.0)
    t = a + b * n
    assert abs(n.sum() - 8000.0) < 1e-9 and np.ptp(t) <= 1e-12 * t.max()
    speed = 2000.0 / (a + b * 2000.0)                  # particles per second at equal shares
    proportional = 8000.0 * speed / speed.sum()
    assert np.ptp(a + b * proportional) > 0.01 * t.max()


def test_affine_shares_leave_out_a_rank_whose_fixed_cost_exceeds_the_step():
    """A rank whose fixed cost alone is longer than the others' balanced step gets nothing;
    the others then share N and finish together."""
    a = np.array([1e-4, 1e-4, 1.0])
    b = np.array([1e-6, 1e-6, 1e-6])
    n = affine_shares(a, b, 1000.0)
    assert n[2] == 0.0 and abs(n[:2].sum() - 1000.0) < 1e-9 and n[0] == n[1]


def test_affine_weights_need_windows_that_differ():
    """No fit from one window, nor from windows whose counts differ by less than a tenth:
    the caller falls back to the proportional rule."""
    w = np.full(2, 0.5)
    assert affine_weights(w, np.array([[100.0, 100.0]]), np.array([[1.0, 2.0]])) is None
    assert affine_weights(w, np.array([[100.0, 100.0], [105.0, 95.0]]),
                          np.array([[1.0, 2.0], [1.05, 1.9]])) is None
    got = affine_weights(w, np.array([[100.0, 100.0], [150.0, 50.0]]),
                         np.array([[1.0, 2.0], [1.5, 1.0]]))
    assert got is not None and abs(got.sum() - 1.0) < 1e-15


def test_imbalance_trigger_waits_for_the_cost_of_the_last_repartition():
    """Where the imbalance may be noise, the 1.5 s lost so far must reach the cost (Nicol and
    Saltz), however many steps are left."""
    loads = np.array([1.0, 1.0, 1.0, 3.0])      # lambda 0.5, L_max - L_avg = 1.5 s
    assert imbalance_due(loads, 0.1, last_cost=0.0, cost_aware=True)
    assert imbalance_due(loads, 0.1, last_cost=1.5, cost_aware=True)
    assert not imbalance_due(loads, 0.1, last_cost=1.6, cost_aware=True)
    assert imbalance_due(loads, 0.1, last_cost=1.6, cost_aware=False)
    # below the level nothing triggers, whatever the cost
    assert not imbalance_due(loads, 0.5, last_cost=0.0, cost_aware=False)


def test_imbalance_trigger_waits_for_steps_that_repay_it():
    """The steps a new partition would serve must lose as much again as the repartition
    costs: with them ``ahead`` times those since the last one, L_max - L_avg = 1.5 s repays
    a cost of 0.75 s from ahead = 0.5 on, and never at the last step (ahead = 0). A
    persistent imbalance needs no more: a cost of 3 s, above the 1.5 s lost so far, is
    repaid from ahead = 2 on."""
    loads = np.array([1.0, 1.0, 1.0, 3.0])
    assert imbalance_due(loads, 0.1, last_cost=0.75, cost_aware=True, ahead=0.5)
    assert not imbalance_due(loads, 0.1, last_cost=0.75, cost_aware=True, ahead=0.49)
    assert not imbalance_due(loads, 0.1, last_cost=0.75, cost_aware=True, ahead=0.0)
    assert imbalance_due(loads, 0.1, last_cost=3.0, cost_aware=True, ahead=2.0,
                         persistent=True)
    assert not imbalance_due(loads, 0.1, last_cost=3.0, cost_aware=True, ahead=1.99,
                             persistent=True)
    assert not imbalance_due(loads, 0.1, last_cost=3.0, cost_aware=True, ahead=2.0)
    assert not imbalance_due(loads, 0.1, last_cost=0.75, cost_aware=True, ahead=0.0,
                             persistent=True)
    # without the cost rule, the horizon does not matter either
    assert imbalance_due(loads, 0.1, last_cost=0.75, cost_aware=False, ahead=0.0)


class ScriptedRanks:
    """Four ranks' gathered (load, cost, particles, wall seconds, compilation seconds,
    particle-steps held) as a function of the step: since the last repartition (``since``)
    rank i's load has grown by ``per_step[i]`` s a step, every rank reports ``cost`` s as its
    repartition cost and holds 1,000 particles, and the wall clock has run as the slowest
    rank's load (the others wait for it) plus ``compiled`` s of compilation. The
    particle-steps held are reported as 0, so that the weight update works from the old
    weights (as where every rank held its weight's share). Only the decision is under test
    here; the collective itself is tested under mpiexec."""

    def __init__(self, state, per_step, cost):
        self.state, self.per_step, self.cost, self.since = state, per_step, cost, 0
        self.compiled = 0.0       # each rank's compilation in the window (s), on the wall too

    def allgather(self, _own):
        steps = self.state.step - self.since
        wall = steps * max(self.per_step) + self.compiled
        return [(steps * p, self.cost, 1000.0, wall, self.compiled, 0.0)
                for p in self.per_step]


def _run_decisions(repartition, per_step, cost, steps, after=None, compiled_after=0.0,
                   weights=None, resumed=False):
    """Run DecideRepartition alone for ``steps`` steps on ScriptedRanks (check_every 20, no
    period, unless ``repartition`` says otherwise), the loads growing by ``per_step`` a step
    until the first repartition and by ``after`` (if given) from there, with
    ``compiled_after`` s of compilation in each window after one; ``weights`` and ``resumed``
    those of a run resumed from a checkpoint; return the context (the stage as its
    ``decide``), the (step, weights) of each repartition and what the run said."""
    from types import SimpleNamespace

    from demflow.config.schema import Parallel
    from demflow.stages.parallel import DecideRepartition
    from demflow.state import Timers

    parallel = Parallel(repartition={"check_every": 20, "period": 0, **repartition},
                        load_clock="cpu")
    state = SimpleNamespace(step=0, rebuild=False, repartition=False,
                            particles=SimpleNamespace(n_owned=1000))
    said = []
    ctx = SimpleNamespace(scene=SimpleNamespace(parallel=parallel), timers=Timers(),
                          comm=ScriptedRanks(state, list(per_step), cost), load=0.0, held=0.0,
                          lambda_log=[], history_log=[], last_step=steps, work=None,
                          spin=False, prime_seconds={}, prime_cpu_seconds={}, rank=0, size=4,
                          echo=said.append, resumed=resumed,
                          weights=np.full(4, 0.25) if weights is None else np.array(weights))
    stage = ctx.decide = DecideRepartition()
    stage.setup(state, ctx)
    repartitions = []
    for step in range(1, steps + 1):
        state.step = step
        stage.run(state, ctx)
        if state.repartition:
            repartitions.append((step, ctx.weights.tolist()))
            if after is not None:
                ctx.comm.per_step = list(after)
            ctx.comm.compiled = compiled_after
            ctx.comm.since = step
    return ctx, repartitions, said


def _early_checks(per_step, cost=0.15, steps=30, after=(0.01,) * 4, **repartition):
    """The decisions (first_check 5) with the loads growing by ``per_step`` a step until the
    first repartition and by ``after`` from there; return the steps it checked lambda at
    and those it repartitioned at."""
    ctx, repartitions, _ = _run_decisions({"first_check": 5, **repartition}, per_step, cost,
                                          steps, after)
    return [s for s, _ in ctx.lambda_log], [s for s, _ in repartitions]


def test_early_checks_repartition_once_the_imbalance_repays_the_cost():
    """Speeds (1, 1, 1/2, 1/4): L_max - L_avg grows by 0.04 - 0.02 = 0.02 s a step and first
    reaches the cost of 0.15 s at step 8 (0.16 s; at step 7, 0.14 s). Lambda is checked at
    every step from first_check (5) to that repartition, then only at check_every (20)."""
    checks, repartitions = _early_checks([0.01, 0.01, 0.02, 0.04])
    assert repartitions == [8]
    assert checks == [5, 6, 7, 8, 20]


def test_early_checks_on_a_short_run_do_not_repartition_for_nothing():
    """The same ranks in a run of 10 steps: at step 8, where 0.16 s is lost, the 2 steps
    left would lose 0.04 s, less than the cost; lambda is checked at every step from 5 on,
    and no repartition is made."""
    checks, repartitions = _early_checks([0.01, 0.01, 0.02, 0.04], steps=10)
    assert repartitions == []
    assert checks == [5, 6, 7, 8, 9, 10]


def test_early_checks_look_only_to_the_next_period_repartition():
    """The same ranks with a period of 10 in 30 steps: at step 8 a repartition would serve 2
    steps (0.04 s < 0.15 s) before the period makes its own, so none comes before 10."""
    _, repartitions = _early_checks([0.01, 0.01, 0.02, 0.04], period=10)
    assert repartitions == [10, 20]


def test_a_regular_check_corrects_a_persistent_imbalance_at_once():
    """After the repartition at 8 the last rank stays 25 % slow (a first correction made from
    noisy loads): lambda 0.15, above the threshold 0.1. At the check at 20 its 12 steps of
    loads (0.0225 s lost) may be noise and the loss must reach the cost; at 40 they span
    32 steps, a full check interval, with 0.06 s lost, and the 160 steps left would lose
    0.3 s, above the cost of 0.15 s: the repartition comes there, not once the loss itself
    reaches the cost (at 100)."""
    _, repartitions = _early_checks([0.01, 0.01, 0.02, 0.04], steps=200,
                                    after=(0.01, 0.01, 0.01, 0.0125))
    assert repartitions[:2] == [8, 40]


def test_early_checks_stop_on_a_balanced_partition():
    """Equal loads: lambda is 0 at the first check, below the lower level, so the early
    checks end there and the next comes at check_every."""
    checks, repartitions = _early_checks([0.01] * 4)
    assert repartitions == []
    assert checks == [5, 20]


def test_no_period_repartition_at_the_last_step():
    """Balanced ranks and a period of 10 in a run of 30 steps: repartitions at 10 and 20; at
    30, the last step, the new partition would serve no step."""
    _, repartitions = _early_checks([0.01] * 4, period=10)
    assert repartitions == [10, 20]


def test_fastest_alone_extrapolates_each_ranks_measured_speed():
    """A GPU-like rank holding 900 of 1,000 particles for 0.45 s of kernels over 1,000 steps
    would take 1000 * 0.45 / (900 * 1000) = 0.5 ms a step alone; two slow ranks of 50
    particles, 1 s each: 20 ms. Against a mix step of 1 ms it is faster (rank 0, 0.5 ms);
    against 0.5 ms exactly, or 0.4 ms, it is not. A rank with no particles or no load is not
    estimated, and no steps estimate nothing."""
    owned, loads = [900.0, 50.0, 50.0], [0.45, 1.0, 1.0]
    rank, alone = fastest_alone(owned, loads, 1000, 1e-3)
    assert rank == 0 and alone == 1000 * 0.45 / (900 * 1000)
    assert fastest_alone(owned, loads, 1000, 0.5e-3) is None
    assert fastest_alone(owned, loads, 1000, 0.4e-3) is None
    assert fastest_alone([0.0, 50.0], [0.0, 1.0], 1000, 1.0)[0] == 1
    assert fastest_alone(owned, loads, 0, 1.0) is None


def _fastest(mode, per_step=(0.001, 0.04, 0.04, 0.04), steps=80, after=None,
             compiled_after=0.0):
    """DecideRepartition with ranks whose loads stay (per_step) whatever their shares, as
    ranks whose time is mostly fixed: the mix waits 0.04 s a step for the slow ranks, while
    rank 0 alone would take 4 x 0.001 = 0.004 s (ScriptedRanks: 1,000 particles each)."""
    return _run_decisions({"first_check": 0, "fastest_alone": mode}, per_step, 0.0, steps,
                          after, compiled_after)


def test_fastest_alone_take_gives_that_rank_everything_and_keeps_it():
    """take: at the first check (step 20) rank 0 is found 10x faster alone; the repartition
    there gives it weight 1 and the others 0, and lambda (high: the others now wait on
    rank 0) repartitions no more. The message names the rank and both step times."""
    ctx, repartitions, said = _fastest("take")
    assert repartitions == [(20, [1.0, 0.0, 0.0, 0.0])]
    a = ctx.advice
    assert a["rank"] == 0 and a["taken"] and a["step"] == 20
    # the mix's wall clock starts at the first step: 0.8 s over the 19 steps since
    assert a["alone_step_s"] == 4 * 0.001 and a["mix_step_s"] == 20 * 0.04 / 19
    assert len(said) == 1 and "rank 0 alone would take about 4 ms" in said[0]
    assert "takes 42.1 ms" in said[0]


def test_fastest_alone_warn_says_so_once_and_changes_nothing():
    """warn: the same finding, said once; the weights follow the lambda rule as without it
    (off), and balance.json's record says it was not taken."""
    ctx, repartitions, said = _fastest("warn")
    ctx_off, repartitions_off, said_off = _fastest("off")
    assert repartitions == repartitions_off and repartitions
    assert repartitions[0][1] != [1.0, 0.0, 0.0, 0.0]
    assert ctx.advice["rank"] == 0 and not ctx.advice["taken"]
    assert len(said) == 1 and "fastest_alone: take" in said[0]
    assert ctx_off.advice is None and said_off == []


def test_fastest_alone_try_keeps_a_rank_that_is_faster_alone():
    """try: rank 0's estimate (4 ms) is below the mix's step (42 ms), so at the first check
    (step 20) it is given every particle for a check interval; alone it takes 2 ms a step
    (the scripted loads after: the wall clock runs as rank 0's 2 ms), below the mix's, so at
    step 40 it keeps them and no repartition follows."""
    ctx, repartitions, said = _fastest("try", steps=120, after=(0.002, 0.0, 0.0, 0.0))
    assert repartitions == [(20, [1.0, 0.0, 0.0, 0.0])]
    a = ctx.advice
    assert a["trial"] and a["kept"] and a["trial_end"] == 40
    # the trial's window starts at the step after the repartition: 19 steps, 20 of them
    # on the scripted wall clock (which counts the repartition step)
    assert a["trial_step_s"] == 20 * 0.002 / 19
    assert len(said) == 2 and "for 20 steps" in said[0] and "keeps every particle" in said[1]


def test_fastest_alone_try_restores_the_mix_where_the_rank_alone_is_slower():
    """try on equal ranks (10 ms a step each): rank 0's estimate alone, 40 ms, is below
    try_factor (8) times the mix's 10.5 ms, so it is tried at step 20; alone it takes 50 ms
    a step, slower than the mix, so at step 40 the weights of the trial's start (equal, from
    equal loads) come back, by a repartition there."""
    ctx, repartitions, said = _fastest("try", per_step=(0.01,) * 4, steps=120,
                                       after=(0.05, 0.0, 0.0, 0.0))
    assert repartitions[:2] == [(20, [1.0, 0.0, 0.0, 0.0]), (40, [0.25] * 4)]
    a = ctx.advice
    assert a["trial"] and not a["kept"] and a["trial_step_s"] == 20 * 0.05 / 19
    assert "the mix is restored" in said[1]


def test_fastest_alone_try_needs_steps_to_measure_and_gain():
    """A trial needs more than two check intervals left (to measure the rank alone and to
    gain from it): with 50 steps, at step 20 only 30 are left, and the finding is only
    said, the weights following the lambda rule as with warn; with try_factor 1 the equal
    ranks are not tried at all (40 ms against 10.5 ms)."""
    ctx, repartitions, said = _fastest("try", steps=50)
    _, warned, _ = _fastest("warn", steps=50)
    assert not ctx.advice["taken"] and repartitions == warned and len(said) == 1
    assert repartitions[0][1] != [1.0, 0.0, 0.0, 0.0]
    ctx, repartitions, said = _run_decisions(
        {"first_check": 0, "fastest_alone": "try", "try_factor": 1.0}, (0.01,) * 4, 0.0, 120)
    assert ctx.advice is None and said == []


def test_fastest_alone_try_leaves_compilation_out_of_the_trial():
    """A rank that has just taken every particle may compile kernels for its new sizes (a
    GPU rank compiled 0.2-0.3 s of them in the hopper's take): 1 s of compilation in the
    trial's window would make its 2 ms steps look like (0.04 + 1) / 19 = 55 ms, above the
    mix's 42 ms; without it the trial keeps the rank alone, at 20 x 0.002 / 19 s a step."""
    ctx, repartitions, said = _fastest("try", steps=120, after=(0.002, 0.0, 0.0, 0.0),
                                       compiled_after=1.0)
    assert repartitions == [(20, [1.0, 0.0, 0.0, 0.0])]
    # (0.04 + 1.0) - 1.0 rounds: equal to 1e-12
    assert ctx.advice["kept"]
    assert ctx.advice["trial_step_s"] == pytest.approx(20 * 0.002 / 19, rel=1e-12)


def test_fastest_alone_is_judged_at_the_first_check():
    """With early checks (first_check 5) the same ranks are judged at step 5, not after a
    check interval: take gives rank 0 everything there, after 4 steps on the mix's wall
    clock (the 95 mixed steps more that a judgment at check_every would cost are what
    made a GPU rank's take slower than the GPU alone over a whole run)."""
    ctx, repartitions, said = _run_decisions({"first_check": 5, "fastest_alone": "take"},
                                             (0.001, 0.04, 0.04, 0.04), 0.0, 80)
    assert repartitions == [(5, [1.0, 0.0, 0.0, 0.0])]
    assert ctx.advice["step"] == 5 and ctx.advice["mix_step_s"] == 5 * 0.04 / 4
    assert len(said) == 1


def test_fastest_alone_take_only_where_the_saving_repays_the_move():
    """take at step 20 of 80: the mix takes 20 x 0.04 / 19 s a step, rank 0 alone an
    estimated 0.004 s, so the 60 steps left would save 60 (0.8 / 19 - 0.004) = 2.286 s.
    A last repartition cost of 2.2 s is repaid (taken); 2.4 s is not: the finding is only
    said, and balance.json's record says it was not taken."""
    saving = 60 * (0.8 / 19 - 0.004)
    assert 2.2 < saving < 2.4
    taken, repartitions, _ = _run_decisions({"first_check": 0, "fastest_alone": "take"},
                                            (0.001, 0.04, 0.04, 0.04), 2.2, 80)
    assert taken.advice["taken"] and repartitions == [(20, [1.0, 0.0, 0.0, 0.0])]
    kept, repartitions, said = _run_decisions({"first_check": 0, "fastest_alone": "take"},
                                              (0.001, 0.04, 0.04, 0.04), 2.4, 80)
    assert not kept.advice["taken"] and kept.advice["step"] == 20
    assert all(w != [1.0, 0.0, 0.0, 0.0] for _, w in repartitions)
    assert len(said) == 1 and "set parallel.repartition.fastest_alone: take" in said[0]


def test_fastest_alone_trial_from_the_first_check_lasts_a_check_interval():
    """try with first_check 5 and check_every 20: the trial begins at step 5 and ends at
    step 25, a check interval later (not at the regular check at 20, after 15 steps
    alone); alone rank 0 takes 2 ms a step, below the mix's 50 ms, so it keeps every
    particle."""
    ctx, repartitions, said = _run_decisions({"first_check": 5, "fastest_alone": "try"},
                                             (0.001, 0.04, 0.04, 0.04), 0.0, 120,
                                             after=(0.002, 0.0, 0.0, 0.0))
    assert repartitions == [(5, [1.0, 0.0, 0.0, 0.0])]
    a = ctx.advice
    assert a["step"] == 5 and a["trial_end"] == 25 and a["kept"]
    assert a["trial_step_s"] == 20 * 0.002 / 19
    assert "keeps every particle" in said[1]


@pytest.mark.parametrize("resumed", [True, False], ids=["resumed-take", "fresh"])
def test_a_resumed_take_keeps_its_rank_alone(resumed):
    """Resumed from a checkpoint written after a take (weights 1, 0, 0, 0), rank 0 keeps
    every particle: the balancer checks only every check_every steps (no early checks:
    lambda, 0.75 here, measures nothing the shares could mend) and makes no repartition; the
    steps alone end at exactly those checks (checks_at). A fresh run with the same loads
    checks every step from first_check and repartitions for lambda."""
    per_step, steps = [0.01, 0.0, 0.0, 0.0], 60
    weights = [1.0, 0.0, 0.0, 0.0] if resumed else None
    ctx, repartitions, _ = _run_decisions({"first_check": 5, "fastest_alone": "take",
                                           "cost_aware": False}, per_step, 0.01, steps,
                                          weights=weights, resumed=resumed)
    checks = [s for s, _ in ctx.lambda_log]
    if resumed:
        assert ctx.decide.solo == 0 and checks == [20, 40, 60] and repartitions == []
        assert [s for s in range(1, steps + 1) if ctx.decide.checks_at(s, steps)] == checks
    else:
        assert ctx.decide.solo is None and checks[0] == 5 and repartitions
