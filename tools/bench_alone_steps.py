"""Steps alone against steps together, on real ranks of this machine: a flowing scene (spheres
sliding down an incline and out through an open face) where ``fastest_alone: take`` gives
rank 0 every particle at step 5 (ranks 1 and 2 are slowed 20x by the sleeping test aid, so
the mix is far slower than rank 0 alone), run with the steps alone (the default) and with
``alone_steps: false``, and started on rank 0 alone (``parallel.weights: [1, 0, 0]``: no
steps in the mix, no move), beside the same scene on one rank: the fastest rank alone. The
runs alternate, ``--repeat`` times; each prints its particle-steps/s.

    python tools/bench_alone_steps.py [--ranks 3] [--cells 30] [--steps 2000] [--repeat 3]

The whole run's loop (the 5 steps in the mix and the move included) is compared with the one
rank's, and the final states of all runs are checked to be the same bits.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import h5py
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_gpu import demflow, parse  # noqa: E402
from benchinfo import ROOT, command_line, header  # noqa: E402

# spheres of 2 mm (0.9 of a 2.2 mm lattice) above an incline down to the open x-hi face and
# an outlet region at the bottom: the load drains while the run goes
SCENE = {
    "name": "alone-drain",
    "domain": {"lo": [0.0, 0.0, 0.0], "hi": [0.066, 0.04, 0.06]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.5, "friction": 0.5},
    "walls": {"box": True, "planes": [{"point": [0.0, 0.0, 0.025],
                                       "normal": [0.35, 0.0, 1.0]}]},
    "gravity": [0.0, 0.0, -9.81],
    "time": {"dt": 2e-5, "steps": 2000},
    "neighbour": {"skin": 0.0004},
    "outlets": {"faces": ["x-hi"],
                "regions": [{"box": {"lo": [0.0, 0.0, 0.0], "hi": [0.066, 0.04, 0.004]}}]},
    "output": {"snapshots": {"every": 100_000}, "thermo": 500},
}


def scene(work: Path, cells: int, steps: int, ranks: int, alone: bool | str | None) -> Path:
    """The scene file: ``cells`` x (cells*0.6) x (cells*0.5) lattice spheres; ``alone``
    None for one rank, else the take with steps alone (True) or together (False), or
    "started": rank 0 given every particle by the first partition."""
    d = copy.deepcopy(SCENE)
    d["time"]["steps"] = steps
    spacing = 0.066 / cells
    d["particles"] = [{"lattice": {
        "region": {"lo": [0.0, 0.0, 0.03], "hi": [0.066, 0.04, 0.06]},
        "cells": [cells, int(0.04 / spacing), int(0.03 / spacing)],
        "diameter_fraction": 0.9, "speed": [0.2, 0.5], "seed": 3, "material": "m"}}]
    name = {None: "one", True: "alone", False: "together", "started": "started"}[alone]
    if alone is not None:
        d["parallel"] = {"repartition": {"period": 0, "fastest_alone": "take",
                                         "alone_steps": alone is not False},
                         "slow": {r: 20.0 for r in range(1, ranks)}}
    if alone == "started":
        d["parallel"]["weights"] = [1] + [0] * (ranks - 1)
    path = work / f"{name}.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def final_state(run_dir: Path) -> bytes:
    with h5py.File(run_dir / "snapshots.h5") as f:
        g = f["snapshots"][sorted(f["snapshots"])[-1]]
        return b"".join(np.asarray(g[k][:]).tobytes() for k in ("id", "x", "v", "omega"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranks", type=int, default=3)
    ap.add_argument("--cells", type=int, default=30)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--work", default="/tmp/demflow-bench-alone")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "alone_steps.md"))
    args = ap.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    kinds = {"one rank": (None, None), "steps alone": (True, args.ranks),
             "steps together": (False, args.ranks), "started alone": ("started", args.ranks)}
    runs = {k: [] for k in kinds}
    states = set()
    for i in range(args.repeat):
        for kind, (alone, ranks) in kinds.items():
            path = scene(work, args.cells, args.steps, args.ranks, alone)
            out = work / f"{path.stem}-{i}"
            res = parse(demflow(["run", path, "--quiet", "--overwrite", "--out", out],
                                {"NUMBA_NUM_THREADS": "1"}, ranks=ranks))
            if ranks:
                bal = json.loads((out / "balance.json").read_text())
                res["alone_steps"] = bal["alone_steps"]["steps"]
                res["taken_at"] = (bal["fastest_alone"] or {}).get("step")
            runs[kind].append(res)
            states.add(final_state(out))
            print(f"{kind} #{i + 1}: {res['rate']:.4g} particle-steps/s, loop "
                  f"{res['seconds']:.3f} s", flush=True)
    if len(states) != 1:
        raise SystemExit(f"the runs ended in {len(states)} different states")
    one = np.mean([r["seconds"] for r in runs["one rank"]])
    lines = ["# Steps alone against steps together", "", header(command_line()), "",
             " ".join(__doc__.split("\n\n")[0].split()), "",
             f"Every run ended in the same state, to the bit. {args.ranks} ranks where "
             "several; 1 thread each.", "",
             "| run | loop (s), each | particle-steps/s, each | against one rank (mean loop) "
             "| taken at step | steps alone |", "|---|---|---|---|---|---|"]
    for kind, rs in runs.items():
        mean = np.mean([r["seconds"] for r in rs])
        loops = ", ".join("%.3f" % r["seconds"] for r in rs)
        rates = ", ".join("%.3g" % r["rate"] for r in rs)
        lines.append(f"| {kind} | {loops} | {rates} | {one / mean:.2f} | "
                     f"{rs[0].get('taken_at') or '-'} | {rs[0].get('alone_steps', '-')} |")
    text = "\n".join(lines) + "\n"
    print(text)
    Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
