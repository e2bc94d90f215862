"""``demflow view``: open a recording in rerun's native viewer, or serve the web viewer.

* Both modes bind 127.0.0.1 only (the viewer binds every interface unless told otherwise).
* The file must be a rerun recording (``RRF`` magic): anything else is refused with status 2
  before the viewer starts (rerun itself says "No importer support" and exits).
* The viewer runs as rerun's own binary (not its Python launcher, which would leave the
  binary running when killed) in a process group of its own that dies with demflow: on
  SIGINT, SIGTERM, any exit of demflow, and, through ``PR_SET_PDEATHSIG``, even a SIGKILL of
  demflow. No viewer process or port outlives ``demflow view``.
* A taken web or gRPC port is detected; the default ports are then replaced by free ones (a
  port given with ``--port`` must be free). A viewer that stops by itself with an error is a
  non-zero exit with its status.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from .errors import ConfigError, DemflowError
from .io.rerun_log import rerun_executable

GRPC_PORT = 9877
WEB_PORT = 9090
RRD_MAGIC = b"RRF"


class ViewerError(DemflowError):
    """The viewer could not serve or stopped with an error (its status, or 1)."""

    exit_status = 1


def web_url(port: int, grpc_port: int = GRPC_PORT) -> str:
    return (f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}"
            f"%2Fproxy")


def web_command(recording, port: int, grpc_port: int = GRPC_PORT) -> list[str]:
    return [rerun_executable(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port",
            str(port), "--port", str(grpc_port), str(recording)]


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_recording(path: Path) -> None:
    if not path.is_file():
        raise ConfigError(f"{path}: no such recording")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if not head.startswith(RRD_MAGIC):
        hint = (" (snapshots.h5 and .xdmf open in ParaView; the recording is run.rrd, "
                "written with output.rerun)" if path.suffix in (".h5", ".xdmf") else "")
        raise ConfigError(f"{path}: not a rerun recording (.rrd){hint}")


def port_is_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def choose_port(port: int, default: int, what: str, say) -> int:
    if port_is_free(port):
        return port
    if port != default:
        raise ViewerError(f"the {what} port {port} is taken on 127.0.0.1; choose another "
                          f"with --port")
    other = free_port()
    say(f"the {what} port {port} is taken; using {other}")
    return other


def _die_with_parent() -> None:
    """In the child, before exec: a group of its own, and SIGTERM when demflow dies."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)          # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _serve(cmd: list[str], wait_for: int | None, say) -> None:
    """Run the viewer until it ends or demflow is stopped; stop its whole group on the way
    out. ``wait_for``: a port that must open while the viewer starts."""
    proc = subprocess.Popen(cmd, start_new_session=True, preexec_fn=_die_with_parent)
    stop = {"signal": None}

    def on_signal(signum, frame):
        stop["signal"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM,
                                                     signal.SIGHUP)}
    try:
        deadline = time.time() + 60
        while proc.poll() is None and stop["signal"] is None:
            if wait_for is not None and time.time() > deadline:
                raise ViewerError(f"the viewer did not open port {wait_for} within 60 s")
            if wait_for is not None and not port_is_free(wait_for):
                wait_for = None          # serving
            time.sleep(0.2)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _stop_group(proc)
    if stop["signal"] is not None:
        raise SystemExit(128 + stop["signal"])
    if proc.returncode != 0:
        err = ViewerError(f"the viewer stopped with status {proc.returncode}")
        err.exit_status = proc.returncode if 0 < proc.returncode < 126 else 1
        raise err


def _stop_group(proc) -> None:
    """SIGTERM to the viewer's process group, then SIGKILL after 5 s; reap the child."""
    for sig, grace in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=grace)
            # the group may hold more than the child: wait until it is gone
            end = time.time() + grace
            while time.time() < end:
                try:
                    os.killpg(proc.pid, 0)
                except ProcessLookupError:
                    return
                time.sleep(0.1)
        except subprocess.TimeoutExpired:
            continue


def view(recording, web: bool = False, port: int = WEB_PORT, say=print) -> None:
    recording = Path(recording)
    check_recording(recording)
    if web:
        port = choose_port(port, WEB_PORT, "web viewer", say)
        grpc = choose_port(GRPC_PORT, GRPC_PORT, "gRPC", say)
        say(f"serving {recording} at {web_url(port, grpc)} (Ctrl-C stops)")
        sys.stdout.flush()
        _serve(web_command(recording, port, grpc), port, say)
        return
    if not has_display():
        raise ConfigError(
            f"no display here (neither DISPLAY nor WAYLAND_DISPLAY is set), so the native "
            f"viewer cannot open. Serve the web viewer instead: demflow view {recording} --web "
            f"(then open the printed URL, through an SSH tunnel of ports {port} and "
            f"{GRPC_PORT} from a remote machine), or copy the file to a machine with a display "
            f"and run: rerun {recording.name}")
    _serve([rerun_executable(), "--bind", "127.0.0.1", str(recording)], None, say)
