"""Every run leaves log.txt in its output folder, as LAMMPS leaves log.lammps: the command
line, the versions, the layout and the scene, then everything the run said, thermo lines
included; thermo lines come every output.thermo steps (default: a tenth of the run)."""

import re

import yaml
from click.testing import CliRunner

from demflow.cli import cli
from test_reliability import BED


def run(tmp_path, d, *extra):
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(d))
    res = CliRunner().invoke(cli, ["run", str(tmp_path / "s.yaml"), "--out",
                                   str(tmp_path / "o"), "--quiet", *extra])
    assert res.exit_code == 0, res.output
    return res.output, (tmp_path / "o" / "log.txt").read_text()


def thermo_steps(text):
    return [int(m.group(1).replace(",", "")) for m in
            re.finditer(r"^thermo:\s+([\d,]+)\s", text, flags=re.M)]


def test_a_run_without_output_block_leaves_a_log_with_thermo_lines(tmp_path):
    d = {k: v for k, v in BED.items() if k != "output"}
    out, log = run(tmp_path, d)
    assert "command: " in log and "s.yaml" in log
    assert "versions: demflow" in log and "numba" in log
    assert "layout: 1 rank x" in log
    assert "name: bed" in log                      # the scene itself
    assert thermo_steps(log) == [4, 8, 12, 16, 20, 24, 28, 32, 36, 40]   # a tenth of 40
    assert thermo_steps(out) == thermo_steps(log)
    header = next(line for line in log.splitlines() if "ke_trans/J" in line)
    for column in ("step", "time/s", "ke_rot/J", "contacts", "max_overlap", "particle-steps/s"):
        assert column in header
    assert "done: 40 steps" in log and f"output folder: {tmp_path / 'o'}" in log


def test_thermo_interval_and_the_physics_of_its_columns(tmp_path):
    d = dict(BED, output={"thermo": 15})
    out, log = run(tmp_path, d)
    assert thermo_steps(log) == [15, 30, 40]       # every 15 and the last step
    rows = [line.split() for line in log.splitlines()
            if line.startswith("thermo:") and "ke_trans" not in line]
    step, t, ke = int(rows[-1][1].replace(",", "")), float(rows[-1][2]), float(rows[-1][3])
    assert step == 40 and t == 40 * 2e-5
    assert ke > 0.0 and int(rows[-1][5].replace(",", "")) > 0    # the bed touches


def test_a_resumed_run_appends_to_the_log(tmp_path):
    out, first = run(tmp_path, BED, "--steps", "20")
    res = CliRunner().invoke(cli, ["resume", str(tmp_path / "o" / "ckpt" /
                                                 "step_0000000020.h5"), "--quiet"])
    assert res.exit_code == 0, res.output
    log = (tmp_path / "o" / "log.txt").read_text()
    assert log.startswith(first) and "resumed " in log[len(first):]
    assert 40 in thermo_steps(log[len(first):])
