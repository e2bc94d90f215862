"""Load, imbalance and rank weights (resource-aware partitioning).

L_i is the compute time of rank i's kernels since the last repartition (MPI waits excluded);
the imbalance is lambda = (L_max - L_avg) / L_max; new weights follow

    W_i(new) = Q_i (L_avg / L_i)^alpha,  normalised to sum 1,

with alpha in (0, 1] a damping exponent (alpha = 1 moves straight to the weights under which
the measured speeds would balance) and Q_i the share of the window's particle-steps that rank
i held. Q_i is W_i(old) where the ranks held the shares they were given; where particles
came or went meanwhile (an insertion adds its spheres to the rank whose box holds them, an
outlet takes them from the rank at the orifice), W_i(old) would credit a rank with work it
did not do, or hide work it did, while Q_i / L_i is its measured speed. A rank that held no
particle has no measured speed and keeps W_i(old). A rank's factor is limited to [1/4, 4] per
update so that a rank with almost no load (an empty rank) cannot take the whole domain at
once.

With the affine cost model a rank's time per step is t_r = a_r + b_r n_r (a_r the fixed
cost of a step's kernel calls, b_r the time per particle), fitted by least squares over its
last windows between repartitions; the shares that make every t_r equal, T, are
n_r = (T - a_r) / b_r with sum n_r = N, ranks whose a_r exceeds T getting none (the
equal-finish rule of divisible-load scheduling with start-up costs: V. Bharadwaj, D. Ghose,
V. Mani, T. G. Robertazzi, Scheduling Divisible Loads in Parallel and Distributed Systems,
IEEE Computer Society Press, 1996). Proportional weights treat a fixed cost as work per
particle: a slow rank holding few particles then looks slower per particle than it is,
gets fewer, and looks slower still.

A repartition for imbalance is worth its cost only if the imbalance would cost more. Since
the last repartition each rank has waited L_max - L_avg seconds on average for the slowest;
if the imbalance stays, the steps still to run (to the end of the run, or to the next
repartition by period, which sets new weights anyway) lose that again ``ahead`` times,
``ahead`` being their number over the steps run since the last repartition. That projected
loss must exceed the time the last repartition took. Where the imbalance may still be
noise -- loads of fewer steps than a check interval, or lambda between threshold -
hysteresis and the threshold -- the loss already suffered must exceed that time too (the
rule of D. M. Nicol and J. H. Saltz, IEEE Trans. Comput. 37 (1988) 1073), which noise,
growing only as the square root of the steps, seldom does. A lambda above the threshold
over a full check interval is taken as persistent, and corrected as soon as the
projection repays it.

A mix of ranks can be slower than its fastest rank alone: a GPU rank beside a few CPU cores,
whose share the per-step exchanges and collectives cost more than it saves.
:func:`fastest_alone` compares the mix's measured step with each rank's estimated step for
the whole scene, so that the run can say so (or give that rank everything).
"""

from __future__ import annotations

import math

import numpy as np

FACTOR_LIMIT = 4.0


def imbalance(loads: np.ndarray) -> float:
    """lambda = (L_max - L_avg) / L_max; 0 for equal loads (and for no load at all)."""
    loads = np.asarray(loads, dtype=np.float64)
    top = loads.max()
    return float((top - loads.mean()) / top) if top > 0 else 0.0


def new_weights(weights: np.ndarray, loads: np.ndarray, alpha: float,
                held: np.ndarray | None = None) -> np.ndarray:
    """W_new = Q (L_avg / L_i)^alpha, each factor within [1/4, 4], normalised; Q is each
    rank's share of the particle-steps ``held`` over the window where it held some, else
    its old weight (``held`` None: the old weights)."""
    weights = np.asarray(weights, dtype=np.float64)
    loads = np.asarray(loads, dtype=np.float64)
    if loads.max() <= 0.0:
        return weights / weights.sum()
    base = weights
    if held is not None:
        held = np.asarray(held, dtype=np.float64)
        if held.sum() > 0.0:
            base = np.where(held > 0.0, held / held.sum(), weights)
    avg = loads.mean()
    factor = np.where(loads > 0, avg / np.maximum(loads, 1e-300), FACTOR_LIMIT) ** alpha
    factor = np.clip(factor, 1.0 / FACTOR_LIMIT, FACTOR_LIMIT)
    w = base * factor
    return w / w.sum()


def affine_fit(n: np.ndarray, t: np.ndarray, spread: float = 0.1):
    """(a, b) of t = a + b n per rank from samples n[s, r] (particles) and t[s, r] (s per
    step), or None when some rank's samples span less than ``spread`` of its largest n or
    fit no line with a >= 0 and b > 0 (then the proportional rule serves)."""
    n = np.asarray(n, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if n.shape[0] < 2:
        return None
    a = np.empty(n.shape[1])
    b = np.empty(n.shape[1])
    for r in range(n.shape[1]):
        x, y = n[:, r], t[:, r]
        if x.max() <= 0 or x.max() - x.min() < spread * x.max():
            return None
        b[r], a[r] = np.polyfit(x, y, 1)
        if b[r] <= 0.0:
            return None
        if a[r] < 0.0:              # no negative fixed cost: the line through the origin
            a[r], b[r] = 0.0, float((x * y).sum() / (x * x).sum())
    return a, b


def affine_shares(a: np.ndarray, b: np.ndarray, total: float) -> np.ndarray:
    """Particles per rank n_r = (T - a_r) / b_r summing to ``total``, for the common step time
    T; a rank whose fixed cost a_r exceeds T gets none."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    active = np.ones(a.shape[0], dtype=bool)
    while True:
        inv = 1.0 / b[active]
        t_step = (total + (a[active] * inv).sum()) / inv.sum()
        drop = active & (a >= t_step)
        if not drop.any() or drop.sum() == active.sum():
            break
        active &= ~drop
    n = np.where(active, (t_step - a) / b, 0.0)
    return np.maximum(n, 0.0)


def affine_weights(weights: np.ndarray, n: np.ndarray, t: np.ndarray) -> np.ndarray | None:
    """New weights from the affine fit of the samples (:func:`affine_fit`), each within a
    factor FACTOR_LIMIT of the old one, normalised; None where no fit is possible."""
    fit = affine_fit(n, t)
    if fit is None:
        return None
    shares = affine_shares(*fit, float(np.asarray(n)[-1].sum()))
    w = shares / shares.sum()
    weights = np.asarray(weights, dtype=np.float64)
    w = np.clip(w, weights / FACTOR_LIMIT, weights * FACTOR_LIMIT)
    return w / w.sum()


def fastest_alone(owned: np.ndarray, loads: np.ndarray, steps: int,
                  mix_step: float) -> tuple[int, float] | None:
    """(rank, its estimated seconds a step for every particle) of the rank that alone would
    run the scene faster than the mix does, or None. A rank's estimate extrapolates its
    measured speed: N L_r / (n_r steps), N the particles of all ranks, L_r its kernel seconds
    over ``steps`` steps holding n_r. Its fixed costs are so counted as work per particle,
    which overestimates its time alone (a GPU rank's most), so the rule errs towards keeping
    the mix. ``mix_step`` is the mix's measured wall seconds a step, its waits, exchanges and
    collectives included; a rank that held no particles or no load is not estimated."""
    owned = np.asarray(owned, dtype=np.float64)
    loads = np.asarray(loads, dtype=np.float64)
    total = owned.sum()
    ok = (owned > 0) & (loads > 0)
    if steps <= 0 or not ok.any() or mix_step <= 0.0:
        return None
    alone = np.full(owned.shape, np.inf)
    alone[ok] = total * loads[ok] / (owned[ok] * steps)
    best = int(np.argmin(alone))
    return (best, float(alone[best])) if alone[best] < mix_step else None


def imbalance_due(loads: np.ndarray, level: float, last_cost: float, cost_aware: bool,
                  ahead: float = math.inf, persistent: bool = False) -> bool:
    """Repartition for imbalance: lambda > ``level`` and, with ``cost_aware``, the time lost
    to imbalance since the last repartition, L_max - L_avg (s), times ``ahead`` (the steps
    a new partition would serve over those run since the last one) at least ``last_cost``
    (s); unless the imbalance is ``persistent``, L_max - L_avg itself at least ``last_cost``
    too. A repartition that the rest of the run cannot repay (at its last step, say) is not
    made."""
    loads = np.asarray(loads, dtype=np.float64)
    if imbalance(loads) <= level:
        return False
    if not cost_aware:
        return True
    lost = float(loads.max() - loads.mean())
    return lost * ahead >= last_cost and (persistent or lost >= last_cost)
