"""The README as a user types it: CI runs exactly its test command, and every command of its
code blocks runs as typed, in order, from a copy of the repository's configs (after the
quick start's demo run), each ending as the README says. Commands that need what CI lacks are
run too and must fail with their clear message: the native viewer (no display), a GPU run
(no GPU), and the system's Open MPI launcher (the venv's mpi4py is the MPICH wheel), where
it is installed."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
README = (ROOT / "README.md").read_text()


def test_ci_runs_the_readme_test_command():
    commands = [line for line in README.splitlines()
                if line.startswith("python3 -m venv") and "pytest" in line]
    assert len(commands) == 1, "the README has one test command"
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert commands[0] in ci
    assert "demflow run configs/demo.yaml" in README


def readme_commands():
    """The commands of the README's code blocks that start with the venv's programs (the
    synopsis lines with [options] excepted), joined over backslash continuations."""
    blocks, current = [], None
    for line in README.splitlines():
        if line.startswith("```"):
            if current is None:
                current = [] if line.strip() in ("```", "```sh", "```bash") else "skip"
            else:
                if current != "skip":
                    blocks.append("\n".join(current))
                current = None
            continue
        if current is not None and current != "skip":
            current.append(line)
    out = []
    for block in blocks:
        for line in block.replace("\\\n", " ").splitlines():
            cmd = line.split("  #")[0].strip()
            if ".venv/bin/" in cmd and "[" not in cmd and not cmd.startswith("python3 -m venv"):
                out.append(cmd)
    return out


def test_the_readme_names_the_commands_this_test_runs():
    cmds = readme_commands()
    assert len(cmds) >= 12, cmds
    assert all("demflow" in c or "pip" in c for c in cmds)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A user's checkout: the configs, the venv (linked), and the quick start's demo run."""
    work = tmp_path_factory.mktemp("readme")
    shutil.copytree(ROOT / "configs", work / "configs")
    (work / ".venv").symlink_to(Path(sys.executable).parent.parent)
    res = subprocess.run(".venv/bin/demflow run configs/demo.yaml", shell=True, cwd=work,
                         capture_output=True, text=True, timeout=600, env=_env())
    assert res.returncode == 0, res.stderr[-3000:]
    return work


def _env(**extra):
    sys.path.insert(0, str(ROOT / "tests" / "mpi"))
    from mpirun import env

    e = env(**extra)
    e.pop("DISPLAY", None)
    e.pop("WAYLAND_DISPLAY", None)
    return e


def _has_gpu() -> bool:
    try:
        from numba import cuda

        return cuda.is_available()
    except Exception:      # noqa: BLE001 - no numba-cuda, no driver: no GPU
        return False


def test_every_readme_command_runs_as_typed(workdir):
    done = []
    for cmd in readme_commands():
        if "pip " in cmd or cmd.startswith("MPICC="):
            continue          # installs: the quick start and CI's second environment test them
        env = _env()
        expect = 0
        if "mpirun" in cmd and not cmd.startswith(".venv/bin/"):
            launcher = shutil.which("mpirun", path=env.get("PATH"))
            if launcher is None:
                continue
            venv = str(Path(sys.executable).parent)
            # the system's Open MPI with the venv's MPICH wheel: refused, with the ways out
            expect = 0 if launcher.startswith(venv) else 2
        if "--device" in cmd and not _has_gpu():
            if "auto" in cmd:
                continue      # without a GPU: the full 1M-particle run on the CPUs, hours here
            expect = "no GPU"
        if cmd.endswith("run.rrd") and "--web" not in cmd:
            expect = 2        # no display here: the native viewer says so
        if "--web" in cmd:
            _web(cmd, workdir, env)
            done.append(cmd)
            continue
        res = subprocess.run(cmd, shell=True, cwd=workdir, capture_output=True, text=True,
                             timeout=900, env=env)
        if expect == "no GPU":
            assert res.returncode != 0 and "Traceback" not in res.stderr, res.stderr[-2000:]
            assert "GPU" in res.stderr or "CUDA" in res.stderr, res.stderr[-2000:]
        else:
            assert res.returncode == expect, f"{cmd}\n{res.stderr[-3000:]}"
            assert "Traceback" not in res.stderr, res.stderr[-3000:]
        if expect == 2 and "mpirun" in cmd:
            assert "started by Open MPI" in res.stderr and ".venv/bin/mpiexec" in res.stderr
        if expect == 2 and cmd.endswith("run.rrd"):
            assert "no display" in res.stderr
        done.append(cmd)
    assert any("mpiexec" in c for c in done) and any("resume" in c for c in done)
    assert (workdir / "out" / "demo" / "plots" / "overview.png").exists()
    assert (workdir / "out" / "tradeoff" / "tradeoff.md").exists()


def _web(cmd, workdir, env):
    """The web viewer serves and prints its URL; SIGTERM ends it and everything it started."""
    proc = subprocess.Popen(cmd, shell=True, cwd=workdir, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        time.sleep(8)
        assert proc.poll() is None, proc.communicate()
        os.killpg(proc.pid, signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "http://127.0.0.1:" in err, err
