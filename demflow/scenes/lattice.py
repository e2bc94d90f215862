"""The lattice packing of the reference gravity-packing benchmark.

Spheres sit at the centres of the cubic cells that fill a region; the diameter is a fraction
of the smallest cell edge; speeds are uniform in [a, b] m/s with directions uniform on the
unit sphere (normalised Gaussian triples; Marsaglia 1972), drawn from a seeded PCG64 stream so
that the same scene gives the same particles on any number of ranks.
"""

from __future__ import annotations

import numpy as np


def lattice_packing(lo, hi, cells, diameter_fraction, speed, seed, radius=None):
    """Return positions (N, 3), velocities (N, 3) and radii (N,), in m and m/s; ``radius``:
    a size distribution to draw the radii from (its own stream of the seed).

    Particles are ordered with x fastest, then y, then z.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    cells = np.asarray(cells, dtype=np.int64)
    edge = (hi - lo) / cells
    axes = [lo[d] + (np.arange(cells[d]) + 0.5) * edge[d] for d in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    pos = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    n = pos.shape[0]
    if radius is None:
        radii = np.full(n, 0.5 * diameter_fraction * edge.min())
    else:
        from .distributions import sample_radii

        radii = sample_radii(radius, n, seed)
    rng = np.random.Generator(np.random.PCG64(seed))
    magnitude = rng.uniform(speed[0], speed[1], size=n)
    direction = rng.standard_normal(size=(n, 3))
    norm = np.linalg.norm(direction, axis=1)
    norm[norm == 0.0] = 1.0
    vel = direction / norm[:, None] * magnitude[:, None]
    return pos, vel, radii
