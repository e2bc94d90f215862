"""Model only what the scene requires, measured: frictionless, frictional, and frictional with
rolling resistance versions of the demo scene. For each: the stages the pipeline builds (and
why the others are left out), and the particle-steps/s of the time loop (compilation
excluded), run alternately (A B C A B C ...) and reported as medians with min..max.

    python tools/bench_required.py [--steps 1500] [--repeats 3] [--threads N]

Writes benchmarks/required.md.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
from pathlib import Path

import numba
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchinfo import ROOT, command_line, header  # noqa: E402

from demflow.build import build  # noqa: E402
from demflow.config import parse_scene  # noqa: E402

VERSIONS = {
    "frictionless": {"friction": 0.0, "rolling_friction": 0.0},
    "frictional": {"friction": 0.5, "rolling_friction": 0.0},
    "frictional + rolling resistance": {"friction": 0.5, "rolling_friction": 0.02},
}


def make(name, steps):
    d = yaml.safe_load((ROOT / "configs" / "demo.yaml").read_text())
    d = copy.deepcopy(d)
    d["contact"].update(VERSIONS[name])
    d["time"] = {"rayleigh_fraction": d["time"]["rayleigh_fraction"], "steps": steps}
    d["output"] = {}
    text = yaml.safe_dump(d)
    return build(parse_scene(text, "<bench>"), text, "<bench>", out_dir="/tmp/demflow-required")


def once(name, steps):
    sim = make(name, steps)
    sim.start(steps)
    sim.run(steps)
    loop = sim.ctx.timers.seconds["loop"]
    built = [k for k, (ok, _) in sim.reasons.items() if ok]
    left = {k: why for k, (ok, why) in sim.reasons.items() if not ok}
    extra = f"rotation {'on' if sim.ctx.rotate else 'off'}, history {'on' if sim.ctx.history else 'off'}"
    sim.close()
    return sim.state.particles.n_owned * steps / loop, built, left, extra


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int)
    args = ap.parse_args()
    if args.threads:
        numba.set_num_threads(args.threads)
    for name in VERSIONS:            # compile every variant's kernels first, untimed
        once(name, 5)
    rates = {k: [] for k in VERSIONS}
    info = {}
    for r in range(args.repeats):
        for name in VERSIONS:
            rate, built, left, extra = once(name, args.steps)
            rates[name].append(rate)
            info[name] = (built, left, extra)
            print(f"repeat {r + 1}: {name:<34} {rate:.4g} particle-steps/s", flush=True)
    base = statistics.median(rates["frictional + rolling resistance"])
    lines = ["# Model only what the scene requires", "", header(command_line()), "",
             f"Demo scene (3,072 spheres, {args.steps} steps, {numba.get_num_threads()} "
             f"thread(s)); {args.repeats} alternating repeats.", "",
             "| version | particle-steps/s (median) | min .. max | vs full model | stages built |",
             "|---|---|---|---|---|"]
    for name in VERSIONS:
        built, left, extra = info[name]
        med = statistics.median(rates[name])
        lines.append(f"| {name} | {med:.4g} | {min(rates[name]):.4g} .. {max(rates[name]):.4g} | "
                     f"{med / base:.2f} | {', '.join(built)}; {extra} |")
    lines += ["", "Stages left out, and why:", ""]
    for name in VERSIONS:
        for key, why in info[name][1].items():
            if key in ("history_remap", "walls", "gravity", "contact_forces"):
                lines.append(f"- {name}: `{key}`: {why}")
    out = ROOT / "benchmarks" / "required.md"
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
