"""Packed rows, the buffers that migration and the ghost rebuild exchange between ranks of
any kind: ``Particles.pack`` and ``unpack_into`` against the column-at-a-time reference
(``state.pack_columns``, ``unpack_columns``). The layout is a wire format (a GPU rank and a
CPU rank read each other's buffers), so the comparison is bit for bit; integers must travel
as their 64 bits and floats be widened exactly, whatever the fields' shapes."""

import numpy as np
import pytest

from demflow.state import Particles, pack_columns, unpack_columns

LAYOUTS = [{}, {"wall_history": True, "n_walls": 2, "mesh_slots": 3}]


def filled(real, layout, n=300, seed=0):
    p = Particles(n, real=real, **layout)
    rng = np.random.default_rng(seed)
    for k in Particles.MIGRATING:
        a = getattr(p, k)
        # floats spanning many binades; integers past 2**53, where a float cast would round
        a[...] = (rng.standard_normal(a.shape) * 10.0 ** rng.integers(-30, 30, a.shape)
                  if a.dtype.kind == "f" else rng.integers(-2 ** 62, 2 ** 62, a.shape))
    return p


@pytest.mark.parametrize("layout", LAYOUTS, ids=["plain", "walls and mesh"])
@pytest.mark.parametrize("real", [np.float64, np.float32])
@pytest.mark.parametrize("names", [Particles.MIGRATING, Particles.GHOST_FULL],
                         ids=["migrating", "ghost"])
def test_packed_rows_are_the_column_layout_bit_for_bit(real, layout, names):
    p = filled(real, layout)
    rows = np.random.default_rng(1).permutation(p.n_owned)[:120]
    got = p.pack(rows, names)
    want = pack_columns([getattr(p, k)[rows] for k in names], len(rows))
    assert got.shape == want.shape == (120, p.row_width(names))
    assert np.array_equal(got.view(np.int64), want.view(np.int64))


@pytest.mark.parametrize("layout", LAYOUTS, ids=["plain", "walls and mesh"])
@pytest.mark.parametrize("real", [np.float64, np.float32])
def test_unpacked_rows_are_the_column_casts_and_touch_no_other_row(real, layout):
    names = Particles.MIGRATING
    src = filled(real, layout, seed=2)
    buf = src.pack(np.arange(40, 100), names)
    # float64 values that float32 must round: the cast is the reference's, not truncation
    buf[:, 1:4] += 1e-12
    got, want = filled(real, layout, seed=3), filled(real, layout, seed=3)
    got.unpack_into(buf, 17, names)
    arrays = [getattr(want, k) for k in names]
    for arr, part in zip(arrays, unpack_columns(buf, arrays)):
        arr[17:17 + len(buf)] = part
    for k in Particles.per_particle_arrays(got):
        a, b = getattr(got, k), getattr(want, k)
        assert a.shape == b.shape and np.array_equal(a.view(np.uint8), b.view(np.uint8)), k


@pytest.mark.parametrize("real", [np.float64, np.float32])
def test_rows_with_bits_flag_any_set_bit_of_the_contact_state(real):
    """A migration sends the walls' and meshes' contact state only for the rows that have
    one: every bit counts (a -0.0 spring and a tag alone included), a row of zeros none."""
    layout = LAYOUTS[1]
    p = Particles(8, real=real, **layout)
    p.wall_spring[1, 1, 2] = -0.0
    p.mesh_hist[3, 2, 5] = 1e-30
    p.mesh_tag[4, 0] = 1
    p.gid[:] = 99          # a dense field: not asked about
    rows = np.array([7, 1, 2, 3, 4, 0])
    got = p.rows_with_bits(rows, Particles.CONTACT_STATE)
    assert got.tolist() == [False, True, False, True, True, False]
    assert not Particles(3, real=real).rows_with_bits(np.arange(3), Particles.CONTACT_STATE).any()


@pytest.mark.parametrize("real", [np.float64, np.float32])
def test_unpacked_at_rows_equal_unpacked_in_order(real):
    """unpack_at(rows) writes what unpack_into writes at consecutive rows, row by row, and no
    other row."""
    names = Particles.CONTACT_STATE
    src = filled(real, LAYOUTS[1], seed=4)
    buf = src.pack(np.arange(10, 16), names)
    at = np.array([5, 0, 9, 2, 7, 3])
    got, want = filled(real, LAYOUTS[1], seed=5), filled(real, LAYOUTS[1], seed=5)
    got.unpack_at(buf, at, names)
    for t, row in enumerate(at):
        want.unpack_into(buf[t:t + 1], int(row), names)
    for k in Particles.per_particle_arrays(got):
        a, b = getattr(got, k), getattr(want, k)
        assert np.array_equal(a.view(np.uint8), b.view(np.uint8)), k
    assert not np.array_equal(got.mesh_hist, filled(real, LAYOUTS[1], seed=5).mesh_hist)


def test_a_migrating_row_is_its_dense_fields_and_its_contact_state():
    """Migration sends the dense fields of every row and the contact state of some: a field
    in neither would be lost in a migration."""
    dense, sparse = set(Particles.MIGRATING_DENSE), set(Particles.CONTACT_STATE)
    assert dense | sparse == set(Particles.MIGRATING) and not dense & sparse
