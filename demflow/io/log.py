"""``log.txt``: what a run said, kept in its output folder (as LAMMPS keeps ``log.lammps``).

The log opens once the run owns its folder; what was said before is written first. Its head
holds the command line, the versions, the machine and the rank layout, and the scene text;
then every line the run prints (progress bars excepted), thermo lines included. A resumed
run appends to its folder's log. Rank 0 writes it; the other ranks keep nothing.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
from pathlib import Path

from .. import __version__

LOG_FILE = "log.txt"


class RunLog:
    def __init__(self, echo, rank: int = 0):
        self.echo = echo            # prints one line to the console
        self.rank = rank
        self.pending: list[str] = []
        self.fh = None
        self.path = None

    def say(self, text: str) -> None:
        """Print on rank 0 and keep it in the log."""
        if self.rank != 0:
            return
        self.echo(text)
        self.keep(text)

    def keep(self, text: str) -> None:
        if self.rank != 0:
            return
        if self.fh is None:
            self.pending.append(text)
            return
        self.fh.write(text + "\n")
        self.fh.flush()

    def open(self, folder: Path, scene_text: str, layout: str, resumed: bool,
             command: str = "") -> None:
        """Start writing ``folder/log.txt`` (rank 0); an I/O error here is the caller's."""
        if self.rank != 0:
            return
        import numba
        import numpy

        self.path = Path(folder) / LOG_FILE
        flags = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | (os.O_APPEND if resumed
                                                            else os.O_TRUNC)
        self.fh = os.fdopen(os.open(self.path, flags, 0o644), "w", encoding="utf-8")
        now = datetime.datetime.now().isoformat(timespec="seconds")
        head = [("resumed" if resumed else "started") + f" {now} on {platform.node()}",
                "command: " + (command or " ".join(sys.argv)),
                f"versions: demflow {__version__}, Python {platform.python_version()}, numpy "
                f"{numpy.__version__}, numba {numba.__version__}",
                layout, "scene:"]
        head += ["  " + line for line in scene_text.rstrip("\n").splitlines()]
        for line in head + ["-" * 72] + self.pending:
            self.fh.write(line + "\n")
        self.fh.flush()
        self.pending = []

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()
            self.fh = None
