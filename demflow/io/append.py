"""A text document that grows by entries before its closing tags (an XDMF time series, a
ParaView .pvd collection): the closing tags are overwritten by the new entry and written
again after it, so each entry costs the same whatever the count before it. The whole
document is written only at the start (under a temporary name, then renamed)."""

from __future__ import annotations

import os
from pathlib import Path


class AppendableDocument:
    def __init__(self, path: Path, head: str, tail: str):
        self.path = Path(path)
        self.head, self.tail = head, tail.encode()
        self.end = None        # byte offset of the closing tags

    def rewrite(self, body: str) -> None:
        text = (self.head + body).encode()
        tmp = self.path.with_name("." + self.path.name + ".tmp")
        tmp.write_bytes(text + self.tail)
        os.replace(tmp, self.path)
        self.end = len(text)

    def append(self, entry: str) -> None:
        if self.end is None:
            self.rewrite(entry)
            return
        data = entry.encode()
        with open(self.path, "r+b") as fh:
            fh.seek(self.end)
            fh.write(data + self.tail)
            fh.truncate()
        self.end += len(data)
