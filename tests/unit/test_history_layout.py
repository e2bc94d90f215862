"""The contact history (by owner row after a migration or a flow's change of rows, by
owner id from a checkpoint) laid out as the new owned rows' list: each row's entries in
partner-id order, whatever order the entries arrive in."""

import numpy as np
import pytest

from demflow.parallel.migrate import history_as_list, history_of_rows


def _history(rng, n=50, per_row=4):
    """(owner row, partner id, spring) of each entry, in row order, partners ascending
    within a row, distinct partners per row."""
    row, partner = [], []
    for i in range(n):
        row += [i] * per_row
        partner += list(np.sort(rng.choice(1000, per_row, replace=False)))
    return np.array(row), np.array(partner), rng.standard_normal((n * per_row, 3))


@pytest.mark.parametrize("shuffled", [False, True])
def test_history_entries_in_any_order_give_one_list(shuffled):
    """The entries in row order (the usual order, taken without a sort) and shuffled
    (sorted first) give the same offsets, partners and springs, exactly: the layout only
    moves values."""
    rng = np.random.default_rng(7)
    n = 50
    row, partner, spring = _history(rng, n)
    ordered = history_of_rows(n, np.float64, row, partner, spring, True, 1e-3)
    perm = rng.permutation(len(row)) if shuffled else np.arange(len(row))
    nl = history_of_rows(n, np.float64, row[perm], partner[perm], spring[perm], True, 1e-3)
    assert np.array_equal(nl.offsets, ordered.offsets)
    assert np.array_equal(nl.nbr_gid, ordered.nbr_gid)
    assert np.array_equal(nl.spring, ordered.spring)
    # each row holds its own entries, partners ascending
    for i in range(n):
        a, b = nl.offsets[i], nl.offsets[i + 1]
        assert np.array_equal(nl.nbr_gid[a:b], partner[row == i])
        assert np.array_equal(nl.spring[a:b], spring[row == i])


def _history_by_id(rng, n=50, per_row=4):
    """(gid of the owned rows, history rows (owner id, partner id, spring) as a checkpoint
    stores them) in row order, partners ascending within a row, distinct partners per row."""
    gid = rng.permutation(1000)[:n].astype(np.int64)
    row, partner, spring = _history(rng, n, per_row)
    return gid, np.column_stack([gid[row], partner, spring]).astype(np.float64)


@pytest.mark.parametrize("shuffled", [False, True])
def test_history_by_id_in_any_order_gives_one_list(shuffled):
    """The entries in row order (the usual arrival order, taken without a sort) and shuffled
    (sorted first) give the same offsets, partners and springs, exactly: the layout only
    moves values."""
    rng = np.random.default_rng(7)
    gid, hist = _history_by_id(rng)
    ordered = history_as_list(gid, np.float64, hist, True, 1e-3)
    given = hist[rng.permutation(len(hist))] if shuffled else hist
    nl = history_as_list(gid, np.float64, given, True, 1e-3)
    assert np.array_equal(nl.offsets, ordered.offsets)
    assert np.array_equal(nl.nbr_gid, ordered.nbr_gid)
    assert np.array_equal(nl.spring, ordered.spring)
    # each row holds its own entries, partners ascending
    for i in range(len(gid)):
        a, b = nl.offsets[i], nl.offsets[i + 1]
        mine = hist[hist[:, 0] == gid[i]]
        assert np.array_equal(nl.nbr_gid[a:b], mine[:, 1].astype(np.int64))
        assert np.array_equal(nl.spring[a:b], mine[:, 2:])
