"""Progress lines with an estimate, for the stages that can run long (pilot flows, the replay).

A :class:`Progress` counts the units of one stage (pilots, samples). It stays silent while the
stage is predicted to end within :data:`QUIET_SECONDS` (short runs and the test suite print
nothing); otherwise it prints one line at most every :data:`EVERY_SECONDS`, then one at the end::

    minwarp: replay: 120/1506 samples (8 %), 14 s, about 2 min 41 s left

Lines go to ``log`` (the commands send ``minwarp: ...`` lines to stderr), so they suit farm logs
and pipes where a carriage-return bar would not. The estimate is elapsed time x remaining units /
done units (a constant rate; the first line comes only after 2 % or :data:`QUIET_SECONDS`).

A caller that shows progress its own way (a bar on a terminal, a render farm's progress lines:
:mod:`tools.farm.report`) wraps the work in :func:`observed`: its callback gets every update as
``(stage, done, total)``, and the lines above are kept or silenced.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

#: a stage predicted to end within this many seconds prints nothing
QUIET_SECONDS = 3.0
#: seconds between two progress lines
EVERY_SECONDS = 10.0


def duration(seconds: float) -> str:
    """``4.2 s``, ``3 min 05 s``, ``1 h 02 min``: a duration for people."""
    seconds = max(0.0, float(seconds))
    if seconds < 60.0:
        return f"{seconds:.1f} s" if seconds < 10.0 else f"{seconds:.0f} s"
    minutes, sec = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes} min {sec:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


_observers: list = []
_lines = [True]


@contextmanager
def observed(callback, lines: bool = True):
    """Within the block, every :class:`Progress` update calls ``callback(stage, done, total)``;
    ``lines=False`` silences the progress lines meanwhile. Blocks nest (innermost ``lines`` wins)."""
    _observers.append(callback)
    _lines.append(bool(lines))
    try:
        yield
    finally:
        _observers.remove(callback)
        _lines.pop()


class Progress:
    """Progress of ``total`` units of ``stage`` (``unit``: their name, plural), reported to ``log``.

    ``update(done)`` after each unit (or batch); ``close()`` at the end prints the final line when
    any line was printed. ``quiet`` / ``every``: seconds (default :data:`QUIET_SECONDS` /
    :data:`EVERY_SECONDS`); ``clock``: seconds (monotonic; a parameter for tests).
    """

    def __init__(self, stage: str, total: int, log=None, unit: str = "steps",
                 quiet: float | None = None, every: float | None = None, clock=time.monotonic):
        self.stage, self.total, self.unit = stage, max(0, int(total)), unit
        self.log = log
        self.quiet = QUIET_SECONDS if quiet is None else float(quiet)
        self.every = EVERY_SECONDS if every is None else float(every)
        self.clock = clock
        self.start = clock()
        self.done = 0
        self.printed = 0
        self._last = self.start

    def estimate(self) -> float | None:
        """Seconds left at the rate so far (None before the first unit)."""
        if self.done <= 0:
            return None
        elapsed = self.clock() - self.start
        return elapsed * (self.total - self.done) / self.done

    def update(self, done: int) -> None:
        self.done = min(int(done), self.total)
        for callback in tuple(_observers):
            callback(self.stage, self.done, self.total)
        if self.log is None or self.done >= self.total or not _lines[-1]:
            return
        now = self.clock()
        elapsed = now - self.start
        left = self.estimate()
        if left is None or (not self.printed and elapsed + left <= self.quiet):
            return
        if not self.printed and self.done < 0.02 * self.total and elapsed < self.quiet:
            return  # too early for an estimate worth printing
        if self.printed and now - self._last < self.every:
            return
        self._last = now
        self.printed += 1
        pct = 100.0 * self.done / self.total if self.total else 100.0
        self.log(f"minwarp: {self.stage}: {self.done}/{self.total} {self.unit} ({pct:.0f} %), "
                 f"{duration(elapsed)}, about {duration(left)} left")

    def close(self) -> None:
        """The closing line (only when progress was shown)."""
        if self.log is not None and self.printed and _lines[-1]:
            self.log(f"minwarp: {self.stage}: {self.done}/{self.total} {self.unit} in "
                     f"{duration(self.clock() - self.start)}")
