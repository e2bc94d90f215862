"""The RCB cut's search without a sort: the counting bisection gives the thresholds of the
bisection over a sorted copy, and its kernels give numpy's answers (exact: these are
comparisons and copies, no arithmetic)."""

import numpy as np
import pytest
from mpi4py import MPI

from demflow.kernels.cells import column_at, row_bounds, split_below
from demflow.parallel.rcb import _bisect, _count_bisect


@pytest.mark.parametrize("t", [-1.0, 0.25, 0.5, 0.999, 2.0])
def test_split_below_puts_the_values_below_first(t):
    rng = np.random.default_rng(3)
    src = rng.random(1001)
    src[::7] = 0.5                         # ties at a threshold
    before = src.copy()
    dst = np.full_like(src, np.nan)
    k = split_below(src, 100, 900, t, dst)
    part = src[100:900]
    assert k - 100 == np.count_nonzero(part < t)
    assert np.all(dst[100:k] < t) and np.all(dst[k:900] >= t)
    # the same values, each once; outside the range nothing written; the source untouched
    assert np.array_equal(np.sort(dst[100:900]), np.sort(part))
    assert np.all(np.isnan(dst[:100])) and np.all(np.isnan(dst[900:]))
    assert np.array_equal(src, before)


def test_row_bounds_and_column_at_read_through_the_indices():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(500, 3))
    idx = np.sort(rng.choice(500, 123, replace=False))
    lo, hi = row_bounds(x, idx)
    assert np.array_equal(lo, x[idx].min(axis=0)) and np.array_equal(hi, x[idx].max(axis=0))
    lo, hi = row_bounds(x, idx[:0])
    assert np.all(lo == np.inf) and np.all(hi == -np.inf)
    assert np.array_equal(column_at(x, idx, 2), x[idx, 2])


@pytest.mark.parametrize("cloud", ["uniform", "clustered", "few", "none"])
def test_the_counting_bisection_finds_the_sorted_bisections_cut(cloud):
    """Against :func:`_bisect` over a binary search in a sorted copy (the search it
    replaces): the same threshold for fractions of a uniform cloud, of one whose points
    crowd at one end (a silo's lower layers), of three points and of none."""
    rng = np.random.default_rng(5)
    coord = {"uniform": rng.random(20000), "clustered": rng.random(20000) ** 6,
             "few": np.array([0.2, 0.2, 0.7]), "none": np.zeros(0)}[cloud]
    comm = MPI.COMM_SELF
    sorted_coord = np.sort(coord)
    top = float(np.nextafter(coord.max() if coord.size else 1.0, np.inf))
    bottom = float(coord.min()) if coord.size else 0.0
    for fraction in (0.1, 0.37, 0.5, 0.9):
        target = fraction * coord.size
        tol = 1e-3 * coord.size

        def below(t):
            return float(np.searchsorted(sorted_coord, t, side="left"))

        want = _bisect(bottom, top, below, target, tol)
        got = _count_bisect(comm, coord, bottom, top, target, tol)
        assert got == want, (fraction, got, want)
