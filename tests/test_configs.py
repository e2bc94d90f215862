"""Every shipped config validates, describes itself and runs a few steps."""

from pathlib import Path

import pytest
from click.testing import CliRunner

from demflow.cli import cli

CONFIGS = sorted((Path(__file__).parent.parent / "configs").glob("*.yaml"))


def test_configs_exist():
    names = {p.name for p in CONFIGS}
    assert {"demo.yaml", "packing1m.yaml", "packing4m.yaml"} <= names


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_config_runs_a_few_steps(path, tmp_path):
    steps = "1" if "4m" in path.stem else "3"
    res = CliRunner().invoke(cli, ["run", str(path), "--steps", steps, "--out", str(tmp_path),
                                   "--quiet"])
    assert res.exit_code == 0, res.output
    assert f"done: {steps} steps" in res.output


def test_reference_packings_have_the_published_sizes():
    from demflow.config import load_scene

    for name, cells in (("packing1m.yaml", (126, 126, 63)), ("packing4m.yaml", (200, 200, 100))):
        scene, _ = load_scene(Path(__file__).parent.parent / "configs" / name)
        lattice = scene.particles[0].lattice
        assert lattice.cells == cells
        assert lattice.region.lo == (0.0, 0.0, 0.0) and lattice.region.hi == (1.0, 1.0, 0.5)
        assert scene.domain.hi == (1.0, 1.0, 1.0) and scene.walls.box
        assert lattice.speed == (0.0, 0.1)
        assert scene.time.dt == 1e-8 and scene.time.steps == 10000


def test_shipped_meshes_are_what_the_script_writes():
    """configs/geometry/*.stl are tools/make_geometry.py's output (float32, as STL stores)."""
    import subprocess
    import sys

    root = Path(__file__).parent.parent
    res = subprocess.run([sys.executable, str(root / "tools" / "make_geometry.py"), "--check"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


def test_hopper_and_drum_have_their_geometry():
    from demflow.config import load_scene

    root = Path(__file__).parent.parent / "configs"
    hopper, _ = load_scene(root / "hopper.yaml")
    assert hopper.walls.meshes[0].file == "geometry/hopper.stl"
    assert (root / hopper.walls.meshes[0].file).is_file()
    drum, _ = load_scene(root / "drum.yaml")
    assert drum.walls.cylinders[0].motion.omega > 0
    assert all(p.motion is not None for p in drum.walls.planes)


def test_chute_is_periodic_on_a_fixed_base():
    from demflow.config import load_scene

    chute, _ = load_scene(Path(__file__).parent.parent / "configs" / "chute.yaml")
    assert chute.domain.periodic == ["x", "y"]
    assert chute.particles[0].fixed and not chute.particles[1].fixed
    assert chute.gravity[0] > 0 and chute.walls.box
