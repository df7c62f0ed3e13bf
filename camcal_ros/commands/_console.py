"""Console helpers shared by the CLI subcommands: a progress bar and result tables.

Only the CLI prints; the library never does.
"""

from __future__ import annotations

import sys
import time
from typing import IO


class Progress:
    """A one-line progress bar on stderr (plain lines when stderr is not a terminal).

    Parameters
    ----------
    total : int or None
        Number of steps, or None when unknown (then a counter is shown).
    label : str
        Text before the bar.
    """

    def __init__(self, total: int | None, label: str, stream: IO[str] | None = None, width: int = 30):
        self.total = total
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.count = 0
        self.status = ""
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_draw = 0.0
        self._started = time.monotonic()

    def update(self, n: int = 1, status: str = "") -> None:
        self.count += n
        if status:
            self.status = status
        now = time.monotonic()
        # Redraw at most 10 times a second; on a non-terminal, every 10 % only.
        if self._tty and now - self._last_draw >= 0.1:
            self._draw()
            self._last_draw = now
        elif not self._tty and self.total and self.count * 10 // self.total != (self.count - n) * 10 // self.total:
            self._draw()

    def _draw(self) -> None:
        if self.total:
            frac = min(1.0, self.count / self.total)
            filled = int(round(frac * self.width))
            bar = "#" * filled + "-" * (self.width - filled)
            text = f"{self.label} [{bar}] {self.count}/{self.total}"
        else:
            text = f"{self.label} {self.count}"
        if self.status:
            text += f"  {self.status}"
        if self._tty:
            self.stream.write("\r\033[K" + text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        self._draw()
        if self._tty:
            self.stream.write("\n")
        self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def format_table(rows: list[list[str]], header: list[str]) -> str:
    """Left-aligned plain-text table."""
    widths = [max(len(str(r[i])) for r in [header] + rows) for i in range(len(header))]

    def line(r):
        return "  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip()

    out = [line(header), "  ".join("-" * w for w in widths)]
    out += [line(r) for r in rows]
    return "\n".join(out)
