"""The scripts in examples/ run as shipped and say what they promise."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parent.parent


def run(name, tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "examples" / name), str(tmp_path / "o")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout


def test_bouncing_sphere(tmp_path):
    out = run("bouncing_sphere.py", tmp_path)
    e = float(re.search(r"restitution ([\d.]+) \(scene: ([\d.]+)", out).group(1))
    # the scene's e = 0.6 within 1 %: gravity during the 0.44 ms contact lowers the rebound
    # by g t_c / v = 0.4 %, and the first sample off the floor is up to one step late
    assert abs(e - 0.6) < 0.006, out
    assert (tmp_path / "o" / "ckpt" / "step_0000020000.h5").exists()


def test_shake_a_bed(tmp_path):
    out = run("shake_a_bed.py", tmp_path)
    settled, kicked, after = (float(v) for v in re.search(
        r"settled ([\d.e+-]+) J; kicked ([\d.e+-]+) J; 6000 steps later ([\d.e+-]+) J",
        out).groups())
    assert kicked > 1000 * settled and after < kicked / 100, out
