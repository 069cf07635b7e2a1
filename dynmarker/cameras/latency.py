"""Measuring the video latency from marker changes. Pure: times are arguments.

A change to config k is presented at tb (station time, from the display's
displayed-ack through clock sync). The first camera frame that *names* k
(an ArUco id bank or a WhyCon diameter ratio: the detection itself says
which config it saw, no timeline needed) arrives at t_arrival. That frame
was exposed somewhere in [tb, tb + d_frame), so

    t_arrival − tb = latency + u,   0 ≤ u < d_frame (+ missed detections).

The smallest samples are the honest ones: a frame exposed right at tb, and
detected. The estimate is the minimum over a sliding window of recent
changes, which ignores the late ones (the first frame missed, the
exposure late in the period) and follows a latency that drifts.
"""

from __future__ import annotations

import math
from collections import deque


class VideoLatencyEstimator:
    """Video latency (camera exposure to station arrival), seconds, from marker changes."""

    def __init__(self, window: int = 20, min_samples: int = 3, max_latency_s: float = 2.0):
        if window < 1 or min_samples < 1 or min_samples > window:
            raise ValueError(f"need 1 <= min_samples ({min_samples}) <= window ({window})")
        self.window = window
        self.min_samples = min_samples
        self.max_latency_s = max_latency_s
        self._tb: dict[int, float] = {}
        self._seen: set[int] = set()
        self._samples: deque[float] = deque(maxlen=window)

    def on_displayed(self, config_id: int, tb_s: float) -> None:
        """Config ``config_id`` went on screen at ``tb_s`` (station time)."""
        if not math.isfinite(tb_s):
            raise ValueError(f"tb_s is not finite: {tb_s}")
        self._tb[config_id] = tb_s

    def on_named_detection(self, config_id: int | None, t_arrival_s: float) -> float | None:
        """A frame that arrived at ``t_arrival_s`` named ``config_id``. Returns the new
        sample (s) when this was the first such frame after that config went on screen."""
        if config_id is None or config_id in self._seen or config_id not in self._tb:
            return None
        self._seen.add(config_id)
        sample = t_arrival_s - self._tb[config_id]
        if not 0.0 <= sample <= self.max_latency_s:
            return None  # a clock glitch or a stale config: not a latency
        self._samples.append(sample)
        return sample

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    def estimate_s(self) -> float | None:
        """The latency estimate, or None until ``min_samples`` changes were seen."""
        if len(self._samples) < self.min_samples:
            return None
        return min(self._samples)
