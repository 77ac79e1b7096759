"""A sweep's progress bar on stderr: trials done of total, failures, elapsed time and ETA.

On a terminal the bar is redrawn in place; otherwise (a log file, a batch job) one line per trial.
The ETA is the mean time per completed trial so far times the trials left.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_WIDTH = 25


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    h, rest = divmod(s, 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"


class SweepProgress:
    """total: trials to run; label: the line's prefix; stream: default stderr. Says at once how many trials
    are to run (the empty bar on a terminal)."""

    def __init__(self, total: int, label: str = "sweep", stream: TextIO | None = None) -> None:
        self.total, self.label = total, label
        self.stream = stream if stream is not None else sys.stderr
        self.done = self.failed = 0
        self.start = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        print(f"\r{self.line()}" if self.tty else f"{label}: {total} trials to run", end="" if self.tty else "\n",
              file=self.stream, flush=True)   # the run has started: its size, before the first trial ends

    def line(self) -> str:
        elapsed = time.perf_counter() - self.start
        frac = self.done / self.total if self.total else 1.0
        eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        bar = "#" * int(BAR_WIDTH * frac)
        failed = f", {self.failed} failed" if self.failed else ""
        eta_text = _clock(eta) if self.done else "?"
        return (f"{self.label} [{bar:<{BAR_WIDTH}}] {self.done}/{self.total} trials{failed}, "
                f"elapsed {_clock(elapsed)}, ETA {eta_text}")

    def update(self, status: str, what: str = "") -> None:
        """One trial finished with status ('ok', 'error', 'timeout'); what: shown on non-terminal lines."""
        self.done += 1
        self.failed += status != "ok"
        if self.tty:
            end = "\n" if self.done >= self.total else ""
            print(f"\r{self.line()}", end=end, file=self.stream, flush=True)
        else:
            suffix = f" — {status}: {what}" if what else ""
            print(f"{self.line()}{suffix}", file=self.stream, flush=True)
