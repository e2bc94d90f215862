"""The rerun recording: one ``run.rrd`` per run, read back with ``rr.chunk.RrdReader``."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "mpi"))
from mpirun import mpiexec, write_scene  # noqa: E402

BUDGET = 150
SCENE = {
    "name": "rec",
    "domain": {"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.04]},
    "materials": {"m": {"density": 2500.0, "youngs_modulus": 5e6, "poisson_ratio": 0.25}},
    "contact": {"restitution": 0.5, "friction": 0.5},
    "walls": {"box": True},
    "gravity": [0.0, 0.0, -9.81],
    "time": {"dt": 2e-5, "steps": 200},
    "neighbour": {"skin": 0.0005},
    "particles": [{"lattice": {"region": {"lo": [0, 0, 0], "hi": [0.04, 0.04, 0.03]},
                               "cells": [8, 8, 6], "diameter_fraction": 0.95,
                               "speed": [0.2, 0.5], "seed": 3, "material": "m"}}],
    "output": {"rerun": {"every": 20, "points": BUDGET}},
    # repartitions at the period alone (no early imbalance check): a fixed logging schedule
    "parallel": {"repartition": {"period": 50, "first_check": 0}},
}
# the stages whose time is logged per rank (output stages time themselves after logging)
TIMED = ("integrate_first", "rebuild_check", "measure_load", "decide_repartition",
         "ghost_exchange", "contact_forces", "walls", "integrate_final")


def read(path):
    import rerun as rr

    out = {}
    for chunk in rr.chunk.RrdReader(str(path)).stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def rows(batches):
    return sum(b.num_rows for b in batches)


def column(batches, name):
    return [v for b in batches for v in b.column(name).to_pylist()]


@pytest.fixture(scope="module", params=["gather", "merge"])
def two_ranks(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(f"rerun-{request.param}")
    d = json.loads(json.dumps(SCENE))
    d["output"]["rerun"]["ranks"] = request.param
    path = write_scene(tmp / "scene.yaml", d)
    res = mpiexec(2, "run", path, "--out", tmp / "out", "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    return tmp / "out", res.stderr


def test_one_recording_with_the_expected_entities(two_ranks):
    out, _ = two_ranks
    assert sorted(p.name for p in out.glob("*.rrd")) == ["run.rrd"]   # parts merged away
    ents = read(out / "run.rrd")
    for r in (0, 1):
        for k in TIMED:
            assert f"/timing/rank{r}/{k}" in ents, f"no timing of {k} on rank {r}"
        for k in ("balance/load", "balance/weight", "comm/communication", "comm/wait",
                  "counts/owned", "counts/ghosts"):
            assert f"/{k}/rank{r}" in ents
    for k in ("/world/particles", "/world/walls/box", "/balance/lambda",
              "/global/kinetic_energy", "/global/contacts"):
        assert k in ents


def test_points_within_the_budget(two_ranks):
    out, _ = two_ranks
    pts = read(out / "run.rrd")["/world/particles"]
    counts = [len(v) for v in column(pts, "Points3D:positions")]
    # 11 logs (step 0, 20, ..., 200) and the 2 repartitions off that grid (50, 150); in
    # merge mode each rank logs its own share, so a step has one row per rank
    steps = sorted(set(column(pts, "step")))
    assert steps == sorted(set(range(0, 201, 20)) | {50, 150})
    per_step = {}
    for s, c in zip(column(pts, "step"), counts):
        per_step[s] = per_step.get(s, 0) + c
    assert all(0.6 * BUDGET < c <= 1.4 * BUDGET for c in per_step.values()), per_step
    assert len(set(per_step.values())) == 1         # the same particles at every step


def test_one_box_per_rank_per_repartition(two_ranks):
    out, log = two_ranks
    n_rep = int(re.search(r"(\d+) repartitions", log).group(1))
    ents = read(out / "run.rrd")
    for r in (0, 1):
        boxes = ents[f"/world/partitions/rank{r}"]
        assert rows(boxes) == n_rep + 1      # the initial partition and each repartition
        assert column(boxes, "Boxes3D:labels")[0] == [f"rank {r}"]


def test_timing_series_cover_every_log(two_ranks):
    out, _ = two_ranks
    ents = read(out / "run.rrd")
    n_logs = len(set(column(ents["/balance/lambda"], "step")))
    for r in (0, 1):
        for k in TIMED:
            assert rows(ents[f"/timing/rank{r}/{k}"]) == n_logs


def test_plot_writes_the_figures(two_ranks, tmp_path):
    from click.testing import CliRunner

    from demflow.cli import cli

    out, _ = two_ranks
    res = CliRunner().invoke(cli, ["plot", str(out / "run.rrd"), "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    for name in ("load", "weight", "lambda", "communication", "wait", "overview"):
        png = tmp_path / f"{name}.png"
        assert png.exists() and png.read_bytes()[:4] == b"\x89PNG"


def test_plots_label_their_axes_with_units_and_name_the_run(two_ranks, tmp_path, monkeypatch):
    import matplotlib.figure

    from demflow.plots import plot_run

    out, _ = two_ranks
    seen = []
    real = matplotlib.figure.Figure.savefig

    def spy(fig, *a, **k):
        seen.append((fig._suptitle.get_text() if fig._suptitle else "",
                     [ax.get_ylabel() for ax in fig.axes if ax.has_data()]))
        return real(fig, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    plot_run(out / "run.rrd", tmp_path)
    assert len(seen) == 7
    for title, ylabels in seen:
        assert f"run '{SCENE['name']}'" in title and "/" not in title, title
        assert ylabels and all(label.endswith(")") for label in ylabels), ylabels


def test_the_viewers_plots_keep_one_unit_each():
    from demflow.io.rerun_log import blueprint

    views = blueprint(2).root_container.contents[1].contents
    names = {v.name: v.origin for v in views}
    assert names["kinetic energy (J)"] == "/global/kinetic_energy"
    assert names["contacts (1)"] == "/global/contacts"
    assert names["load since the last repartition (s)"] == "/balance/load"
    # every view's name states its one unit
    assert all(n.endswith(("(s)", "(J)", "(1)")) for n in names), names


def test_decimation_is_independent_of_the_rank_count(tmp_path):
    """1 and 3 ranks give the same bits (DESIGN 2.1), so the logged particles must be the same
    set of positions at every step when the subsample depends only on the ids."""
    path = write_scene(tmp_path / "scene.yaml", SCENE)
    got = {}
    for n in (1, 3):
        res = mpiexec(n, "run", path, "--out", tmp_path / f"r{n}", "--quiet")
        assert res.returncode == 0, res.stderr[-3000:]
        pts = read(tmp_path / f"r{n}" / "run.rrd")["/world/particles"]
        by_step = {}
        for s, x in zip(column(pts, "step"), column(pts, "Points3D:positions")):
            by_step.setdefault(s, []).extend(map(tuple, x))
        got[n] = {s: sorted(v) for s, v in by_step.items()}
    # the 3-rank run also logs at its repartitions; compare the common grid of steps
    grid = range(0, 201, 20)
    assert set(grid) <= got[1].keys() and set(grid) <= got[3].keys()
    for s in grid:
        assert got[1][s] == got[3][s], f"step {s}"


def test_keep_mask_is_deterministic_and_near_the_budget():
    from demflow.io.rerun_log import keep_mask

    gid = np.arange(100_000)
    m = keep_mask(gid, gid.size, 20_000)
    assert np.array_equal(m, keep_mask(gid, gid.size, 20_000))
    # a binomial count: 5 standard deviations of sqrt(n p (1 - p)) = 126
    assert abs(int(m.sum()) - 20_000) < 5 * 127
    # the decision of one id never depends on which other ids a rank holds
    assert np.array_equal(keep_mask(gid[::7], gid.size, 20_000), m[::7])
    assert keep_mask(gid, gid.size, gid.size).all()


def run_and_report_rerun_import(scene, out):
    """Run a scene in a fresh interpreter; ("True"|"False": was rerun imported, its stderr)."""
    code = ("import sys; from demflow.cli import cli\n"
            f"try:\n    cli(['run', {str(scene)!r}, '--out', {str(out)!r}, '--quiet'])\n"
            "except SystemExit:\n    pass\n"
            "print('rerun' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    return res.stdout.strip().splitlines()[-1], res.stderr[-2000:]


def test_a_scene_without_rerun_never_imports_it(tmp_path):
    d = json.loads(json.dumps(SCENE))
    d["output"] = {"snapshots": {"every": 100}}
    path = write_scene(tmp_path / "scene.yaml", d)
    imported, log = run_and_report_rerun_import(path, tmp_path / "o")
    assert imported == "False", log


def test_timings_without_a_recording_need_no_rerun(tmp_path):
    """output.rerun.recording: false writes timings.h5 alone, for machines without rerun-sdk."""
    d = json.loads(json.dumps(SCENE))
    d["output"]["rerun"]["recording"] = False
    path = write_scene(tmp_path / "scene.yaml", d)
    out = tmp_path / "o"
    imported, log = run_and_report_rerun_import(path, out)
    assert imported == "False", log
    assert not (out / "run.rrd").exists()
    import h5py

    with h5py.File(out / "timings.h5") as f:
        assert f["step"].shape[0] == 11 and f["load"].shape == (11, 1)


def test_view_without_a_display_says_how_to_view(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from demflow.cli import cli

    rec = tmp_path / "run.rrd"
    rec.write_bytes(b"RRF2" + bytes(60))        # a recording's header: the file is not refused
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    res = CliRunner().invoke(cli, ["view", str(rec)])
    assert res.exit_code == 2
    assert "--web" in res.output and "no display" in res.output
