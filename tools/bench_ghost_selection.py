"""A GPU rank's ghost selection at a rebuild: on the host (every owned position downloaded,
then a pass over them per box) against on the device (every box's flags in one kernel, one
prefix sum and one compaction there; only the chosen rows' indices cross).

    python tools/bench_ghost_selection.py [--n 1045000] [--shares 0.687,0.0436,...]
                                          [--repeat 5] [--precision float64]
                                          [--out benchmarks/gpu/ghost_selection.md]

The points are those of tools/bench_hetero_hopper.py's fill at random (a cylinder of radius
33 mm, z from 42 to 108 mm), cut along z into slabs of the given shares: the shares of the
weighted hopper run on one GPU rank and six CPU ranks (benchmarks/gpu/hetero_hopper_h100_*:
718,158 particles of 1,045,000 on the GPU rank). The GPU rank owns the largest slab; each
slab's box is the bounds of its points; the halo is the hopper's, 2 r_max + skin = 0.72 mm.
Both ways must choose the same rows in the same order. Each time is the fastest of
``repeat``, after a call that compiles.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, fastest, header  # noqa: E402

SHARES = "0.6872,0.0435,0.0435,0.0434,0.0444,0.0437,0.0943"
HALO = 0.72e-3      # m: 2 r_max + skin of the hopper (r = 0.24 mm, skin 0.24 mm)


def hopper_points(n: int, rng) -> np.ndarray:
    """n points uniform in the hopper's fill: |(x, y)| < 33 mm, 42 mm < z < 108 mm."""
    r = 0.033 * np.sqrt(rng.random(n))
    phi = rng.random(n) * 2 * np.pi
    return np.column_stack([r * np.cos(phi), r * np.sin(phi),
                            0.042 + 0.066 * rng.random(n)])


def slabs(x: np.ndarray, shares) -> list[np.ndarray]:
    """The points cut along z into consecutive slabs of these shares of the count."""
    order = np.argsort(x[:, 2], kind="stable")
    ends = np.round(np.cumsum(shares) / np.sum(shares) * len(x)).astype(int)
    return [x[np.sort(order[a:b])] for a, b in zip(np.r_[0, ends[:-1]], ends)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_045_000)
    ap.add_argument("--shares", default=SHARES)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--precision", default="float64", choices=["float64", "float32"])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "gpu" / "ghost_selection.md"))
    args = ap.parse_args()

    from numba import cuda

    from demflow.device import DeviceRows
    from demflow.parallel.ghosts import _bounds_of, select_ghosts

    shares = [float(s) for s in args.shares.split(",")]
    parts = slabs(hopper_points(args.n, np.random.default_rng(3)), shares)
    rank = int(np.argmax([len(p) for p in parts]))
    mine = np.ascontiguousarray(parts[rank], dtype=args.precision)
    boxes = np.array([_bounds_of(p) for p in parts])
    mirror = SimpleNamespace(cuda=cuda, n_owned=len(mine), arrays={"x": cuda.to_device(mine)})
    rows = DeviceRows(mirror, SimpleNamespace(real=mine.dtype))

    def on_host():
        x = mirror.arrays["x"][:len(mine)].copy_to_host().astype(np.float64, copy=False)
        bounds = boxes.copy()
        bounds[rank] = _bounds_of(x)
        return select_ghosts(x, bounds, rank, HALO)

    def on_device():
        bounds = boxes.copy()
        bounds[rank] = rows.owned_bounds()
        out = rows.select_ghosts(bounds, rank, HALO)
        cuda.synchronize()
        return out

    t_host, want = fastest(on_host, args.repeat)
    t_dev, got = fastest(on_device, args.repeat)
    same = all(np.array_equal(a, b) for a, b in zip(want[0], got[0]))
    chosen = sum(len(s) for s in want[0])
    gpu = getattr(cuda.get_current_device(), "name", "numba's CUDA simulator")
    gpu = gpu.decode() if isinstance(gpu, bytes) else gpu
    lines = ["# A GPU rank's ghost selection at a rebuild: host against device", "",
             header(command_line()), "", f"GPU: {gpu}", "",
             " ".join(__doc__.split("\n\n")[2].split()), "",
             f"{len(mine):,} owned rows ({args.precision}) of {args.n:,}, {len(parts)} boxes, "
             f"{chosen:,} rows chosen to send.", "",
             f"| selection | seconds (fastest of {args.repeat}) |", "|---|---|",
             f"| host: positions downloaded, a pass per box | {t_host:.4f} |",
             f"| device: every box's flags, one prefix sum, one compaction | {t_dev:.4f} |", "",
             f"Device against host: {t_host / t_dev:.1f} times faster. The same rows in the "
             f"same order: {'yes' if same else 'NO'}.", ""]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))
    if not same:
        raise SystemExit("the device chose other rows than the host")


if __name__ == "__main__":
    main()
