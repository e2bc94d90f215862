"""Room on the disk before a write.

HDF5 caches its writes, so a disk that fills during one surfaces at a later flush or close,
often while h5py frees the file's objects, and can leave the file and the library in a state
that no further call survives. A checkpoint or a snapshot is therefore written only when the
file system has room for it (its arrays, plus the HDF5 metadata and a margin); otherwise the
run stops with an OutputError before the file is touched, and what was written before stays
valid. Another process filling the disk during the write remains possible, and is reported
as the same error where HDF5 reports it.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from ..errors import OutputError

METADATA_BYTES = 64 * 1024     # groups, attributes, the scene text, B-tree nodes (generous)
MARGIN = 0.25                  # chunking and allocation slack, as a fraction of the data


def needed_bytes(data_bytes: int, extra: int = 0) -> int:
    return int(data_bytes * (1.0 + MARGIN)) + METADATA_BYTES + int(extra)


def free_bytes(folder: Path) -> int:
    folder = Path(folder)
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return shutil.disk_usage(folder).free


def shortfall(folder: Path, data_bytes: int, extra: int = 0) -> str | None:
    """None when the write fits, else the reason in words."""
    need = needed_bytes(data_bytes, extra)
    free = free_bytes(folder)
    if free >= need:
        return None
    return (f"{free / 2**20:.2f} MiB free, {need / 2**20:.2f} MiB needed (the disk is full); "
            f"free some space, or write elsewhere with --out")


def ensure_room(folder: Path, data_bytes: int, what: str, extra: int = 0) -> None:
    reason = shortfall(folder, data_bytes, extra)
    if reason is not None:
        raise OutputError(f"cannot write {what} in '{folder}': {reason}")
