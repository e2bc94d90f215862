"""The balancer's rules on given loads: lambda, the weight update and the cost-aware trigger
(exact arithmetic on chosen numbers, so every comparison is exact)."""

import numpy as np

from demflow.parallel.balance import imbalance, imbalance_due, new_weights


def test_lambda_of_given_loads():
    # (L_max - L_avg) / L_max = (4 - 2.5) / 4
    assert imbalance([1.0, 2.0, 3.0, 4.0]) == 0.375
    assert imbalance([2.0, 2.0]) == 0.0
    assert imbalance([0.0, 0.0]) == 0.0


def test_weights_follow_the_measured_speeds():
    # equal weights, rank 1 twice as slow: alpha = 1 gives it half the weight of rank 0
    w = new_weights(np.array([0.5, 0.5]), np.array([1.0, 2.0]), 1.0)
    assert np.allclose(w, [2 / 3, 1 / 3], rtol=1e-15)


def test_imbalance_trigger_waits_for_the_cost_of_the_last_repartition():
    loads = np.array([1.0, 1.0, 1.0, 3.0])      # lambda 0.5, L_max - L_avg = 1.5 s
    assert imbalance_due(loads, 0.1, last_cost=0.0, cost_aware=True)
    assert imbalance_due(loads, 0.1, last_cost=1.5, cost_aware=True)
    assert not imbalance_due(loads, 0.1, last_cost=1.6, cost_aware=True)
    assert imbalance_due(loads, 0.1, last_cost=1.6, cost_aware=False)
    # below the level nothing triggers, whatever the cost
    assert not imbalance_due(loads, 0.5, last_cost=0.0, cost_aware=False)


def test_imbalance_trigger_waits_for_steps_that_repay_it():
    """The rest of the run must lose as much again as the repartition costs: with the steps
    still to run ``ahead`` times those since the last one, L_max - L_avg = 1.5 s repays a
    cost of 0.75 s from ahead = 0.5 on, and never at the last step (ahead = 0)."""
    loads = np.array([1.0, 1.0, 1.0, 3.0])
    assert imbalance_due(loads, 0.1, last_cost=0.75, cost_aware=True, ahead=0.5)
    assert not imbalance_due(loads, 0.1, last_cost=0.75, cost_aware=True, ahead=0.49)
    assert not imbalance_due(loads, 0.1, last_cost=0.75, cost_aware=True, ahead=0.0)
    # without the cost rule, the horizon does not matter either
    assert imbalance_due(loads, 0.1, last_cost=0.75, cost_aware=False, ahead=0.0)
