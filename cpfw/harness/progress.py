"""A one-line progress bar on a terminal: cells done / skipped / failed and the time left.

Written here rather than taken from tqdm (not a cpfw dependency): it is 40 lines and needs only
``\\r``. It prints nothing when the stream is not a TTY or when ``quiet`` is set.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


class Progress:
    """Counts cells and redraws ``[####....] 12/48 cells  done 10  skipped 2  failed 0  ETA 1m05s``."""

    def __init__(
        self, total: int, *, quiet: bool = False, stream: TextIO | None = None, width: int = 24
    ):
        self.total = total
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = (not quiet) and bool(isatty and isatty())
        self.width = width
        self.done = self.skipped = self.failed = 0
        self._t0 = time.perf_counter()
        self._last = 0.0

    def skip(self, n: int = 1) -> None:
        self.skipped += n
        self._draw()

    def finish_cell(self, failed: bool) -> None:
        self.done += 1
        self.failed += int(failed)
        self._draw()

    def line(self) -> str:
        count = self.done + self.skipped
        frac = count / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        elapsed = time.perf_counter() - self._t0
        left = self.total - count
        if self.done and left:
            eta = "ETA " + _hms(elapsed / self.done * left)
        elif not left:
            eta = "in " + _hms(elapsed)
        else:
            eta = "ETA ?"
        return (
            f"[{'#' * fill}{'.' * (self.width - fill)}] {count}/{self.total} cells  "
            f"done {self.done}  skipped {self.skipped}  failed {self.failed}  {eta}"
        )

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.1 and self.done + self.skipped < self.total:
            return
        self._last = now
        self.stream.write("\r" + self.line())
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()
