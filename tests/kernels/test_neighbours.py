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


def build_list(x, radius, skin, gid, mass=None):
    """The list of the cell grid; ``mass`` negative marks fixed particles (default: none)."""
    n = x.shape[0]
    mass = np.ones(n) if mass is None else mass
    lo, inv_h, dims = cells.grid_for(x, n, 2 * radius.max() + skin)
    cell = cells.cell_index(n, x, lo, inv_h, dims)
    start, order = cells.bin_by_cell(cell, int(np.prod(dims)))
    counts = cells.count_neighbours(n, x, radius, mass, skin, cell, start, order, dims)
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    nbr = np.empty(offsets[-1], dtype=np.int64)
    nbr_gid = np.empty_like(nbr)
    cells.fill_neighbours(n, x, radius, mass, skin, cell, start, order, dims, gid, offsets, nbr,
                          nbr_gid)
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


def one_pass_list(x, radius, skin, gid, n_rows, room):
    """cells.fill_chunks + compact_chunks over len(room) ranges of the n_rows rows, range c
    given room[c] entries; returns (used, offsets, nbr, nbr_gid, split, n_comp)."""
    n = x.shape[0]
    lo, inv_h, dims = cells.grid_for(x, n, 2 * radius.max() + skin)
    cell = cells.cell_index(n, x, lo, inv_h, dims)
    start, order = cells.bin_by_cell(cell, int(np.prod(dims)))
    room = np.asarray(room, dtype=np.int64)
    cap_end = np.cumsum(room)
    base = cap_end - room
    nbr = np.full(cap_end[-1], -7, dtype=np.int32)
    nbr_gid = np.full(cap_end[-1], -7, dtype=np.int64)
    row_end, split, n_comp = (np.empty(n_rows, dtype=np.int64) for _ in range(3))
    used = cells.fill_chunks(n_rows, len(room), x, radius, np.ones(n), skin, cell, start, order,
                             dims, gid, base, cap_end, nbr, nbr_gid, row_end, split, n_comp)
    if (used < 0).any():
        return used, None, None, None, None, None
    offsets = np.empty(n_rows + 1, dtype=np.int64)
    m = cells.compact_chunks(n_rows, base, used, nbr, nbr_gid, row_end, split, offsets)
    return used, offsets, nbr[:m], nbr_gid[:m], split, n_comp


@pytest.mark.parametrize("n_chunks", [1, 3, 7])
def test_one_pass_fill_equals_counted_fill(n_chunks):
    """Filled in one pass over any number of row ranges, with room to spare, the list, its
    splits and its pair slots are those of the counted fill, entry for entry; a range given
    too little room reports it (-1) instead of writing past it."""
    x, radius = random_packing(600, 0.02, 0.0005, 0.001, 6)
    gid = np.random.default_rng(7).permutation(600).astype(np.int64) * 3 + 1
    skin, n_rows = 0.0004, 500                  # rows 500 .. 599 play ghosts
    offsets, nbr, nbr_gid = build_list(x, radius, skin, gid)
    offsets = offsets[:n_rows + 1]
    m = int(offsets[-1])
    rows_per = np.diff(np.arange(n_chunks + 1) * n_rows // n_chunks)
    room = rows_per * 40 + 3 * np.arange(n_chunks)       # unequal gaps between the ranges
    used, off1, nbr1, gid1, split1, n_comp = one_pass_list(x, radius, skin, gid, n_rows, room)
    assert (used >= 0).all() and used.sum() == m
    assert np.array_equal(off1, offsets)
    assert np.array_equal(nbr1, nbr[:m]) and np.array_equal(gid1, nbr_gid[:m])
    assert np.array_equal(split1, cells.row_splits(n_rows, gid, offsets, nbr_gid[:m]))
    slot_ref = np.empty(m, dtype=np.int32)
    slot = np.empty(m, dtype=np.int32)
    n_ref = cells.pair_slots(n_rows, gid, offsets, nbr[:m], nbr_gid[:m], slot_ref)
    assert cells.slots_from_counts(n_rows, gid, offsets, nbr1, gid1, n_comp, slot) == n_ref
    assert np.array_equal(slot, slot_ref)
    # the last range gets a row less room than it needs
    room[-1] = used[-1] - 1
    used2 = one_pass_list(x, radius, skin, gid, n_rows, room)[0]
    assert used2[-1] == -1 and (used2[:-1] == used[:-1]).all()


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
    # a rebuild after the particles moved is filled in one pass, sized from this list
    stage = sim.pipeline["contact_search"]
    rng = np.random.default_rng(10)
    p.x[:2500] += rng.uniform(-0.0003, 0.0003, size=(2500, 3))
    x_now = np.empty_like(x)
    x_now[p.gid[:2500]] = p.x[:2500]
    before = stage.one_pass_builds
    stage.run(sim.state, sim.ctx)
    assert stage.one_pass_builds == before + 1
    p, nl = sim.state.particles, sim.state.neighbours
    ref = cells.brute_force_neighbours(x_now, radius, 0.0003, np.arange(2500))
    for i in range(2500):
        assert list(nl.nbr_gid[nl.offsets[i]:nl.offsets[i + 1]]) == ref[p.gid[i]]


def test_two_fixed_particles_are_never_neighbours():
    """A third of the particles fixed (negative mass): the list holds exactly the brute-force
    pairs within r_i + r_j + skin of which at most one partner is fixed."""
    x, radius = random_packing(600, 0.015, 0.0004, 0.0012, 5)
    n = x.shape[0]
    fixed = np.random.default_rng(5).random(n) < 1 / 3
    mass = np.where(fixed, -1.0, 1.0)
    skin = 0.0005
    offsets, nbr, _ = build_list(x, radius, skin, np.arange(n, dtype=np.int64), mass)
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    near = (d < radius[:, None] + radius[None] + skin) & ~np.eye(n, dtype=bool)
    want = near & ~(fixed[:, None] & fixed[None])
    got = np.zeros_like(near)
    for i in range(n):
        got[i, nbr[offsets[i]:offsets[i + 1]]] = True
    assert (near & fixed[:, None] & fixed[None]).any(), "fixed pairs must be near each other"
    assert np.array_equal(got, want)
