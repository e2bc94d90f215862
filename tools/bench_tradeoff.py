"""The speed/accuracy trade of the demo and impact scenes, and what modelling only what a
scene requires saves: runs ``demflow tradeoff`` on configs/demo.yaml and configs/impact.yaml
and tools/bench_required.py, and writes benchmarks/tradeoff.md with the PNGs beside it.

    python tools/bench_tradeoff.py [--threads N]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402

EXPLAIN = """\
How to read it. Each variant changes one setting of the baseline (dt 0.1 T_R, float64, skin
0.1 diameters, Hertz-Mindlin with history); errors are relative to the reference (dt 0.01
T_R) or, for the impact's restitution, to the analytic value (the input e, attraction not
clipped). The demo's trajectory divergence is ~0.6 diameters for every change, float32 at the
reference dt included: a settling packing is chaotic, so single trajectories are not a
measure of accuracy there; the bed height and packing fraction are, and their differences
below ~1e-3 are the statistical floor of one packing.

What it says. In the packing, dt up to 0.35 T_R changes the bed by less than that floor and
0.5 T_R by 4.5 %; dropping the tangential history changes it by 4 % and the linear law by 1 %
(model error, not discretisation); skin and float32 change cost, not the result. The impact
is the stricter judge: the restitution error is 0.3 % at 0.02 T_R (45 steps per contact),
0.6 % at 0.1 T_R (22 steps), 2.5 % at 0.2 T_R (11 steps) and 12 % at 0.5 T_R (4.5 steps).
`time.dt: auto` therefore takes min(0.15 T_R, t_c / 30): about 1 % or better on impacts,
and the packing's result unchanged, at a quarter of the reference's cost or less.
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int)
    args = ap.parse_args()
    from demflow.tradeoff import tradeoff

    if args.threads:
        import numba

        numba.set_num_threads(args.threads)
    parts = ["# Speed against accuracy: the demo and impact scenes", "",
             header(command_line()), "", EXPLAIN]
    for name in ("impact", "demo"):
        out = ROOT / "out" / f"tradeoff-{name}"
        tradeoff(ROOT / "configs" / f"{name}.yaml", out)
        png = ROOT / "benchmarks" / f"tradeoff_{name}.png"
        shutil.copy(out / "tradeoff.png", png)
        shutil.copy(out / "tradeoff.csv", ROOT / "benchmarks" / f"tradeoff_{name}.csv")
        parts += [f"## {name}", "", (out / "tradeoff.md").read_text(), "",
                  f"![error against cost]({png.name})", ""]
    subprocess.run([sys.executable, str(ROOT / "tools" / "bench_required.py")], check=True)
    req = (ROOT / "benchmarks" / "required.md").read_text()
    parts += ["## Model only what the scene requires (tools/bench_required.py)", "", req]
    (ROOT / "benchmarks" / "tradeoff.md").write_text("\n".join(parts))
    print(f"wrote {ROOT / 'benchmarks' / 'tradeoff.md'}")


if __name__ == "__main__":
    main()
