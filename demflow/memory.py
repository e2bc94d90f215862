"""How much memory there is, and how the process hands memory back to the operating system.

:func:`machine_memory` is the physical memory, or the container's limit where lower (cgroup
v2 ``memory.max``, v1 ``memory.limit_in_bytes``): a scene that cannot fit is refused before
its arrays are allocated.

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
import os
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


def machine_memory() -> int | None:
    """Bytes this process may use at most: physical memory or the cgroup limit, or None."""
    try:
        total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        total = None
    for limit_file in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = open(limit_file).read().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < (total or 2**62):
            total = int(text)
    return total
