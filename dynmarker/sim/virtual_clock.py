"""A virtual clock and event queue for the simulator's fast mode.

Nothing here reads a real clock: time only moves when the next event runs.
Events at the same instant run in the order they were scheduled, so a run is
deterministic for a given seed.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable


class _Event:
    """One scheduled call; the queue orders ``(t_s, order, event)`` tuples, so the
    heap compares plain floats and ints (the ``order`` is unique: no tie reaches
    the event itself)."""

    __slots__ = ("t_s", "order", "fn", "cancelled")

    def __init__(self, t_s: float, order: int, fn: Callable[[], None]) -> None:
        self.t_s = t_s
        self.order = order
        self.fn = fn
        self.cancelled = False


class EventHandle:
    """Returned by ``call_at``; ``cancel()`` drops the event if it has not run."""

    __slots__ = ("_event",)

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
        self._queue: list[tuple[float, int, _Event]] = []
        self._order = 0

    def call_at(self, t_s: float, fn: Callable[[], None]) -> EventHandle:
        if not math.isfinite(t_s):
            raise ValueError(f"event time must be finite, got {t_s}")
        # An event asked for the past runs now: time never goes backwards.
        t = max(t_s, self.now_s)
        ev = _Event(t, self._order, fn)
        heapq.heappush(self._queue, (t, self._order, ev))
        self._order += 1
        return EventHandle(ev)

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> EventHandle:
        return self.call_at(self.now_s + delay_s, fn)

    def next_time_s(self) -> float | None:
        q = self._queue
        while q and q[0][2].cancelled:
            heapq.heappop(q)
        return q[0][0] if q else None

    def run_until(self, t_end_s: float, stop: Callable[[], bool] | None = None) -> None:
        """Run every event up to and including ``t_end_s`` (or until ``stop()``)."""
        q = self._queue
        pop = heapq.heappop
        while True:
            while q and q[0][2].cancelled:
                pop(q)
            if not q or q[0][0] > t_end_s:
                break
            t, _, ev = pop(q)
            self.now_s = t
            ev.fn()
            if stop is not None and stop():
                return
        self.now_s = max(self.now_s, t_end_s)
