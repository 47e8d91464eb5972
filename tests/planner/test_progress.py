"""Progress lines of long stages (issue 19, item 2): silent when short, an estimate when long."""

from __future__ import annotations

import re

from planner.progress import Progress, duration


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def _run(step_seconds: float, total: int = 100, **kw) -> list[str]:
    clock, lines = Clock(), []
    progress = Progress("flow", total, lines.append, unit="pilots", clock=clock, **kw)
    for i in range(1, total + 1):
        clock.now += step_seconds
        progress.update(i)
    progress.close()
    return lines


def test_a_short_stage_prints_nothing():
    assert _run(0.01) == []  # 1 s in all, under the quiet time


def test_a_long_stage_prints_an_estimate_every_few_seconds_and_a_last_line():
    lines = _run(1.0, quiet=3.0, every=10.0)  # 100 s in all
    assert 8 <= len(lines) <= 12, lines
    first = re.match(r"minwarp: flow: (\d+)/100 pilots \((\d+) %\), (.+), about (.+) left$", lines[0])
    assert first, lines[0]
    done = int(first.group(1))
    assert first.group(4) == duration(100.0 - done)  # constant rate: the estimate is exact
    assert lines[-1] == "minwarp: flow: 100/100 pilots in 1 min 40 s"


def test_no_log_no_lines():
    progress = Progress("replay", 10, None)
    progress.update(5)
    progress.close()
    assert progress.estimate() is not None


def test_durations():
    assert duration(4.21) == "4.2 s"
    assert duration(42.4) == "42 s"
    assert duration(3725.0) == "1 h 02 min"
    assert duration(185.0) == "3 min 05 s"
