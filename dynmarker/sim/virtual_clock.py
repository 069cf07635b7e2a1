"""A virtual clock and event queue for the simulator's fast mode.

Nothing here reads a real clock: time only moves when the next event runs.
Events at the same instant run in the order they were scheduled, so a run is
deterministic for a given seed.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass(order=True)
class _Event:
    t_s: float
    order: int
    fn: Callable[[], None] = field(compare=False)
    cancelled: bool = field(default=False, compare=False)


class EventHandle:
    """Returned by ``call_at``; ``cancel()`` drops the event if it has not run."""

    def __init__(self, event: _Event) -> None:
        self._event = event

    def cancel(self) -> None:
        self._event.cancelled = True

    @property
    def t_s(self) -> float:
        return self._event.t_s


class VirtualClock:
    """Discrete-event scheduler: ``now_s`` is the time of the event being run."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.now_s = float(start_s)
        self._queue: list[_Event] = []
        self._order = 0

    def call_at(self, t_s: float, fn: Callable[[], None]) -> EventHandle:
        if not math.isfinite(t_s):
            raise ValueError(f"event time must be finite, got {t_s}")
        # An event asked for the past runs now: time never goes backwards.
        ev = _Event(max(t_s, self.now_s), self._order, fn)
        self._order += 1
        heapq.heappush(self._queue, ev)
        return EventHandle(ev)

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> EventHandle:
        return self.call_at(self.now_s + delay_s, fn)

    def next_time_s(self) -> float | None:
        while self._queue and self._queue[0].cancelled:
            heapq.heappop(self._queue)
        return self._queue[0].t_s if self._queue else None

    def run_until(self, t_end_s: float, stop: Callable[[], bool] | None = None) -> None:
        """Run every event up to and including ``t_end_s`` (or until ``stop()``)."""
        while True:
            t = self.next_time_s()
            if t is None or t > t_end_s:
                break
            ev = heapq.heappop(self._queue)
            self.now_s = ev.t_s
            ev.fn()
            if stop is not None and stop():
                return
        self.now_s = max(self.now_s, t_end_s)
