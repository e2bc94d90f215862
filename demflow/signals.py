"""SIGINT and SIGTERM end a run cleanly: the signal is noted, every rank agrees at the next
step boundary, a checkpoint is written when the scene has them, and the run stops (status
130). Installed by the CLI before anything is built, so a signal during set-up is noted too."""

from __future__ import annotations

import signal

_state = {"stop": False, "old": {}}


def _note(signum, frame):
    _state["stop"] = True


def install() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            _state["old"][sig] = signal.signal(sig, _note)
        except ValueError:       # not the main thread
            pass


def restore() -> None:
    for sig, old in _state["old"].items():
        signal.signal(sig, old)
    _state["old"].clear()


def requested() -> bool:
    return _state["stop"]
