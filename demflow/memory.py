"""How the process hands memory back to the operating system.

glibc's malloc serves a block below its mmap threshold from the heap, and raises that
threshold (up to 32 MiB) each time a larger mmapped block is freed. A run's big arrays (the
neighbour list, the springs: a few MiB to tens of MiB each) are reallocated at every list
build, so after the first build they land on the heap, where freed blocks are kept and
fragmented: the resident memory of a dense 256k-particle bed grew from 383 to 451 MB over
100 steps with 3 builds. A fixed threshold sends every block from 1 MiB up to mmap, which
returns it on free: the same run then stays at 378 MB. The cost is the first touch of each
new block's pages (~15 ms per 66 MB at a build); per-step work allocates nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_MMAP_THRESHOLD = -3    # mallopt parameter (glibc malloc.h)
THRESHOLD = 1 << 20      # bytes


def return_large_blocks() -> bool:
    """Fix glibc's mmap threshold at 1 MiB; False where the C library is not glibc."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    return bool(mallopt(M_MMAP_THRESHOLD, THRESHOLD))
