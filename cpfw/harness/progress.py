"""Progress of a run: cells done / skipped / failed and the time left.

On a terminal, one line redrawn in place with ``\\r`` (a bar). Anywhere else (``nohup``, a CI log,
a pipe) a full line, newline-terminated, at most once per ``interval`` seconds (default 30) and
once at the end, so a log shows a run's progress while it runs instead of nothing until it ends.
``quiet`` prints nothing. Written here rather than taken from tqdm (not a cpfw dependency).

:func:`summary_line` is the closing line of ``cpfw run`` and ``cpfw reproduce``: cells computed,
skipped (resumed from their files), failed, and the wall time.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping
from typing import TextIO

__all__ = ["Progress", "summary_line", "hms"]

#: Seconds between two progress lines when the stream is not a terminal.
LOG_INTERVAL = 30.0


def hms(seconds: float) -> str:
    """``3723.4`` -> ``'1h02m03s'``; ``65`` -> ``'1m05s'``; ``4.2`` -> ``'4s'``."""
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def summary_line(summary: Mapping, what: str = "") -> str:
    """``'<what>: 48 cells: 40 computed, 8 skipped (resumed), 0 failed; wall 1m05s'``.

    ``summary``: the counts of :data:`cpfw.harness.last_summary` (``total``, ``computed``,
    ``skipped``, ``failed``, ``wall`` in seconds).
    """
    head = f"{what}: " if what else ""
    return (
        f"{head}{summary['total']} cells: {summary['computed']} computed, "
        f"{summary['skipped']} skipped (resumed), {summary['failed']} failed; "
        f"wall {hms(float(summary.get('wall', 0.0)))}"
    )


class Progress:
    """Counts cells and shows ``[####....] 12/48 cells  done 10  skipped 2  failed 0  ETA 1m05s``.

    Parameters
    ----------
    total : int
        Cells of the run.
    quiet : bool
        Print nothing.
    stream : text stream, optional
        Where to print (default stderr). A TTY gets the redrawn bar, anything else a line per
        ``interval`` seconds.
    interval : float
        Seconds between two lines on a stream that is not a TTY (default :data:`LOG_INTERVAL`).
    """

    def __init__(
        self,
        total: int,
        *,
        quiet: bool = False,
        stream: TextIO | None = None,
        width: int = 24,
        interval: float = LOG_INTERVAL,
    ):
        self.total = total
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.enabled = not quiet
        self.width = width
        self.interval = float(interval)
        self.done = self.skipped = self.failed = 0
        self._t0 = time.perf_counter()
        self._last = 0.0 if self.tty else self._t0
        self._logged = -1  # cells counted at the last line written to a log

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
            eta = "ETA " + hms(elapsed / self.done * left)
        elif not left:
            eta = "in " + hms(elapsed)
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
        if self.tty:
            if not force and now - self._last < 0.1 and self.done + self.skipped < self.total:
                return
            self._last = now
            self.stream.write("\r" + self.line())
        else:
            count = self.done + self.skipped
            if count == self._logged or (not force and now - self._last < self.interval):
                return
            self._last, self._logged = now, count
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(force=True)
            if self.tty:
                self.stream.write("\n")
            self.stream.flush()
