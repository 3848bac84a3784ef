"""The progress of a whole ``knee fit`` study: one display, designs done / total and time left.

A study evaluates its space-filling sample, then up to the optimiser's budget of designs (docs/
fitting.md); :class:`StudyProgress` counts both against one total, ``len(sample) +
max_evaluations``, which it lowers to what was done when the optimiser stops early.  Designs found
in the store (a resumed study) count as done at once and are left out of the rate behind the time
left.

* On a terminal: one tqdm bar (``knee fit: 12/40 designs [00:31<01:12, ...]``).
* Otherwise (a log file, CI): a plain line ``knee fit: 12/40 designs done (30 %), 0:31 elapsed,
  about 1:12 left`` at the first design, then at most every :data:`LINE_INTERVAL_S` seconds, and
  at the end.
"""
from __future__ import annotations

import sys
import time
from typing import Any, TextIO

#: least time between two plain progress lines, s.
LINE_INTERVAL_S = 10.0
#: prefix of every progress line.
PREFIX = 'knee fit'


def _clock(seconds: float) -> str:
    """``h:mm:ss`` / ``m:ss`` of a duration."""
    s = int(round(max(0.0, seconds)))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f'{h}:{m:02d}:{s:02d}' if h else f'{m}:{s:02d}'


class StudyProgress:
    """Designs done against the study's total, on ``stream`` (see the module docstring).

    ``terminal``: draw a bar (default: whether ``stream`` is a terminal); ``now``: the clock
    (seconds, monotonic)."""

    def __init__(self, total: int, stream: TextIO | None = None, terminal: bool | None = None,
                 interval_s: float = LINE_INTERVAL_S, now: Any = time.monotonic) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.total = int(total)
        self.done = 0
        self.evaluated = 0                     # done by evaluation (the rate behind time left)
        self.interval_s = float(interval_s)
        self._now = now
        self._start = now()
        self._last_line: float | None = None
        self.terminal = self.stream.isatty() if terminal is None else bool(terminal)
        self._bar: Any = None
        if self.terminal:
            from tqdm import tqdm
            self._bar = tqdm(total=self.total, desc=PREFIX, unit='design', file=self.stream,
                             dynamic_ncols=True)

    def time_left_s(self) -> float | None:
        """Seconds left at the rate of the evaluations so far (None before the first)."""
        if self.evaluated == 0:
            return None
        rate = (self._now() - self._start) / self.evaluated
        return rate * max(0, self.total - self.done)

    def line(self) -> str:
        """The plain progress line of now."""
        pct = 100.0 * self.done / self.total if self.total else 100.0
        left = self.time_left_s()
        return (f'{PREFIX}: {self.done}/{self.total} designs done ({pct:.0f} %), '
                f'{_clock(self._now() - self._start)} elapsed'
                + ('' if left is None else f', about {_clock(left)} left'))

    def advance(self, n: int = 1, reused: bool = False) -> None:
        """``n`` more designs done (``reused``: found in the store, not evaluated)."""
        if n <= 0:
            return
        self.done += n
        if not reused:
            self.evaluated += n
        self.total = max(self.total, self.done)
        if self._bar is not None:
            self._bar.total = self.total
            self._bar.update(n)
            return
        now = self._now()
        if self._last_line is None or now - self._last_line >= self.interval_s:
            self._write()

    def _write(self) -> None:
        self._last_line = self._now()
        print(self.line(), file=self.stream, flush=True)

    def finish(self) -> None:
        """The study is over: the total is what was done (the optimiser may stop early)."""
        self.total = self.done
        if self._bar is not None:
            self._bar.total = self.total
            self._bar.refresh()
            self._bar.close()
            self._bar = None
        else:
            self._write()

    def close(self) -> None:
        """Stop the display without declaring the study complete (an error or Ctrl-C)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
