"""The cell-grid neighbour list against brute force, on random polydisperse packings."""

import numpy as np
import pytest

from demflow.kernels import cells
from helpers import make_sim, scene_dict


def random_packing(n, box, r_lo, r_hi, seed):
    """Random sequential addition of non-overlapping spheres (radii uniform in [r_lo, r_hi])."""
    rng = np.random.default_rng(seed)
    xs, rs = [], []
    while len(xs) < n:
        r = rng.uniform(r_lo, r_hi)
        x = rng.uniform(r, box - r, size=3)
        if xs:
            d = np.linalg.norm(np.array(xs) - x, axis=1)
            if np.any(d < np.array(rs) + r):
                continue
        xs.append(x)
        rs.append(r)
    return np.array(xs), np.array(rs)


def build_list(x, radius, skin, gid):
    n = x.shape[0]
    lo, inv_h, dims = cells.grid_for(x, n, 2 * radius.max() + skin)
    cell = cells.cell_index(n, x, lo, inv_h, dims)
    start, order = cells.bin_by_cell(cell, int(np.prod(dims)))
    counts = cells.count_neighbours(n, x, radius, skin, cell, start, order, dims)
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    nbr = np.empty(offsets[-1], dtype=np.int64)
    nbr_gid = np.empty_like(nbr)
    cells.fill_neighbours(n, x, radius, skin, cell, start, order, dims, gid, offsets, nbr, nbr_gid)
    return offsets, nbr, nbr_gid


@pytest.mark.parametrize("n,box,seed", [(300, 0.012, 1), (2600, 0.03, 2)])  # serial, parallel
def test_neighbour_list_equals_brute_force(n, box, seed):
    x, radius = random_packing(n, box, 0.0004, 0.0012, seed)
    gid = np.random.default_rng(seed).permutation(n).astype(np.int64) * 7 + 3  # arbitrary ids
    skin = 0.0005
    offsets, nbr, nbr_gid = build_list(x, radius, skin, gid)
    ref = cells.brute_force_neighbours(x, radius, skin, gid)
    assert sum(len(r) for r in ref) > n, "the packing must have neighbours"
    for i in range(n):
        row = nbr_gid[offsets[i]:offsets[i + 1]]
        assert list(row) == ref[i]                       # same set, sorted by partner id
        assert np.array_equal(gid[nbr[offsets[i]:offsets[i + 1]]], row)


def test_mirror_points_back():
    x, radius = random_packing(400, 0.02, 0.0005, 0.001, 5)
    gid = np.arange(400, dtype=np.int64)
    offsets, nbr, nbr_gid = build_list(x, radius, 0.0004, gid)
    mirror = np.empty_like(nbr)
    cells.find_mirrors(400, gid, offsets, nbr, nbr_gid, mirror)
    row_of = np.repeat(np.arange(400), np.diff(offsets))
    assert np.array_equal(nbr[mirror], row_of)          # the mirror entry points back at i
    assert np.array_equal(row_of[mirror], nbr)


def test_pair_slots_number_each_pair_once():
    """Both entries of an owned pair share one slot; a ghost partner's entry has its own;
    the slots are 0 .. n_pairs - 1, each taken by exactly one computing entry."""
    x, radius = random_packing(600, 0.02, 0.0005, 0.001, 6)
    gid = np.random.default_rng(6).permutation(600).astype(np.int64) * 3 + 1
    offsets, nbr, nbr_gid = build_list(x, radius, 0.0004, gid)
    n_rows = 500                                  # rows 500 .. 599 play ghosts
    offsets = offsets[:n_rows + 1]
    m = int(offsets[-1])
    slot = np.full(m, -1, dtype=np.int32)
    n_pairs = cells.pair_slots(n_rows, gid, offsets, nbr[:m], nbr_gid[:m], slot)
    row_of = np.repeat(np.arange(n_rows), np.diff(offsets))
    pairs = {}
    for k in range(m):
        i, j = int(row_of[k]), int(nbr[k])
        key = (min(gid[i], gid[j]), max(gid[i], gid[j]), j if j >= n_rows else -1)
        pairs.setdefault(key, set()).add(int(slot[k]))
    assert all(len(s) == 1 for s in pairs.values()), "a pair with two slots"
    used = sorted(next(iter(s)) for s in pairs.values())
    assert used == list(range(n_pairs)), "slots are not 0 .. n_pairs - 1, one per pair"
    assert any(j >= n_rows for j in nbr[:m]) and n_pairs < m, "ghost and owned pairs present"


def test_contact_search_stage_matches_brute_force(tmp_path):
    """The stage (cell re-ordering included) yields the brute-force sets by global id."""
    x, radius = random_packing(2500, 0.03, 0.0004, 0.0012, 9)
    path = tmp_path / "p.csv"
    np.savetxt(path, np.column_stack([x, radius]), delimiter=",", header="x,y,z,radius",
               comments="")
    sim = make_sim(scene_dict(domain={"lo": [0, 0, 0], "hi": [0.03] * 3},
                              neighbour={"skin": 0.0003},
                              particles=[{"file": {"path": str(path), "material": "m"}}]))
    sim.start(1)
    p, nl = sim.state.particles, sim.state.neighbours
    ref = cells.brute_force_neighbours(x, radius, 0.0003, np.arange(2500))
    assert not np.array_equal(p.gid, np.arange(2500)), "rows must have been re-ordered by cell"
    for i in range(2500):
        assert list(nl.nbr_gid[nl.offsets[i]:nl.offsets[i + 1]]) == ref[p.gid[i]]
