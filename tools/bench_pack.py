"""Packing and unpacking a migration's rows on a host rank: ``Particles.pack`` and
``unpack_into`` against the column-at-a-time way (``state.pack_columns`` and
``unpack_columns``: each field gathered, converted and joined, or each column copied out,
converted and assigned), on the same rows, which must come out the same to the bit.

    python tools/bench_pack.py [--n 440000] [--repeat 5] [--out benchmarks/pack.md]

Two row layouts: a scene without walls' history or meshes (22 float64 a row) and the
hopper's (82: 18 wall-spring and 42 mesh-history columns), float64 and float32. Half of
``n`` rows, chosen at random, are packed and then unpacked into fresh arrays, as a
migration's arrivals; each time is the fastest of ``repeat`` on one thread.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, fastest, header  # noqa: E402

LAYOUTS = {"plain": {}, "hopper": {"wall_history": True, "n_walls": 6, "mesh_slots": 6}}


def filled(n: int, real, layout: dict, rng):
    from demflow.state import Particles

    p = Particles(n, real=real, **layout)
    for k in Particles.MIGRATING:
        a = getattr(p, k)
        a[...] = (rng.random(a.shape) if a.dtype.kind == "f"
                  else rng.integers(-2 ** 40, 2 ** 40, a.shape))
    return p


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=440_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "pack.md"))
    args = ap.parse_args()

    from demflow.state import Particles, pack_columns, unpack_columns

    names = Particles.MIGRATING
    rng = np.random.default_rng(7)
    rows_out = []
    same = True
    for layout, kw in LAYOUTS.items():
        for real in (np.float64, np.float32):
            p = filled(args.n, real, kw, rng)
            rows = np.sort(rng.permutation(args.n)[: args.n // 2])
            t_pack, packed = fastest(lambda: p.pack(rows, names), args.repeat)
            t_cols, by_cols = fastest(
                lambda: pack_columns([getattr(p, k)[rows] for k in names], len(rows)),
                args.repeat)
            same &= np.array_equal(packed.view(np.int64), by_cols.view(np.int64))

            def unpack_rows():
                q = Particles(args.n, real=real, **kw)
                q.unpack_into(packed, 0, names)
                return q

            def unpack_cols():
                q = Particles(args.n, real=real, **kw)
                arrays = [getattr(q, k) for k in names]
                for arr, part in zip(arrays, unpack_columns(packed, arrays)):
                    arr[:len(rows)] = part
                return q

            t_unpack, a = fastest(unpack_rows, args.repeat)
            t_ucols, b = fastest(unpack_cols, args.repeat)
            same &= all(np.array_equal(getattr(a, k), getattr(b, k)) for k in names)
            rows_out.append(f"| {layout} | {np.dtype(real).name} | {packed.shape[1]} | "
                            f"{len(rows):,} | {t_pack:.4f} | {t_cols:.4f} | {t_unpack:.4f} | "
                            f"{t_ucols:.4f} |")
    lines = ["# A migration's rows packed and unpacked on a host rank", "",
             header(command_line()), "", " ".join(__doc__.split("\n\n")[2].split()), "",
             "| layout | precision | columns | rows | pack (s) | pack by columns (s) | "
             "unpack (s) | unpack by columns (s) |", "|---|---|---|---|---|---|---|---|",
             *rows_out, "", f"The same bits both ways: {'yes' if same else 'NO'}.", ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))
    if not same:
        raise SystemExit("the two ways differ")


if __name__ == "__main__":
    main()
