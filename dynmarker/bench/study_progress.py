"""A study's progress on stderr: a bar on a terminal, one line a minute otherwise.

Shown: tasks done (those found in the store count as done) of the total, failed
landings (no success within the radius), task errors, and the ETA from this
invocation's own pace. ``clock`` is an argument so the tests can drive it.

``update`` is called as each task finishes; ``tick`` whenever time passes (the
study runs :meth:`StudyProgress.ticking`, a thread calling it every second), so
the bar's clock moves and the minute's line comes even while no task finishes
(one landing may take minutes on a loaded machine).
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterator


def _duration(s: float | None) -> str:
    if s is None:
        return "?"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{sec:02d}s" if m else f"{sec}s")


class StudyProgress:
    def __init__(
        self,
        total: int,
        skipped: int,
        workers: int,
        stream=None,
        clock: Callable[[], float] = time.monotonic,
        tty: bool | None = None,
        line_period_s: float = 60.0,
        width: int = 30,
    ):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.clock = clock
        self.total = total
        self.skipped = skipped
        self.workers = workers
        self.done = skipped
        self.failed = 0
        self.errors = 0
        self.line_period_s = line_period_s
        self.width = width
        self._last_text = ""
        self._lock = threading.Lock()
        self.t0 = clock()
        self._last_line = self.t0
        self._write(
            f"study: {total} tasks, {skipped} already in the store, {total - skipped} to run"
            f" on {workers} worker{'s' if workers != 1 else ''}",
            newline=True,
        )

    def eta_s(self) -> float | None:
        ran = self.done - self.skipped
        if ran <= 0:
            return None
        return (self.clock() - self.t0) / ran * (self.total - self.done)

    def text(self) -> str:
        return (
            f"{self.done}/{self.total} done  failed {self.failed}  errors {self.errors}  "
            f"elapsed {_duration(self.clock() - self.t0)}  ETA {_duration(self.eta_s())}"
        )

    def update(self, failed: bool, error: bool) -> None:
        with self._lock:
            self.done += 1
            self.failed += bool(failed)
            self.errors += bool(error)
            self._show()

    def tick(self) -> None:
        with self._lock:
            self._show()

    @contextlib.contextmanager
    def ticking(self, period_s: float = 1.0) -> Iterator[StudyProgress]:
        stop = threading.Event()

        def loop() -> None:
            while not stop.wait(period_s):
                self.tick()

        t = threading.Thread(target=loop, name="study-progress", daemon=True)
        t.start()
        try:
            yield self
        finally:
            stop.set()
            t.join()

    def _show(self) -> None:
        if self.tty:
            filled = int(self.width * self.done / self.total) if self.total else self.width
            bar = "#" * filled + "." * (self.width - filled)
            self._write(f"\r[{bar}] {self.text()}   ", newline=False)
        elif self.clock() - self._last_line >= self.line_period_s:
            self._last_line = self.clock()
            self._write("study: " + self.text(), newline=True)

    def close(self) -> None:
        with self._lock:
            if self.tty:
                self._write("", newline=True)
            line = "study: " + self.text()
            if line != self._last_text:  # the last minute's line may already say it
                self._write(line, newline=True)

    def _write(self, text: str, newline: bool) -> None:
        self._last_text = text
        self.stream.write(text + ("\n" if newline else ""))
        self.stream.flush()
