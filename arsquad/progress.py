"""A progress line on stderr: redrawn in place on a terminal, printed as lines elsewhere (CI)."""

from __future__ import annotations

import sys


class ProgressLine:
    def __init__(self, total: int, stream=None, width: int = 24) -> None:
        self.total = max(int(total), 1)
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.width = width

    def show(self, done: int, text: str, milestone: bool) -> None:
        """Draw `[###...] text` for `done` of total; off a terminal, only when `milestone`."""
        filled = min(self.width, int(self.width * done / self.total))
        line = f"[{'#' * filled}{'.' * (self.width - filled)}] {text}"
        if self.tty:
            self.stream.write("\r\033[K" + line)
            self.stream.flush()
        elif milestone:
            self.stream.write(line + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
