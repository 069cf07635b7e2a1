"""The camera's video link to the station: latency, heavy-tailed jitter, stalls, drops.

A WiFi video link is not a constant delay with a little Gaussian noise. Per
frame it adds a base latency plus

* everyday jitter: a half-normal with scale ``jitter_s``, *not* clipped;
* spikes: with probability ``spike_prob`` a frame is late by 3-5 x
  ``jitter_s`` more (a retransmission burst on the radio);
* stalls: at random instants (a Poisson process of rate ``stall_rate_hz``)
  nothing gets through for 100-300 ms; the frames held up meanwhile arrive
  afterwards as a burst, ``min_spacing_s`` apart;
* drops: with probability ``drop_prob`` a frame never arrives.

Frames arrive in order (a TCP/RTP stream with a jitter buffer of one): a
frame never overtakes its predecessor. All draws come from one generator
seeded by the scenario, so a seed gives the same arrivals every run. This is
world truth: only the simulator sees ``VideoLinkParams``; the station gets
the arrival instants and must estimate the latency itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VideoLinkParams:
    """What the video link does to frame timing, seconds (world truth)."""

    latency_s: float = 0.100
    jitter_s: float = 0.010
    spike_prob: float = 0.02
    spike_factor: tuple[float, float] = (3.0, 5.0)
    stall_rate_hz: float = 0.08
    stall_s: tuple[float, float] = (0.100, 0.300)
    drop_prob: float = 0.01
    min_spacing_s: float = 0.001

    def __post_init__(self) -> None:
        for name in ("latency_s", "jitter_s", "stall_rate_hz", "min_spacing_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        for name in ("spike_prob", "drop_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        for name in ("spike_factor", "stall_s"):
            lo, hi = getattr(self, name)
            if not (0 <= lo <= hi):
                raise ValueError(f"{name} must be (lo, hi) with 0 <= lo <= hi, got {(lo, hi)}")


class VideoLink:
    """Arrival instant of each frame, or None when the link drops it.

    Call ``arrival_s`` in capture order (capture times non-decreasing).
    ``stalls`` lists the (start, end) of every stall drawn so far, for tests
    and the run log.
    """

    def __init__(self, params: VideoLinkParams, rng: np.random.Generator) -> None:
        self.params = params
        self.rng = rng
        self._last_arrival_s = -math.inf
        self._next_stall_s: float | None = None
        self.stalls: list[tuple[float, float]] = []
        self.n_dropped = 0
        self.n_spikes = 0

    def _draw_stalls_until(self, t_s: float) -> None:
        p = self.params
        if p.stall_rate_hz <= 0:
            return
        if self._next_stall_s is None:
            self._next_stall_s = t_s + float(self.rng.exponential(1.0 / p.stall_rate_hz))
        while self._next_stall_s <= t_s:
            d = float(self.rng.uniform(*p.stall_s))
            self.stalls.append((self._next_stall_s, self._next_stall_s + d))
            self._next_stall_s += d + float(self.rng.exponential(1.0 / p.stall_rate_hz))

    def _stall_end_s(self, t_s: float) -> float | None:
        for a, b in reversed(self.stalls):
            if a <= t_s < b:
                return b
            if b <= t_s:
                break
        return None

    def arrival_s(self, t_capture_s: float) -> float | None:
        p = self.params
        # The same number of draws per frame whatever happens, so one fault does not
        # reshuffle every later frame's jitter.
        u_drop, u_spike, z = self.rng.random(), self.rng.random(), self.rng.normal()
        f = float(self.rng.uniform(*p.spike_factor))
        if u_drop < p.drop_prob:
            self.n_dropped += 1
            return None
        extra = abs(float(z)) * p.jitter_s
        if u_spike < p.spike_prob:
            self.n_spikes += 1
            extra += f * p.jitter_s
        t = t_capture_s + p.latency_s + extra
        self._draw_stalls_until(t)
        end = self._stall_end_s(t)
        if end is not None:
            t = end  # held by the stall, released with the burst
        t = max(t, self._last_arrival_s + p.min_spacing_s)
        self._last_arrival_s = t
        return t
