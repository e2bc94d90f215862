"""Speed against accuracy, measured: one scene over a grid of settings.

Each variant changes one setting of a baseline (dt 0.1 T_R, float64, skin 0.1 diameters,
Hertz-Mindlin with tangential history) and is compared with the finest setting (dt 0.01 T_R,
otherwise the baseline) or with an analytic result:

* every scene: the centre-of-mass bed height h = 2 <z - z_lo> (m), the packing fraction
  N V_p / (A h) of the domain's floor area A, the final kinetic energy (J), and the trajectory
  divergence: the RMS distance between the final positions of equal ids, in mean diameters;
* a two-particle scene (an impact): the restitution coefficient against the scene's input
  (exact for the damping of Antypov and Elliott, EPL 94 (2011) 50004, when attraction is not
  clipped), the maximum overlap and the contact duration against the finest run, and the
  energy balance E_after / E_before against e^2.

The linear law needs a stiffness: it is chosen so that its contact time pi sqrt(m*/kn) equals
the Hertz contact time of the scene's smallest particles at the expected impact speed, which
makes the two laws comparable (Tsuji et al., Powder Technol. 71 (1992) 239).

Cost is the wall time of the time loop (s; compilation excluded: every variant first runs a
few steps untimed), the price of simulating the scene's interval at that setting; the
particle-steps per second are reported beside it. A run of milliseconds is at the mercy of a
shared machine's noise (two identical sweeps differed 3x in such rates), so each variant is
timed at least ``MIN_REPEATS`` times and until ``MIN_SECONDS`` of timed loop have passed
(at most ``MAX_REPEATS``): the cost is the fastest run, and the spread (slowest / fastest - 1)
is reported beside it. The errors come from the first run (every run gives the same bits). The Pareto front holds the variants that
no other variant beats in both wall time and error.
"""

from __future__ import annotations

import copy
import csv
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .diagnostics import translational_energy

DT_FRACTIONS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.35, 0.5)
SKINS = (0.05, 0.1, 0.2, 0.5)           # diameters
BASELINE_DT = 0.1
REFERENCE_DT = 0.01
MIN_REPEATS = 3
MIN_SECONDS = 1.0          # of timed loop per variant
MAX_REPEATS = 30


@dataclass
class Variant:
    label: str
    factor: str                # which setting this variant changes
    dt_fraction: float = BASELINE_DT
    precision: str = "float64"
    skin: float = 0.1
    law: str = "hertz_mindlin"
    history: bool = True


@dataclass
class Result:
    variant: Variant
    n_particles: int
    steps: int
    dt: float
    wall_s: float
    rate: float
    metrics: dict = field(default_factory=dict)
    errors: dict = field(default_factory=dict)
    stopped: str = ""          # a guard's message, when the run was stopped
    repeats: int = 0           # timed runs of the variant
    spread: float = 0.0        # slowest / fastest - 1 over the timed runs


def grid() -> list[Variant]:
    out = [Variant(f"dt {f} T_R", "dt", dt_fraction=f) for f in DT_FRACTIONS
           if f != REFERENCE_DT]
    out += [Variant(f"float32, dt {f} T_R", "precision", dt_fraction=f, precision="float32")
            for f in (0.01, BASELINE_DT, 0.2)]
    out += [Variant(f"skin {s} d", "skin", skin=s) for s in SKINS if s != 0.1]
    out += [Variant("linear law", "law", law="linear"),
            Variant("no tangential history", "law", history=False)]
    return out


def _variant_scene(base: dict, v: Variant, steps: int | None, diameter: float, kn: float):
    d = copy.deepcopy(base)
    t = {k: val for k, val in d["time"].items() if k in ("steps", "end_time")}
    if steps is not None:
        t = {"steps": steps}
    t["rayleigh_fraction"] = v.dt_fraction
    d["time"] = t
    d["precision"] = v.precision
    d.setdefault("neighbour", {})["skin"] = v.skin * diameter
    c = d.setdefault("contact", {})
    c["law"] = v.law
    if v.law == "linear":
        c["stiffness"] = {"normal": kn}
    else:
        c.pop("stiffness", None)
    c["tangential"] = "history" if v.history else "no_history"
    d["output"] = {}
    d.get("parallel", {}).pop("slow", None)
    return d


def _build(d: dict, out_dir: Path):
    from .build import build
    from .config import parse_scene

    text = yaml.safe_dump(d, sort_keys=False)
    return build(parse_scene(text, "<tradeoff>"), text, "<tradeoff>", out_dir=out_dir)


def _bed(sim) -> dict:
    p = sim.state.particles
    n = p.n_owned
    sc = sim.ctx.scene
    lo, hi = np.asarray(sc.domain.lo), np.asarray(sc.domain.hi)
    z = p.x[:n, 2].astype(np.float64) - lo[2]
    h = 2.0 * float(z.mean())
    area = float((hi[0] - lo[0]) * (hi[1] - lo[1]))
    vol = float((4.0 / 3.0 * math.pi * p.radius[:n].astype(np.float64) ** 3).sum())
    ke = translational_energy(p)
    return {"bed_height_m": h, "packing_fraction": vol / (area * h) if h > 0 else 0.0,
            "kinetic_energy_J": ke}


def _run_impact(sim, steps: int) -> tuple[float, dict]:
    """Step by step, recording the overlap; returns (loop seconds, impact metrics)."""
    st, ctx = sim.state, sim.ctx
    p = st.particles
    order = np.argsort(p.gid[:2])
    a, b = int(order[0]), int(order[1])

    def normal_speed():
        n = p.x[b] - p.x[a]
        n = n / np.linalg.norm(n)
        return float(np.dot(p.v[a] - p.v[b], n))

    u0, e0 = normal_speed(), translational_energy(p)
    max_overlap, touching = 0.0, 0
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.pipeline.step(st, ctx)
        delta = float(p.radius[a] + p.radius[b] - np.linalg.norm(p.x[b] - p.x[a]))
        if delta > 0.0:
            touching += 1
            max_overlap = max(max_overlap, delta)
    wall = time.perf_counter() - t0
    u1, e1 = normal_speed(), translational_energy(p)
    return wall, {"restitution": -u1 / u0 if u0 != 0 else math.nan,
                  "max_overlap_m": max_overlap, "contact_time_s": touching * st.dt,
                  "energy_ratio": e1 / e0 if e0 > 0 else math.nan}


def run_variant(base: dict, v: Variant, out_dir: Path, diameter: float, kn: float,
                impact: bool) -> Result:
    from .errors import PhysicsError

    warm = _build(_variant_scene(base, v, 5, diameter, kn), out_dir)
    warm.run()                              # compiles this variant's kernels, untimed
    warm.close()
    times, res = [], None
    while len(times) < MIN_REPEATS or (sum(times) < MIN_SECONDS and len(times) < MAX_REPEATS):
        sim = _build(_variant_scene(base, v, None, diameter, kn), out_dir)
        n = sim.state.particles.n_owned
        if res is None:
            res = Result(v, n, sim.steps, sim.state.dt, 0.0, 0.0)
        try:
            sim.start(sim.steps)
            if impact:
                wall, m = _run_impact(sim, sim.steps)
            else:
                t0 = time.perf_counter()
                sim.run()
                wall = time.perf_counter() - t0
                m = {}
            if not impact:
                m.update(_bed(sim))
        except PhysicsError as exc:
            res.stopped = str(exc).splitlines()[0]
            return res
        finally:
            sim.close()
        times.append(wall)
        if not res.metrics:
            order = np.argsort(sim.state.particles.gid[:n])
            m["_x"] = sim.state.particles.x[:n][order].astype(np.float64)
            res.metrics = m
    res.wall_s = min(times)
    res.rate = n * sim.steps / res.wall_s
    res.repeats, res.spread = len(times), max(times) / min(times) - 1.0
    return res


def _compare(results: list[Result], ref: Result, diameter: float, restitution: float,
             clipped: bool):
    for r in results:
        if r.stopped:
            continue
        m, e = r.metrics, r.errors
        for key in ("bed_height_m", "packing_fraction"):
            if key in m:
                e[key] = abs(m[key] - ref.metrics[key]) / abs(ref.metrics[key])
        e["divergence_d"] = float(np.sqrt(((m["_x"] - ref.metrics["_x"]) ** 2).sum(axis=1)
                                          .mean())) / diameter
        if "restitution" in m:
            target = ref.metrics["restitution"] if clipped else restitution
            e["restitution"] = abs(m["restitution"] - target) / target
            e["max_overlap_m"] = abs(m["max_overlap_m"] - ref.metrics["max_overlap_m"]) / \
                ref.metrics["max_overlap_m"]
            e["contact_time_s"] = abs(m["contact_time_s"] - ref.metrics["contact_time_s"]) / \
                ref.metrics["contact_time_s"]
            e["energy_balance"] = abs(m["energy_ratio"] - target ** 2) / target ** 2


def pareto(points: list[tuple[float, float]]) -> list[bool]:
    """True for points (cost, error) that no other point beats in both (lower wall time and
    lower error)."""
    out = []
    for i, (ci, ei) in enumerate(points):
        out.append(not any((cj <= ci and ej <= ei and (cj < ci or ej < ei))
                           for j, (cj, ej) in enumerate(points) if j != i))
    return out


def main_error(r: Result) -> str:
    return "restitution" if "restitution" in r.errors else "bed_height_m"


def tradeoff(scene_path: str | Path, out_dir: str | Path, say=print) -> list[Result]:
    """Run the grid on a scene; write tradeoff.csv, tradeoff.md and tradeoff.png to out_dir."""
    from .build import expected_impact_speed, smallest_contact_time
    from .config import load_scene
    from .scenes import generate

    scene, text = load_scene(scene_path)
    base = yaml.safe_load(text)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    init = generate(scene, Path(scene_path).parent, str(scene_path))
    diameter = 2.0 * float(init.radius.mean())
    speed, _ = expected_impact_speed(scene, init)
    t_c, name = smallest_contact_time(scene, init, speed)
    r = float(init.radius.min())
    m_star = 0.5 * scene.materials[name].density * 4.0 / 3.0 * math.pi * r ** 3
    kn = m_star * (math.pi / t_c) ** 2
    impact = init.n == 2
    ref_v = Variant(f"reference: dt {REFERENCE_DT} T_R", "reference", dt_fraction=REFERENCE_DT)
    say(f"tradeoff: {scene_path}, {init.n} particles; reference {ref_v.label}")
    ref = run_variant(base, ref_v, out_dir, diameter, kn, impact)
    if ref.stopped:
        raise RuntimeError(f"the reference run was stopped: {ref.stopped}")
    results = [ref]
    for v in grid():
        res = run_variant(base, v, out_dir, diameter, kn, impact)
        say(f"  {v.label:<28} {res.rate:12.4g} particle-steps/s  (fastest of {res.repeats}, "
            f"spread {100 * res.spread:.0f} %)" + (f"  stopped: {res.stopped}" if res.stopped
                                                    else ""))
        results.append(res)
    _compare(results, ref, diameter, scene.contact.restitution, scene.contact.clip_attraction)
    write_table(results, out_dir / "tradeoff.csv", out_dir / "tradeoff.md", scene_path)
    plot(results, out_dir / "tradeoff.png", str(scene_path))
    say("")
    say((out_dir / "tradeoff.md").read_text().rstrip())
    return results


METRIC_KEYS = ("restitution", "max_overlap_m", "contact_time_s", "energy_balance",
               "bed_height_m", "packing_fraction", "divergence_d")


def write_table(results: list[Result], csv_path: Path, md_path: Path, scene_path) -> None:
    keys = [k for k in METRIC_KEYS if any(k in r.errors for r in results)]
    rows = []
    for r in results:
        v = r.variant
        rows.append([v.label, v.factor, v.dt_fraction, v.precision, v.skin, v.law,
                     "on" if v.history else "off", r.n_particles, r.steps, f"{r.dt:.6g}",
                     f"{r.wall_s:.3g}", f"{r.rate:.4g}", r.repeats, f"{100 * r.spread:.0f}"]
                    + [f"{r.errors[k]:.3g}" if k in r.errors else "" for k in keys]
                    + [r.stopped])
    head = ["variant", "changes", "dt/T_R", "precision", "skin/d", "law", "history",
            "particles", "steps", "dt (s)", "wall (s)", "particle-steps/s", "repeats",
            "spread (%)"] + \
        [f"err {k}" for k in keys] + ["stopped by"]
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        w.writerows(rows)
    main = main_error(results[1]) if len(results) > 1 else ""
    ok = [r for r in results if not r.stopped and main in r.errors
          and r.variant.factor != "reference"]
    front = dict(zip([id(r) for r in ok],
                     pareto([(r.wall_s, r.errors[main]) for r in ok])))
    buf = io.StringIO()
    buf.write(f"Scene `{scene_path}`; errors are relative (divergence in mean diameters); "
              f"Pareto front on `{main}` marked with *; wall time: the fastest of the timed "
              f"runs, spread: slowest / fastest - 1 over them.\n\n")
    buf.write("| " + " | ".join(["", "variant", "particle-steps/s", "wall (s)", "spread"]
                                + [f"err {k}" for k in keys]) + " |\n")
    buf.write("|" + "---|" * (5 + len(keys)) + "\n")
    for r, row in zip(results, rows):
        mark = "*" if front.get(id(r)) else ""
        cells = [mark, row[0], row[11], row[10], f"{row[13]} % ({row[12]} runs)"] + \
            row[14:14 + len(keys)]
        if r.stopped:
            cells[2:] = ["stopped: " + r.stopped] + [""] * (len(cells) - 3)
        buf.write("| " + " | ".join(cells) + " |\n")
    md_path.write_text(buf.getvalue())


def plot(results: list[Result], png: Path, title: str) -> bool:
    try:
        import matplotlib
        import matplotlib.ticker
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        from .errors import ConfigError

        raise ConfigError(f"cannot draw {png}: matplotlib is missing (pip install "
                          f"matplotlib); tradeoff.csv and tradeoff.md are written") from None
    keys = [k for k in METRIC_KEYS if any(k in r.errors for r in results)]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 4.0), squeeze=False)
    colours = {"dt": "tab:blue", "precision": "tab:orange", "skin": "tab:green",
               "law": "tab:red"}
    for ax, k in zip(axes[0], keys):
        # the reference has no error by definition: it is the point the others are measured from
        ok = [r for r in results if k in r.errors and r.variant.factor != "reference"]
        floor = 1e-16
        pts = [(r.wall_s, max(r.errors[k], floor)) for r in ok]
        front = pareto(pts)
        for r, (x, y), f in zip(ok, pts, front):
            ax.scatter(x, y, c=colours[r.variant.factor], s=50 if f else 18,
                       edgecolors="k" if f else "none", zorder=3)
        fx = sorted((x, y) for (x, y), f in zip(pts, front) if f)
        if fx:
            ax.plot(*zip(*fx), "k--", lw=0.8, zorder=2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("wall time of the run (s)")
        ax.set_ylabel(f"relative error: {k}")
        ax.grid(alpha=0.3)
    for f, c in colours.items():
        axes[0][0].scatter([], [], c=c, label=f)
    axes[0][0].legend(fontsize=8, title="varied")
    fig.suptitle(f"{title}: error against the reference (dt {REFERENCE_DT} T_R) and cost "
                 f"(Pareto front: ringed, dashed)")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return True
