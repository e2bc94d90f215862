"""A GPU rank's step refresh of its ghosts, piece by piece and without MPI: what the copies
and kernels cost by themselves, against what the run's ghost line books for them.

    python tools/bench_refresh_copies.py [--rows 817550] [--send 11175] [--recv 40000]
                                         [--repeat 500] [--out benchmarks/gpu/refresh_copies.md]

A GPU rank's refresh packs the x, v and omega of the rows it sends (9 float64 a row) on the
device, copies them down, exchanges them, copies the received rows up and puts them in
place (``stages.parallel.GhostExchange._refresh_on_device``). Here the same kernels and
copies run on arrays of the hopper's weighted GPU rank (``rows`` owned rows; ``send`` and
``recv`` ghost rows), each piece timed on its own (the median of ``repeat``, each ended by a
synchronisation), the host buffers page-locked as the stage's are, and pageable for
comparison.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402


def median_time(fn, repeat: int, sync) -> float:
    fn()
    sync()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=817_550)
    ap.add_argument("--send", type=int, default=11_175)
    ap.add_argument("--recv", type=int, default=40_000)
    ap.add_argument("--repeat", type=int, default=500)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "gpu" / "refresh_copies.md"))
    args = ap.parse_args()

    from numba import cuda

    from demflow.kernels import cuda as k

    rng = np.random.default_rng(1)
    n = args.rows + args.recv
    x, v, w = (cuda.to_device(rng.random((n, 3))) for _ in range(3))
    rows = cuda.to_device(np.sort(rng.choice(args.rows, args.send, replace=False)))
    send_dev = cuda.device_array((args.send, 9))
    recv_dev = cuda.device_array((args.recv, 9))
    send_pinned = cuda.pinned_array((args.send, 9))
    recv_pinned = cuda.pinned_array((args.recv, 9))
    recv_pinned[...] = rng.random((args.recv, 9))
    send_pageable = np.empty((args.send, 9))
    recv_pageable = np.array(recv_pinned)
    sync = cuda.synchronize
    ns, nr = args.send, args.recv

    def pack():
        k.pack_ghost_rows[k.blocks(ns), k.THREADS](ns, rows, x, v, w, send_dev)

    def unpack():
        k.unpack_ghost_rows[k.blocks(nr), k.THREADS](nr, args.rows, recv_dev, x, v, w)

    pieces = [
        ("pack kernel", pack),
        ("sent rows down, page-locked", lambda: send_dev.copy_to_host(send_pinned)),
        ("sent rows down, pageable", lambda: send_dev.copy_to_host(send_pageable)),
        ("received rows up, page-locked", lambda: recv_dev.copy_to_device(recv_pinned)),
        ("received rows up, pageable", lambda: recv_dev.copy_to_device(recv_pageable)),
        ("unpack kernel", unpack),
        ("a synchronisation alone", lambda: None),
    ]
    got = [(name, median_time(fn, args.repeat, sync)) for name, fn in pieces]
    whole = median_time(lambda: (pack(), send_dev.copy_to_host(send_pinned),
                                 recv_dev.copy_to_device(recv_pinned), unpack()),
                        args.repeat, sync)
    gpu = getattr(cuda.get_current_device(), "name", "numba's CUDA simulator")
    gpu = gpu.decode() if isinstance(gpu, bytes) else gpu
    lines = ["# A GPU rank's step refresh, piece by piece", "", header(command_line()), "",
             f"GPU: {gpu}", "", " ".join(__doc__.split("\n\n")[2].split()), "",
             f"{args.rows:,} owned rows, {ns:,} rows sent ({ns * 72 / 1e6:.2f} MB), {nr:,} "
             f"received ({nr * 72 / 1e6:.2f} MB).", "",
             f"| piece | ms (median of {args.repeat}) |", "|---|---|"]
    lines += [f"| {name} | {1e3 * t:.3f} |" for name, t in got]
    lines += [f"| the refresh's four (page-locked), one after another | {1e3 * whole:.3f} |", ""]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
