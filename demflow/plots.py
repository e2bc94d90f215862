"""``demflow plot``: the per-rank time series of a run as PNG figures, after the paper's
Figures 2-4: execution time per step, load, weights, imbalance lambda, communication and wait
time of every rank over time (from ``timings.h5``, written beside ``run.rrd``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import ConfigError

# (key, title, y-axis label with its unit)
PANELS = (
    ("step_time", "time per step: kernels + communication + wait", "time per step (s)"),
    ("load", "load: kernel time since the last repartition", "load (s)"),
    ("weight", "RCB weight (the rank's share of the cost)", "weight (1)"),
    ("lambda", "imbalance lambda = (L_max - L_avg) / L_max", "lambda (1)"),
    ("communication", "communication per step", "communication per step (s)"),
    ("wait", "wait per step (collective decisions)", "wait per step (s)"),
)


def read_timings(run) -> dict:
    import h5py

    run = Path(run)
    path = run.parent / "timings.h5" if run.suffix == ".rrd" else run / "timings.h5"
    if not path.exists():
        raise ConfigError(f"{path} does not exist: timings are written by runs whose scene "
                          f"has output.rerun")
    with h5py.File(path, "r") as f:
        data = {k: f[k][...] for k in f if not isinstance(f[k], h5py.Group)}
        data["stage"] = {k: f["stage"][k][...] for k in f["stage"]} if "stage" in f else {}
        data["ranks"] = int(f.attrs["ranks"])
        data["name"] = str(f.attrs.get("scene_name", ""))
    if not data["name"]:
        from .io.run_folder import read_run_file

        owner = read_run_file(path.parent) or {}
        data["name"] = str(owner.get("scene") or path.parent.name)
    return data


def plot_run(run, out_dir=None) -> list[Path]:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise ConfigError("demflow plot needs matplotlib: pip install matplotlib") from exc
    d = read_timings(run)
    run = Path(run)
    out = Path(out_dir) if out_dir else (run.parent if run.suffix == ".rrd" else run) / "plots"
    out.mkdir(parents=True, exist_ok=True)
    step = d["step"]
    step_time = sum(d["stage"].values()) if d["stage"] else np.zeros((len(step), d["ranks"]))
    series = {"step_time": step_time, "load": d.get("load"), "weight": d.get("weight"),
              "lambda": d.get("lambda"), "communication": d.get("communication"),
              "wait": d.get("wait")}
    written = []
    fig_all, axes = plt.subplots(2, 3, figsize=(15, 7.5))
    name = d["name"]
    for ax_all, (key, title, ylabel) in zip(axes.ravel(), PANELS):
        values = series[key]
        if values is None:
            continue
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        for a in (ax, ax_all):
            if values.ndim == 1:
                a.plot(step, values, "k.-")
            else:
                for r in range(values.shape[1]):
                    a.plot(step, values[:, r], ".-", label=f"rank {r}")
                if values.shape[1] <= 10:
                    a.legend(fontsize=7)
            a.set_xlabel("step")
            a.set_ylabel(ylabel)
            a.set_title(title, fontsize=9)
            a.grid(alpha=0.3)
        fig.suptitle(f"run '{name}'", fontsize=10)
        fig.tight_layout()
        path = out / f"{key}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    fig_all.suptitle(f"run '{name}': {d['ranks']} rank{'s' if d['ranks'] > 1 else ''}, "
                     f"steps {int(step[0]) if len(step) else 0}-{int(step[-1]) if len(step) else 0}")
    fig_all.tight_layout()
    path = out / "overview.png"
    fig_all.savefig(path, dpi=100)
    plt.close(fig_all)
    written.append(path)
    return written
