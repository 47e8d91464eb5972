"""Progress and status where the user or the farm reads them.

Modes (``--progress``; ``auto`` picks the first that applies):
    ``openjd``   under Open Job Description (``OPENJD_SESSION_WORKING_DIR`` is set: AWS Deadline
                 Cloud, ``openjd run``): ``openjd_progress: P`` lines on stdout (P in [0, 100],
                 the whole task, all its frames) and ``openjd_status: ...`` when a frame starts;
    ``tractor``  under Pixar's Tractor (``TR_ENV_JID`` is set): ``ALF_PROGRESS P%`` lines;
    ``bar``      standard error is a terminal: a tqdm bar per stage;
    ``log``      otherwise: the plain ``minwarp: stage: done/total ...`` lines of
                 :class:`planner.progress.Progress`, with an estimate;
    ``none``     (``-q``) nothing but warnings and errors.

The task's fraction done is ``(frames finished + fraction of this frame) / frames``; a frame's
fraction is that of its stages in order (a verb knows how many progress stages it runs:
:data:`STAGES`), each counted equally, never decreasing. Farm lines are printed when the whole
percentage moves (openjd: by 0.1, tractor: by 1), at most every :data:`EVERY_SECONDS` within a
frame, and whenever a frame starts or the task ends.
"""

from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager

from planner.progress import observed

MODES = ("auto", "bar", "log", "openjd", "tractor", "none")
#: progress stages (:class:`planner.progress.Progress`) per frame of each verb
STAGES = {"ldi": 1, "reference": 1, "flow": 2, "bake": 2, "replay": 1, "render": 3}
#: seconds between two farm progress lines
EVERY_SECONDS = 1.0


def resolve_mode(mode: str, environ=None, stream=None) -> str:
    """The mode ``auto`` stands for in this environment (module doc); other modes unchanged."""
    if mode != "auto":
        return mode
    env = os.environ if environ is None else environ
    if env.get("OPENJD_SESSION_WORKING_DIR"):
        return "openjd"
    if env.get("TR_ENV_JID"):
        return "tractor"
    stream = sys.stderr if stream is None else stream
    return "bar" if getattr(stream, "isatty", lambda: False)() else "log"


class Reporter:
    """Progress of a task of ``n_frames`` frames of ``verb`` in ``mode`` (resolved, module doc).

    ``frame(i, frame)`` when frame i (0-based) starts; :meth:`watch` around the work of one frame;
    ``out`` / ``err``: streams (tests pass their own); ``clock``: seconds, monotonic."""

    def __init__(self, mode: str, verb: str, n_frames: int = 1, out=None, err=None, clock=time.monotonic):
        self.mode, self.verb, self.n_frames = mode, verb, max(1, int(n_frames))
        self.out = sys.stdout if out is None else out
        self.err = sys.stderr if err is None else err
        self.clock = clock
        self.stages = STAGES.get(verb, 1)
        self.index = 0
        self._stage_names: list[str] = []
        self._frame_fraction = 0.0
        self._printed: float | None = None
        self._last_time = -1e9
        self._bar = None

    # -- the task's frames
    def frame(self, index: int, frame) -> None:
        self._close_bar()
        self.index, self._stage_names, self._frame_fraction = int(index), [], 0.0
        if self.mode == "openjd":
            self._line(f"openjd_status: frame {frame:g} ({index + 1}/{self.n_frames})")
        self._report(force=True)

    def finished(self, message: str | None = None) -> None:
        """The task is done: 100 % and, under OpenJD, ``message`` as the final status."""
        self._close_bar()
        self.index, self._frame_fraction = self.n_frames, 0.0
        self._report(force=True)
        if message and self.mode == "openjd":
            self._line(f"openjd_status: {message}")

    def fraction(self) -> float:
        return min(1.0, (self.index + self._frame_fraction) / self.n_frames)

    @contextmanager
    def watch(self):
        """Report the :class:`planner.progress.Progress` updates of the block (module doc)."""
        with observed(self._update, lines=self.mode == "log"):
            try:
                yield self
            finally:
                self._close_bar()

    # -- updates from planner.progress
    def _update(self, stage: str, done: int, total: int) -> None:
        if stage not in self._stage_names:
            self._close_bar()
            self._stage_names.append(stage)
        k = self._stage_names.index(stage)
        part = done / total if total else 1.0
        self._frame_fraction = max(self._frame_fraction, min(1.0, (min(k, self.stages - 1) + part) / self.stages))
        if self.mode == "bar":
            self._bar_update(stage, done, total)
        else:
            self._report()

    def _report(self, force: bool = False) -> None:
        if self.mode not in ("openjd", "tractor"):
            return
        pct = 100.0 * self.fraction()
        step = 0.1 if self.mode == "openjd" else 1.0
        value = round(pct / step) * step
        now = self.clock()
        if self._printed is not None and abs(value - self._printed) < step - 1e-9:
            return
        if not force and value < 100.0 and now - self._last_time < EVERY_SECONDS:
            return
        self._printed, self._last_time = value, now
        self._line(f"openjd_progress: {value:.1f}" if self.mode == "openjd" else f"ALF_PROGRESS {value:.0f}%")

    def _line(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def _bar_update(self, stage: str, done: int, total: int) -> None:
        if self._bar is None:
            from tqdm import tqdm

            prefix = f"frame {self.index + 1}/{self.n_frames} " if self.n_frames > 1 else ""
            self._bar = tqdm(total=total, desc=f"{prefix}{stage}", file=self.err, leave=False,
                             dynamic_ncols=True, mininterval=0.2)
        self._bar.n = done
        self._bar.refresh()

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
