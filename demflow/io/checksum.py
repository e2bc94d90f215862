"""A checksum of an array's bytes that ranks compute on their own slabs and add up.

The array is read as little-endian 32-bit words w_j in row-major order over the whole file
dataset (j counts from the dataset's first row, whichever rank holds that row), and

    C = sum_j w_j (1 + j mod (2^31 - 1))   mod 2^64.

A slab of rows [start, start + n) contributes its own terms, so the ranks of a collective
write add theirs (mod 2^64) and the file gets the checksum of the whole dataset, the same
whatever the number of ranks. Like Fletcher's and Adler's sums it is position-dependent (two
swapped rows change it) and it detects every single flipped bit: a flip changes one w_j by
2^b (b < 32), so C by 2^b (1 + j mod (2^31 - 1)), which is below 2^63 and not zero mod 2^64.
It guards against damage at rest, not against forgery.
"""

from __future__ import annotations

import numpy as np

_P = np.uint64(2**31 - 1)
_MASK = 2**64 - 1
_CHUNK = 1 << 20          # words per pass: bounded temporaries


def words_per_row(arr: np.ndarray) -> int:
    row = arr.dtype.itemsize * int(np.prod(arr.shape[1:], dtype=np.int64))
    if row % 4:
        raise ValueError(f"rows of {row} bytes are not whole 32-bit words")
    return row // 4


def slab_checksum(arr: np.ndarray, start_row: int = 0) -> int:
    """This slab's terms of C for a slab that begins at dataset row ``start_row``."""
    a = np.ascontiguousarray(arr)
    if a.size == 0:
        return 0
    if a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and np.little_endian is False):
        a = a.astype(a.dtype.newbyteorder("<"))
    words = a.reshape(-1).view(np.uint32)
    first = int(start_row) * words_per_row(a)
    total = 0
    for k in range(0, words.shape[0], _CHUNK):
        w = words[k:k + _CHUNK].astype(np.uint64)
        j = np.arange(first + k, first + k + w.shape[0], dtype=np.uint64)
        weight = j % _P + np.uint64(1)
        total = (total + int(np.sum(w * weight, dtype=np.uint64))) & _MASK
    return total


def combine(parts) -> int:
    """The checksum of a dataset from its slabs' terms."""
    return sum(int(p) for p in parts) & _MASK
