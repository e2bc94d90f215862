"""Checkpoint write and read throughput (MB/s) for the 1M-particle reference packing.

Run under mpiexec with 1 or 2 ranks, from the environment whose h5py is to be measured
(serial h5py: the gathered back end; h5py built with MPI: the collective mpio back end at 2
ranks). Prints one JSON line; ``--report`` merges such lines into benchmarks/io.md.

    mpiexec -n 2 python tools/bench_io.py [--repeat 3] [--dir /tmp]
    python tools/bench_io.py --report results.jsonl
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402


def measure(args):
    from mpi4py import MPI

    from demflow.build import build
    from demflow.config import load_scene
    from demflow.io.checkpoint import backend, read_checkpoint, write_checkpoint

    comm = MPI.COMM_WORLD
    scene, text = load_scene(ROOT / "configs" / "packing1m.yaml")
    sim = build(scene, text, str(ROOT / "configs" / "packing1m.yaml"),
                comm=comm if comm.size > 1 else None)
    sim.start(0)
    path = Path(args.dir) / f"bench_io_{comm.size}.h5"
    writes, reads = [], []
    for _ in range(args.repeat):
        comm.Barrier()
        t0 = time.perf_counter()
        write_checkpoint(path, sim.state, sim.ctx)
        comm.Barrier()
        writes.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        read_checkpoint(path)            # every rank reads the whole file
        comm.Barrier()
        reads.append(time.perf_counter() - t0)
    if comm.rank == 0:
        mb = path.stat().st_size / 1e6
        print(json.dumps({"ranks": comm.size, "backend": backend(sim.ctx), "mb": mb,
                          "write_mb_s": mb / statistics.median(writes),
                          "read_mb_s": mb / statistics.median(reads),
                          "writes": writes, "reads": reads}))
        path.unlink()


def report(lines_file):
    rows = [json.loads(line) for line in Path(lines_file).read_text().splitlines() if line]
    out = ["# Checkpoint I/O: 1,000,188 particles (configs/packing1m.yaml)", "",
           header(command_line()), "",
           "| back end | ranks | file (MB) | write (MB/s, median) | read (MB/s, median) |",
           "|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['backend']} | {r['ranks']} | {r['mb']:.0f} | {r['write_mb_s']:.0f} | "
                   f"{r['read_mb_s']:.0f} |")
    out += ["", "Write: temporary file, fsync, rename. Read: every rank reads and verifies the "
            "whole file (count and id checksum). One local disk; 2 ranks on 2 cores."]
    text = "\n".join(out) + "\n"
    (ROOT / "benchmarks" / "io.md").write_text(text)
    print(text)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dir", default="/tmp")
    ap.add_argument("--report")
    a = ap.parse_args()
    report(a.report) if a.report else measure(a)
