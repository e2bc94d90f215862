"""``demflow view``: open a recording in rerun's native viewer, or serve the web viewer.

The viewer binds its gRPC port on every interface unless told otherwise, so both modes bind
127.0.0.1 only.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

from .errors import ConfigError
from .io.rerun_log import rerun_executable

GRPC_PORT = 9877


def web_url(port: int, grpc_port: int = GRPC_PORT) -> str:
    return (f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}"
            f"%2Fproxy")


def web_command(recording, port: int, grpc_port: int = GRPC_PORT) -> list[str]:
    return [rerun_executable(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port",
            str(port), "--port", str(grpc_port), str(recording)]


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def view(recording, web: bool = False, port: int = 9090, say=print) -> None:
    recording = Path(recording)
    if web:
        say(f"serving {recording} at {web_url(port)} (Ctrl-C stops)")
        subprocess.run(web_command(recording, port))
        return
    if not has_display():
        raise ConfigError(
            f"no display here (neither DISPLAY nor WAYLAND_DISPLAY is set), so the native "
            f"viewer cannot open. Serve the web viewer instead: demflow view {recording} --web "
            f"(then open the printed URL, through an SSH tunnel of ports {port} and "
            f"{GRPC_PORT} from a remote machine), or copy the file to a machine with a display "
            f"and run: rerun {recording.name}")
    subprocess.run([rerun_executable(), "--bind", "127.0.0.1", str(recording)])
