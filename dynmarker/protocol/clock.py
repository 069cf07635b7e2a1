"""Display-clock offset from the four-timestamp ping/pong exchange (NTP / Cristian).

One exchange gives t1 (station sends ping), t2 (display receives it), t3
(display sends pong), t4 (station receives pong). With a symmetric path:

    offset = ((t2 - t1) + (t3 - t4)) / 2        # display_clock - station_clock
    rtt    = (t4 - t1) - (t3 - t2)

The error of one sample is at most rtt / 2, and queueing only ever adds
delay, so the sample with the smallest round trip is the most trustworthy.
We keep the last ``window`` samples and report the one with the minimum
RTT.

Each sample also *bounds* the true offset: it lies in [offset − rtt/2,
offset + rtt/2]. When a new sample's interval is disjoint from the current
best's (beyond ``jump_tolerance_s``, which absorbs clock drift over the
window), the display's clock was stepped: the old samples are dropped at
once instead of after ``window`` more pings. Pure: no clock reads.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class ClockSample:
    """One ping/pong exchange. Station times ``t1``/``t4``, display times ``t2``/``t3``, s."""

    t1_station_s: float
    t2_display_s: float
    t3_display_s: float
    t4_station_s: float

    @property
    def offset_s(self) -> float:
        """Display clock minus station clock, s."""
        return (
            (self.t2_display_s - self.t1_station_s) + (self.t3_display_s - self.t4_station_s)
        ) / 2

    @property
    def rtt_s(self) -> float:
        """Round trip without the display's processing time, s."""
        return (self.t4_station_s - self.t1_station_s) - (self.t3_display_s - self.t2_display_s)


class ClockOffsetEstimator:
    """Minimum-RTT filter over a sliding window of ping/pong samples."""

    def __init__(self, window: int = 16, jump_tolerance_s: float = 0.002) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if jump_tolerance_s < 0:
            raise ValueError(f"jump_tolerance_s must be >= 0, got {jump_tolerance_s}")
        self._samples: deque[ClockSample] = deque(maxlen=window)
        self._best: ClockSample | None = None
        self.jump_tolerance_s = jump_tolerance_s
        self.n_samples = 0
        self.n_rejected = 0
        self.n_jumps = 0

    def add_sample(
        self, t1_station_s: float, t2_display_s: float, t3_display_s: float, t4_station_s: float
    ) -> ClockSample | None:
        """Add one exchange; returns it, or None when it is physically impossible.

        Impossible means non-finite times (or an offset that overflows), t4 < t1
        (the pong came back before the ping left), or t3 < t2 (the display
        answered before it received).
        """
        times = (t1_station_s, t2_display_s, t3_display_s, t4_station_s)
        if not all(math.isfinite(t) for t in times):
            self.n_rejected += 1
            return None
        sample = ClockSample(*times)
        # Finite times can still overflow (1e308 + 1e308): the derived values must be finite.
        if not (math.isfinite(sample.offset_s) and math.isfinite(sample.rtt_s)):
            self.n_rejected += 1
            return None
        if t4_station_s < t1_station_s or t3_display_s < t2_display_s or sample.rtt_s < 0:
            self.n_rejected += 1
            return None
        best = self._best
        if best is not None:
            gap = abs(sample.offset_s - best.offset_s)
            if gap > (sample.rtt_s + best.rtt_s) / 2 + self.jump_tolerance_s:
                self._samples.clear()  # both cannot be right: the display clock stepped
                self.n_jumps += 1
        self._samples.append(sample)
        self.n_samples += 1
        self._best = min(self._samples, key=lambda s: s.rtt_s)
        return sample

    @property
    def synced(self) -> bool:
        return self._best is not None

    @property
    def best(self) -> ClockSample | None:
        """The minimum-RTT sample in the window, or None before the first sample."""
        return self._best

    @property
    def offset_s(self) -> float | None:
        """Display clock minus station clock, s; None before the first sample."""
        return None if self._best is None else self._best.offset_s

    @property
    def rtt_s(self) -> float | None:
        """RTT of the sample the offset comes from, s (twice the offset's error bound)."""
        return None if self._best is None else self._best.rtt_s

    def display_to_station(self, t_display_s: float) -> float:
        """A display-clock time in station time. Raises ValueError before the first sample."""
        if self._best is None:
            raise ValueError("clock not synced yet: no ping/pong sample")
        return t_display_s - self._best.offset_s

    def station_to_display(self, t_station_s: float) -> float:
        """A station time in display-clock time. Raises ValueError before the first sample."""
        if self._best is None:
            raise ValueError("clock not synced yet: no ping/pong sample")
        return t_station_s + self._best.offset_s


class DelayStats:
    """Running statistics of one delay (e.g. d_ms or d_mu), s: smoothed mean, jitter, extremes.

    Smoothing as in RFC 6298's SRTT/RTTVAR (gains 1/8 and 1/4), so a
    controller can use ``mean_s + 4 * jitter_s`` as a safe upper bound.
    """

    def __init__(self, alpha: float = 0.125, beta: float = 0.25) -> None:
        self.alpha = alpha
        self.beta = beta
        self.count = 0
        self.mean_s: float | None = None
        self.jitter_s: float | None = None
        self.min_s: float | None = None
        self.max_s: float | None = None
        self.last_s: float | None = None

    def add(self, delay_s: float) -> None:
        if not math.isfinite(delay_s):
            raise ValueError(f"delay must be finite, got {delay_s}")
        self.count += 1
        self.last_s = delay_s
        if self.mean_s is None or self.jitter_s is None:
            self.mean_s, self.jitter_s = delay_s, delay_s / 2
            self.min_s = self.max_s = delay_s
            return
        self.jitter_s = (1 - self.beta) * self.jitter_s + self.beta * abs(self.mean_s - delay_s)
        self.mean_s = (1 - self.alpha) * self.mean_s + self.alpha * delay_s
        self.min_s = min(self.min_s, delay_s)  # type: ignore[type-var]
        self.max_s = max(self.max_s, delay_s)  # type: ignore[type-var]

    def upper_bound_s(self, k: float = 4.0) -> float | None:
        """mean + k * jitter, s; None before the first sample."""
        if self.mean_s is None or self.jitter_s is None:
            return None
        return self.mean_s + k * self.jitter_s
