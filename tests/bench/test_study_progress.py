"""dynmarker-bench study's progress: a bar on a terminal, one line a minute otherwise."""

from __future__ import annotations

import io
import time

from dynmarker.bench.study_progress import StudyProgress


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_without_a_terminal_one_line_a_minute():
    out, clock = io.StringIO(), Clock()
    p = StudyProgress(total=10, skipped=2, workers=2, stream=out, clock=clock, tty=False)
    for i in range(8):
        clock.t += 20.0  # a task every 20 s: a line at most every third task
        p.update(failed=(i == 3), error=(i == 5))
    p.close()
    lines = out.getvalue().splitlines()
    assert lines[0] == "study: 10 tasks, 2 already in the store, 8 to run on 2 workers"
    # 160 s in all: lines at 60 s and 120 s, then the closing one.
    assert len(lines) == 4
    assert lines[1] == "study: 5/10 done  failed 0  errors 0  elapsed 1m00s  ETA 1m40s"
    assert lines[-1] == "study: 10/10 done  failed 1  errors 1  elapsed 2m40s  ETA 0s"
    assert "\r" not in out.getvalue()


def test_on_a_terminal_a_bar_redrawn_in_place():
    out, clock = io.StringIO(), Clock()
    p = StudyProgress(total=4, skipped=0, workers=1, stream=out, clock=clock, tty=True, width=8)
    clock.t += 30.0
    p.update(failed=True, error=False)
    assert out.getvalue().endswith(
        "\r[##......] 1/4 done  failed 1  errors 0  elapsed 30s  ETA 1m30s   "
    )
    clock.t += 30.0
    p.update(failed=False, error=False)
    assert "\r[####....] 2/4 done  failed 1" in out.getvalue()
    assert p.eta_s() == 60.0


def test_the_eta_counts_only_this_invocations_pace():
    clock = Clock()
    p = StudyProgress(90, 80, 2, stream=io.StringIO(), clock=clock, tty=False)
    assert p.eta_s() is None  # nothing run yet: no pace
    clock.t += 10.0
    p.update(failed=False, error=False)
    assert p.eta_s() == 90.0  # 9 left at 10 s each, not 80 done "instantly"


def test_the_closing_line_is_not_repeated():
    out, clock = io.StringIO(), Clock()
    p = StudyProgress(total=1, skipped=0, workers=1, stream=out, clock=clock, tty=False)
    clock.t += 61.0
    p.update(failed=False, error=False)
    p.close()
    assert out.getvalue().splitlines()[1:] == [
        "study: 1/1 done  failed 0  errors 0  elapsed 1m01s  ETA 0s"
    ]


def test_the_minute_line_comes_while_no_task_finishes():
    out, clock = io.StringIO(), Clock()
    p = StudyProgress(total=3, skipped=0, workers=2, stream=out, clock=clock, tty=False)
    clock.t += 30.0
    p.tick()
    assert len(out.getvalue().splitlines()) == 1
    clock.t += 31.0
    p.tick()
    assert out.getvalue().splitlines()[1] == (
        "study: 0/3 done  failed 0  errors 0  elapsed 1m01s  ETA ?"
    )


def test_the_ticking_thread_redraws_the_bar():
    out = io.StringIO()
    p = StudyProgress(total=2, skipped=0, workers=1, stream=out, tty=True, width=4)
    with p.ticking(period_s=0.01):
        deadline = time.monotonic() + 30
        while out.getvalue().count("\r") < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    assert out.getvalue().count("\r[....] 0/2 done") >= 3
