"""The Python interface (demflow.load / Sim): runs in pieces continue bit for bit, arrays come
and go by particle id, callbacks fire on their steps, changed states restart cleanly, and a
scripted checkpoint resumes from the command line."""

import numpy as np
import pytest
from click.testing import CliRunner

import demflow
from demflow.cli import cli
from demflow.errors import ConfigError
from test_reliability import BED


def test_runs_in_pieces_equal_one_run(tmp_path):
    with demflow.load(BED, out=tmp_path / "a") as one:
        one.run(40)
        whole = one.particles()
    with demflow.load(BED, out=tmp_path / "b") as pieces:
        pieces.run(15).run(0).run(25)
        split = pieces.particles()
        assert pieces.step == 40 and pieces.time == 40 * pieces.dt
    for k in whole:
        assert whole[k].tobytes() == split[k].tobytes(), k
    assert list(whole["id"]) == list(range(one.n))


def test_callbacks_fire_every_n_steps(tmp_path):
    seen = []
    with demflow.load(BED, out=tmp_path / "o") as sim:
        sim.every(7, lambda s: seen.append(s.step)).run(30)
    assert seen == [7, 14, 21, 28]


def test_changed_velocities_take_effect_and_bad_arrays_are_refused(tmp_path):
    free = dict(BED, particles=[{"list": [
        {"position": [0.01, 0.01, 0.02], "radius": 0.002, "velocity": [0.3, 0, 0], "material": "m"},
        {"position": [0.03, 0.03, 0.02], "radius": 0.002, "velocity": [0, 0.2, 0], "material": "m"}]}])
    with demflow.load(free, out=tmp_path / "o") as sim:
        sim.run(5)
        p = sim.particles("v", "mass")
        sim.set(v=np.zeros_like(p["v"]))
        assert sim.totals()["ke_trans"] == 0.0
        sim.run(1)
        # one step from rest under gravity, touching nothing: v = g dt (velocity Verlet)
        v = sim.particles("v")["v"]
        assert np.allclose(v[:, :2], 0.0, atol=0.0)
        assert v[:, 2] == pytest.approx(-9.81 * sim.dt, rel=1e-12)
    with demflow.load(BED, out=tmp_path / "bed") as sim:
        with pytest.raises(ConfigError, match="must be a finite"):
            sim.set(v=np.zeros((3, 3)))
        with pytest.raises(ConfigError, match="cannot be set"):
            sim.set(radius=np.ones(sim.n))
        with pytest.raises(ConfigError, match="inside the domain"):
            sim.set(x=sim.particles("x")["x"] + 1.0)


def test_a_closed_simulation_refuses_more_steps_and_bad_callbacks_are_refused(tmp_path):
    """After close() (or its with block) the output files are final: run, set and
    checkpoint say so instead of writing into closed files; a second close does nothing.
    A callback that is not a function is refused when it is given, not steps later; a
    non-finite array is named as such."""
    with demflow.load(BED, out=tmp_path / "o") as sim:
        with pytest.raises(ConfigError, match="expected a function"):
            sim.every(5, 5)
        v = sim.particles("v")["v"]
        v[0, 0] = np.nan
        with pytest.raises(ConfigError, match="1 non-finite rows"):
            sim.set(v=v)
        sim.run(3)
    step = sim.step
    for call in (lambda: sim.run(1), lambda: sim.set(v=v * 0.0), lambda: sim.checkpoint()):
        with pytest.raises(ConfigError, match="the simulation is closed"):
            call()
    sim.close()
    assert sim.step == step == 3


def test_a_scripted_checkpoint_resumes_from_the_command_line(tmp_path):
    out = tmp_path / "o"
    with demflow.load(BED, out=out) as sim:
        sim.run(20)
        path = sim.checkpoint()
    assert path == out / "ckpt" / "step_0000000020.h5"
    res = CliRunner().invoke(cli, ["resume", str(path), "--steps", "10", "--quiet"])
    assert res.exit_code == 0, res.output
    with demflow.load(BED, out=tmp_path / "ref") as ref:
        ref.run(30)
        want = ref.particles("x")["x"]
    import h5py

    with h5py.File(out / "snapshots.h5") as f:
        last = f["snapshots"]["0000000030"]["x"][()]
    assert last.tobytes() == want.tobytes()
