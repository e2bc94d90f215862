"""Weighted RCB, migration and ghosts under real mpiexec at 1-4 ranks, and RCB on COMM_SELF."""

import json
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from demflow.parallel.rcb import weighted_rcb
from mpirun import mpi_python

SCRIPTS = Path(__file__).parent / "scripts"


@pytest.fixture(scope="module", params=[1, 2, 3, 4])
def result(request):
    res = mpi_python(request.param, SCRIPTS / "rcb_ghosts.py")
    assert res.returncode == 0, res.stderr[-3000:]
    return request.param, json.loads(res.stdout.strip().splitlines()[-1])


def test_rcb_shares_within_one_percent(result):
    """Each rank's cost is within 1 % of its share (6,000 particles: the cut tolerance is
    1e-3 of the group cost, well inside the 1 % the issue asks)."""
    _, out = result
    for name in ("equal", "given", "random"):
        share, caps = np.array(out[name]["share"]), np.array(out[name]["caps"])
        assert np.all(np.abs(share - caps) <= 0.01 * caps), name


def test_rcb_boxes_tile_the_domain_and_repeat(result):
    _, out = result
    for name in ("equal", "given", "random"):
        assert out[name]["volume"] == pytest.approx(1.0, rel=1e-12)
        assert out[name]["same"] and out[name]["inside"]


def test_migration_preserves_particles_and_history(result):
    _, out = result
    assert all(out["migration"].values()), out["migration"]


def test_ghosts_equal_brute_force(result):
    n, out = result
    assert out["ghosts"]["same_set"] and out["ghosts"]["exact_copies"]
    assert (out["ghosts"]["count"] > 0) == (n > 1)


def test_a_ghost_rebuild_keeps_the_owned_rows_in_place(result):
    """The rebuild after a step: the ghosts of the moved positions (brute force again),
    the owned rows unchanged, and the arrays' storage reused (the first rebuild left room
    for more ghosts)."""
    n, out = result
    again = out["ghosts_again"]
    assert again["same_set"] and again["exact_copies"] and again["owned_kept"], again
    assert again["in_place"], again


def test_no_ghosts_when_one_rank_holds_every_particle(result):
    """Every particle on rank 0 (the others empty, as after ``fastest_alone: take``): the
    exchange is idle on every rank, no ghost is made, and no rank read its positions (on a
    GPU rank a download of the whole column per rebuild)."""
    _, out = result
    alone = out["alone"]
    assert alone["idle"] and alone["ghosts"] == 0 and alone["owned_kept"], alone
    assert alone["reads"] == 0, alone


def test_rcb_on_comm_self_with_lattice_planes():
    """A lattice puts many particles on one plane; the plane is split by id to meet the share."""
    from demflow.scenes.lattice import lattice_packing

    x, _, _ = lattice_packing((0, 0, 0), (1, 1, 0.5), (10, 10, 5), 0.9, (0, 0), 0)
    caps = np.array([0.5, 0.25, 0.25])
    part = weighted_rcb(MPI.COMM_SELF, x, np.ones(len(x)), np.arange(len(x)), caps,
                        (0, 0, 0), (1, 1, 1), parts=3)
    share = np.bincount(part.dest, minlength=3) / len(x)
    assert np.all(np.abs(share - caps) <= 0.01 * caps)


def test_rcb_gives_ranks_of_zero_capacity_nothing():
    """Capacities (0, 1, 0, 0) and (0.5, 0, 0.5, 0): the ranks of zero capacity hold no
    particle, the others their shares (1 % as above), and the boxes still tile the domain
    (the empty ranks' boxes are flat, at a face of their group's box)."""
    from demflow.scenes.lattice import lattice_packing

    x, _, _ = lattice_packing((0, 0, 0), (1, 1, 0.5), (10, 10, 5), 0.9, (0, 0), 0)
    for caps in ([0.0, 1.0, 0.0, 0.0], [0.5, 0.0, 0.5, 0.0]):
        caps = np.array(caps)
        part = weighted_rcb(MPI.COMM_SELF, x, np.ones(len(x)), np.arange(len(x)), caps,
                            (0, 0, 0), (1, 1, 1), parts=4)
        share = np.bincount(part.dest, minlength=4) / len(x)
        assert np.all(share[caps == 0] == 0), (caps, share)
        assert np.all(np.abs(share - caps) <= 0.01 * caps), (caps, share)
        volume = np.prod(part.boxes[:, 1] - part.boxes[:, 0], axis=1)
        assert volume.sum() == pytest.approx(1.0, rel=1e-12) and np.all(volume >= 0)
    with pytest.raises(ValueError):
        weighted_rcb(MPI.COMM_SELF, x, np.ones(len(x)), np.arange(len(x)), np.zeros(4),
                     (0, 0, 0), (1, 1, 1), parts=4)


def test_rcb_is_incremental():
    """A 1 % change of the capacities moves few particles: the cuts move a little, they are
    not drawn anew. 4 parts of a random cloud; at most ~3 % of the particles change rank
    (the moved share of each cut is about the change of its target, 1 % of a part)."""
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, size=(20000, 3))
    caps = np.array([0.25, 0.25, 0.25, 0.25])
    nudged = caps * np.array([1.01, 0.99, 1.0, 1.0])
    a = weighted_rcb(MPI.COMM_SELF, x, np.ones(len(x)), np.arange(len(x)), caps,
                     (0, 0, 0), (1, 1, 1), parts=4)
    b = weighted_rcb(MPI.COMM_SELF, x, np.ones(len(x)), np.arange(len(x)), nudged / nudged.sum(),
                     (0, 0, 0), (1, 1, 1), parts=4)
    moved = np.mean(a.dest != b.dest)
    assert 0 < moved < 0.03


def _cube_cloud(n=20000, seed=5):
    return np.random.default_rng(seed).uniform(0.0, 1.0, size=(n, 3))


def test_rcb_keeps_its_axes_while_a_flow_reshapes_the_cloud():
    """A column as wide as it is tall: the flow makes z the longest extent by 1 % and x, y
    shrink; drawn anew, the first cut turns from x to z and about half the particles change
    rank; with the last partition's axes kept (their extent is 0.98 of the longest, above
    KEEP_AXIS) the cuts stay on their axes and only the particles near them move (the
    slab a cut sweeps as the cloud shrinks by 1 %: about 1 % of the particles each)."""
    x = _cube_cloud()
    caps = np.full(4, 0.25)
    first = weighted_rcb(MPI.COMM_SELF, x, np.ones(len(x)), np.arange(len(x)), caps,
                         (-1, -1, -1), (2, 2, 2), parts=4)
    assert first.axes[(0, 4)] == 0                 # x: the longest by a hair in this cloud
    moved = x * np.array([0.99, 0.99, 1.0])         # z now the longest extent
    anew = weighted_rcb(MPI.COMM_SELF, moved, np.ones(len(x)), np.arange(len(x)), caps,
                        (-1, -1, -1), (2, 2, 2), parts=4)
    kept = weighted_rcb(MPI.COMM_SELF, moved, np.ones(len(x)), np.arange(len(x)), caps,
                        (-1, -1, -1), (2, 2, 2), parts=4, axes=first.axes)
    assert anew.axes[(0, 4)] == 2
    assert kept.axes == first.axes
    assert np.mean(anew.dest != first.dest) > 0.3
    assert np.mean(kept.dest != first.dest) < 0.03


def test_rcb_turns_its_axis_once_the_cloud_is_much_longer_another_way():
    """Kept axes never make flat slabs: once another extent exceeds the kept one by more
    than 1 / KEEP_AXIS (here z grows to 2x), the cut turns to the longest extent."""
    from demflow.parallel.rcb import KEEP_AXIS

    x = _cube_cloud()
    caps = np.full(2, 0.5)
    first = weighted_rcb(MPI.COMM_SELF, x, np.ones(len(x)), np.arange(len(x)), caps,
                         (-1, -1, -1), (3, 3, 3), parts=2)
    axis = first.axes[(0, 2)]
    for stretch, turns in ((0.99 / KEEP_AXIS, False), (1.01 / KEEP_AXIS, True)):
        grown = x.copy()
        grown[:, (axis + 1) % 3] *= stretch
        part = weighted_rcb(MPI.COMM_SELF, grown, np.ones(len(x)), np.arange(len(x)), caps,
                            (-1, -1, -1), (3, 3, 3), parts=2, axes=first.axes)
        assert (part.axes[(0, 2)] != axis) == turns, stretch


def test_point_bounds_are_numpys_extremes():
    """The column-by-column bounds equal numpy's reduction over axis 0, bit for bit, and
    no point gives (+inf, -inf), which every comparison against a box treats as empty."""
    from demflow.parallel.rcb import point_bounds

    x = np.random.default_rng(9).normal(size=(1001, 3))
    lo, hi = point_bounds(x)
    assert lo.tobytes() == x.min(axis=0).tobytes() and hi.tobytes() == x.max(axis=0).tobytes()
    lo, hi = point_bounds(np.zeros((0, 3)))
    assert np.all(lo == np.inf) and np.all(hi == -np.inf)


def test_arrays_shrink_when_a_rank_gives_its_particles_away():
    """A compaction that keeps a prefix works in the arrays' storage while it fits, and the
    arrays are made again at their size where the storage would be far larger than the rows
    (a rank left empty by a repartition does not keep the memory of what it held)."""
    from demflow.state import Particles

    p = Particles(10000)
    p.x[:] = np.arange(30000, dtype=float).reshape(10000, 3)
    p.resize(10000, 2000)                     # room for 2,516 ghosts
    store = p.x
    p.compact(np.arange(9000), 9100)          # a prefix, 9,100 rows: in place
    assert np.shares_memory(store, p.x) and p.n_owned == 9100 and p.n_ghost == 0
    assert np.array_equal(p.x[:9000], np.arange(27000, dtype=float).reshape(9000, 3))
    assert not p.x[9000:].any()
    p.compact(np.arange(0), 0)                # everything given away
    assert p.n_owned == 0 and p.x.shape[0] == 0 and not np.shares_memory(store, p.x)
    assert p.x.base is None or p.x.base.shape[0] == 0
