"""Progress of a run on stderr: a bar redrawn in place on a terminal, whole lines in a log.

On a terminal (``stream.isatty()``) each update redraws one line with carriage returns:
``[############............]  50%  t = 0.5000 s  <detail>``. Anywhere else (a
redirected log, CI) an update that reaches another ``LOG_PERCENT`` of the simulated
time prints a line of its own ending in a newline, so a log holds at most
100 / ``LOG_PERCENT`` + 1 lines per run. The fraction done is t / t_end (an adaptive
step makes the step count unknown in advance).
"""

from __future__ import annotations

import sys

BAR = 24  # characters of the bar
LOG_PERCENT = 1  # a log line per this much of the run [%]


class Progress:
    """``update(t, t_end, detail)`` after each chunk, ``close()`` at the end."""

    def __init__(self, stream=None):
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.logged = -1  # the last LOG_PERCENT mark a log line was printed at
        self.drawn = False

    def line(self, t: float, t_end: float, detail: str) -> str:
        """The text of one update (without a line end)."""
        frac = min(max(t / t_end, 0.0), 1.0) if t_end > 0 else 1.0
        head = f"{100 * frac:3.0f}%  t = {t:.4f} s"
        if self.tty:
            filled = round(BAR * frac)
            head = "[" + "#" * filled + "." * (BAR - filled) + "] " + head
        return "  " + head + (f"  {detail}" if detail else "")

    def update(self, t: float, t_end: float, detail: str = "") -> None:
        if self.tty:
            print("\r" + self.line(t, t_end, detail), end="", file=self.stream, flush=True)
            self.drawn = True
            return
        frac = t / t_end if t_end > 0 else 1.0
        mark = int(100 * min(frac, 1.0) + 1e-9) // LOG_PERCENT
        if mark > self.logged:
            self.logged = mark
            print(self.line(t, t_end, detail), file=self.stream, flush=True)

    def close(self) -> None:
        """End the redrawn line on a terminal; nothing in a log."""
        if self.tty and self.drawn:
            print(file=self.stream)
