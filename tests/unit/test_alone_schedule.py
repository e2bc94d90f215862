"""The schedule of steps alone (demflow.parallel.alone): a span ends before the next step at
which a stage that needs every rank runs, found from the stages' own triggers; stages that a
rank alone runs by itself (the guards) do not end it. The spans under real ranks are tested
in tests/mpi/test_alone_steps.py."""

from types import SimpleNamespace

import pytest

from demflow.parallel.alone import MAX_SPAN, AloneSteps, NoCollectiveAlone
from demflow.pipeline import Periodic
from demflow.stages.guards import EveryN


class Decide:
    key = "decide_repartition"

    def __init__(self, every):
        self.every = every

    def checks_at(self, step, last_step):
        return self.every > 0 and step % self.every == 0


class Pipeline:
    def __init__(self, stages):
        self.stages = stages

    def __getitem__(self, key):
        return next(s for s in self.stages if s.key == key)


def _schedule(check_every, thermo_every, last_step):
    stages = [Decide(check_every), SimpleNamespace(key="guards", trigger=EveryN(7))]
    if thermo_every:
        stages.append(SimpleNamespace(key="thermo", trigger=Periodic(thermo_every)))
    alone = AloneSteps.__new__(AloneSteps)      # the schedule alone, no run
    alone.pipeline = Pipeline(stages)
    ctx = SimpleNamespace(last_step=last_step, stop_requested=False)
    return lambda step: alone.next_joint_step(SimpleNamespace(step=step), ctx)


def test_a_span_ends_at_the_next_check_or_output():
    joint = _schedule(check_every=100, thermo_every=40, last_step=1000)
    # thermo at 40, 80, 120, 160, checks at 100, 200; the guards (every 7) run alone
    assert [joint(s) for s in (5, 40, 80, 99, 100, 120, 161)] == [40, 80, 100, 100, 120, 160,
                                                                   200]
    assert joint(990) == 1000        # the last step is joint
    assert joint(999) == 1000


def test_a_span_is_at_most_max_span_steps():
    joint = _schedule(check_every=0, thermo_every=0, last_step=10 * MAX_SPAN)
    assert joint(3) == 3 + MAX_SPAN


def test_a_collective_while_alone_raises_at_once():
    comm = NoCollectiveAlone(SimpleNamespace(rank=2, size=7))
    assert (comm.rank, comm.size) == (2, 7)
    with pytest.raises(RuntimeError, match="steps alone"):
        comm.allreduce(1.0)


@pytest.mark.parametrize("weights, fastest_alone, refused", [
    ([1, 0, 0], "take", None), ([1, 0, 0], "try", None), ([2, 1, 1], "warn", None),
    ([1, 0, 0], "warn", "a weight of 0"), ([0, 0], "take", "must be positive")])
def test_initial_weights_of_zero_need_a_take(weights, fastest_alone, refused):
    """parallel.weights: a weight of 0 never grows under the weighted rule, so it is
    accepted only where fastest_alone may give one rank every particle."""
    import yaml

    from demflow.config import parse_scene
    from demflow.errors import ConfigError

    scene = {"domain": {"lo": [0, 0, 0], "hi": [1, 1, 1]},
             "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6,
                                 "poisson_ratio": 0.25}},
             "time": {"dt": 1e-5, "steps": 10},
             "particles": [{"list": [{"position": [0.5, 0.5, 0.5], "radius": 0.01,
                                      "material": "m"}]}],
             "parallel": {"weights": weights,
                          "repartition": {"fastest_alone": fastest_alone}}}
    if refused is None:
        assert parse_scene(yaml.safe_dump(scene)).parallel.weights == weights
    else:
        with pytest.raises(ConfigError, match=refused):
            parse_scene(yaml.safe_dump(scene))
