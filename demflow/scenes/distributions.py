"""Particle size distributions: radii drawn from a seeded stream, the same on every rank.

* ``uniform``: radius uniform in [min, max] (m).
* ``normal``: a normal distribution of the radius with ``mean`` and ``std`` (m), truncated
  to [min, max] (draws outside are drawn again: a clamp would pile particles on the bounds).
* ``lognormal``: ln r normal, with the radius's own ``mean`` and ``std`` (m): sigma^2 =
  ln(1 + std^2/mean^2), mu = ln(mean) - sigma^2/2 (Limpert et al., BioScience 51 (2001)
  341); truncated to [min, max] likewise.
* ``discrete``: ``values`` (m) with ``fractions``, by number or by mass (for one density,
  the number fraction of class k is proportional to f_k / r_k^3).

The draws come from a PCG64 stream of their own, seeded with (seed, 1), so that adding a
distribution to a lattice leaves its velocity stream as it was.
"""

from __future__ import annotations

import numpy as np

RADIUS_STREAM = 1      # the second word of the radii's seed


def number_fractions(spec) -> np.ndarray:
    """The classes' number fractions of a discrete distribution."""
    f = np.asarray(spec.fractions, dtype=np.float64)
    if spec.by == "mass":
        f = f / np.asarray(spec.values, dtype=np.float64) ** 3
    return f / f.sum()


def _truncated(draw, n, lo, hi, rng):
    out = np.empty(0)
    while out.shape[0] < n:
        want = max(2 * (n - out.shape[0]), 64)
        x = draw(want)
        out = np.concatenate([out, x[(x >= lo) & (x <= hi)]])
    return out[:n]


def sample_radii(spec, n: int, seed: int) -> np.ndarray:
    """n radii (m) of the distribution ``spec``, from the stream seeded with (seed, 1)."""
    return draw_radii(spec, n, np.random.Generator(np.random.PCG64([int(seed), RADIUS_STREAM])))


def draw_radii(spec, n: int, rng) -> np.ndarray:
    """n radii (m) of the distribution ``spec``, drawn from the generator ``rng``."""
    if spec.kind == "uniform":
        return rng.uniform(spec.min, spec.max, size=n)
    if spec.kind == "normal":
        return _truncated(lambda m: rng.normal(spec.mean, spec.std, size=m), n, spec.min,
                          spec.max, rng)
    if spec.kind == "lognormal":
        s2 = np.log1p((spec.std / spec.mean) ** 2)
        mu = np.log(spec.mean) - 0.5 * s2
        return _truncated(lambda m: rng.lognormal(mu, np.sqrt(s2), size=m), n, spec.min,
                          spec.max, rng)
    classes = rng.choice(len(spec.values), size=n, p=number_fractions(spec))
    return np.asarray(spec.values, dtype=np.float64)[classes]
