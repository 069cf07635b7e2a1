"""A virtual network for the fast mode: one-way links with delay, jitter and faults.

A ``Link`` carries text messages from one sans-I/O session to another on a
``VirtualClock``. By default it behaves like a WebSocket over loopback or a
LAN: in order, nothing lost, a small delay with jitter. Faults can be
switched on for the reliability benchmarks: loss, duplication, reordering
(extra delay on some messages, in-order delivery off), a link that is down
over an interval (the display disconnects), or one that drops everything of
a kind (a display that never acks).

The two directions of a connection get their own ``LinkParams``: real links
are asymmetric (WiFi up and down differ), which biases a four-timestamp
clock sync by half the difference, and their delays wander (``drift_s``: a
slow sine between +0 and +drift_s over ``drift_period_s``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dynmarker.sim.virtual_clock import VirtualClock


@dataclass(frozen=True)
class LinkParams:
    """Delay, jitter and faults of one direction of a connection."""

    delay_s: float = 0.002
    jitter_s: float = 0.0005  # std of a half-normal added to the delay
    loss: float = 0.0  # probability a message is dropped
    duplicate: float = 0.0  # probability a message is delivered twice
    reorder: float = 0.0  # probability a message is held back by reorder_extra_s
    reorder_extra_s: float = 0.05
    #: The delay wanders by up to this much, s (a sine: 0 .. drift_s over drift_period_s).
    drift_s: float = 0.0
    drift_period_s: float = 20.0
    drift_phase_rad: float = 0.0
    in_order: bool = True  # TCP-like: never overtake (off to let reordering happen)
    #: Intervals [t_start, t_end) during which the link drops everything.
    down_intervals_s: tuple[tuple[float, float], ...] = ()
    #: Drop every message whose text contains one of these (e.g. '"stage":"displayed"').
    drop_containing: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.delay_s < 0 or self.jitter_s < 0 or self.reorder_extra_s < 0 or self.drift_s < 0:
            raise ValueError("delays must be >= 0")
        if not self.drift_period_s > 0:
            raise ValueError(f"drift_period_s must be > 0, got {self.drift_period_s}")
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")


@dataclass
class LinkStats:
    sent: int = 0
    delivered: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    delays_s: list[float] = field(default_factory=list)


class Link:
    """One direction: ``send(text)`` now, ``deliver(text)`` called later on the clock."""

    def __init__(
        self,
        clock: VirtualClock,
        deliver: Callable[[str], None],
        params: LinkParams | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.clock = clock
        self.deliver = deliver
        self.params = params or LinkParams()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.stats = LinkStats()
        self._last_delivery_s = -np.inf

    def is_down(self, t_s: float) -> bool:
        return any(a <= t_s < b for a, b in self.params.down_intervals_s)

    def send(self, text: str) -> None:
        p = self.params
        now = self.clock.now_s
        self.stats.sent += 1
        if self.is_down(now) or any(s in text for s in p.drop_containing):
            self.stats.dropped += 1
            return
        if p.loss and self.rng.random() < p.loss:
            self.stats.dropped += 1
            return
        copies = 2 if (p.duplicate and self.rng.random() < p.duplicate) else 1
        if copies == 2:
            self.stats.duplicated += 1
        for _ in range(copies):
            delay = p.delay_s + (abs(self.rng.normal(0.0, p.jitter_s)) if p.jitter_s else 0.0)
            if p.drift_s:
                w = 2.0 * math.pi * now / p.drift_period_s + p.drift_phase_rad
                delay += p.drift_s * 0.5 * (1.0 + math.sin(w))
            if p.reorder and self.rng.random() < p.reorder:
                delay += p.reorder_extra_s
                self.stats.reordered += 1
            t = now + delay
            if p.in_order:
                t = max(t, self._last_delivery_s)
                self._last_delivery_s = t
            self.clock.call_at(t, lambda text=text, t_sent=now: self._arrive(text, t_sent))

    def _arrive(self, text: str, t_sent_s: float) -> None:
        # A message in flight when the link goes down is lost with it.
        if self.is_down(self.clock.now_s):
            self.stats.dropped += 1
            return
        self.stats.delivered += 1
        self.stats.delays_s.append(self.clock.now_s - t_sent_s)
        self.deliver(text)
