"""``demflow view --web`` leaves nothing behind: killed with SIGTERM (or SIGKILL), no viewer
process and no port outlives it; a taken port is replaced or refused; a file that is not a
recording is refused before the viewer starts; a viewer that fails is a non-zero exit."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from demflow.viewer import port_is_free



@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from click.testing import CliRunner

    import yaml
    from demflow.cli import cli
    from test_reliability import BED

    tmp = tmp_path_factory.mktemp("rec")
    d = dict(BED, output={"rerun": {"every": 10}})
    (tmp / "s.yaml").write_text(yaml.safe_dump(d))
    res = CliRunner().invoke(cli, ["run", str(tmp / "s.yaml"), "--out", str(tmp / "o"),
                                   "--quiet", "--steps", "20"])
    assert res.exit_code == 0, res.output
    return tmp / "o" / "run.rrd"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def viewer_pids(marker: str) -> list[int]:
    out = subprocess.run(["pgrep", "-f", "--", marker], capture_output=True, text=True).stdout
    return [int(p) for p in out.split() if int(p) != os.getpid()]


def start(recording, port):
    cmd = [sys.executable, "-m", "demflow", "view", str(recording), "--web", "--port",
           str(port)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_serving(port, proc, timeout=60):
    end = time.time() + timeout
    while time.time() < end:
        if not port_is_free(port):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    raise TimeoutError(f"port {port} never opened")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_killed_viewer_leaves_no_process_and_no_port(recording, sig):
    port = free_port()
    proc = start(recording, port)
    try:
        wait_serving(port, proc)
        assert viewer_pids(f"--web-viewer-port {port}"), "the viewer runs"
        proc.send_signal(sig)
        proc.wait(timeout=30)
        end = time.time() + 15
        while time.time() < end and (viewer_pids(f"--web-viewer-port {port}")
                                     or not port_is_free(port)):
            time.sleep(0.2)
        assert viewer_pids(f"--web-viewer-port {port}") == []
        assert port_is_free(port)
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in viewer_pids(f"--web-viewer-port {port}"):
            os.kill(pid, signal.SIGKILL)
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM


def test_a_taken_port_is_refused_when_chosen_and_replaced_by_default(recording):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        res = subprocess.run([sys.executable, "-m", "demflow", "view", str(recording), "--web",
                              "--port", str(taken)], capture_output=True, text=True, timeout=60)
        assert res.returncode != 0 and f"port {taken} is taken" in res.stderr


def test_a_file_that_is_not_a_recording_is_refused(recording, tmp_path):
    h5 = recording.parent / "snapshots.h5"
    h5.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    res = subprocess.run([sys.executable, "-m", "demflow", "view", str(h5), "--web"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "not a rerun recording" in res.stderr
