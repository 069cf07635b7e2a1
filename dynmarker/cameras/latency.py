"""Measuring the video latency from marker changes. Pure: times are arguments.

A change to config k is presented at tb (station time, from the display's
displayed-ack through clock sync). The first camera frame that *names* k
(an ArUco id bank or a WhyCon diameter ratio: the detection itself says
which config it saw, no timeline needed) arrives at t_arrival. That frame
was exposed somewhere in [tb, tb + d_frame), so

    t_arrival − tb = latency + u,   0 ≤ u < d_frame (+ missed detections).

The smallest samples are the honest ones: a frame exposed right at tb, and
detected. The estimate is a low order statistic over a sliding window of
recent changes, which ignores the late ones (the first frame missed, the
exposure late in the period) and follows a latency that drifts. It skips
the ``trim_low`` smallest samples: a tb reported one refresh late (browsers'
frame timestamps do that) or mapped through a clock that just stepped makes
a sample too *small*, and a plain minimum would keep that outlier for a
whole window.

The frame just *before* the first one that names k names an older config,
so it was exposed before tb: its arrival gives a lower bound,

    t_arrival_prev − tb = latency − u',   0 ≤ u' < d_frame,

and the estimate is the middle of [largest lower bound, smallest upper bound]
(trimmed alike) once both exist, which halves the error of a landing with only
a few changes; with upper bounds only it is the trimmed minimum, less the
exposure phase it expects (the k-th smallest of n uniform phases is about
(k+1)/(n+1) of a frame) when ``frame_period_s`` is given. A landing makes only
a few marker changes, so one sample already gives an estimate by default.
"""

from __future__ import annotations

import math
from collections import deque


class VideoLatencyEstimator:
    """Video latency (camera exposure to station arrival), seconds, from marker changes."""

    def __init__(
        self,
        window: int = 20,
        min_samples: int = 1,
        max_latency_s: float = 2.0,
        trim_low: int = 1,
        frame_period_s: float | None = None,
    ):
        if window < 1 or min_samples < 1 or min_samples > window:
            raise ValueError(f"need 1 <= min_samples ({min_samples}) <= window ({window})")
        if trim_low < 0:
            raise ValueError(f"trim_low must be >= 0, got {trim_low}")
        if frame_period_s is not None and not (
            math.isfinite(frame_period_s) and frame_period_s > 0
        ):
            raise ValueError(f"frame_period_s must be > 0, got {frame_period_s}")
        self.frame_period_s = frame_period_s
        self.trim_low = trim_low
        self.window = window
        self.min_samples = min_samples
        self.max_latency_s = max_latency_s
        self._tb: dict[int, float] = {}
        self._seen: set[int] = set()
        self._samples: deque[float] = deque(maxlen=window)
        self._lower: deque[float] = deque(maxlen=window)
        self._prev_named: tuple[int, float] | None = None
        #: First naming frames dropped as late detections (above ``max_sample_s``).
        self.n_late_dropped = 0

    def on_displayed(self, config_id: int, tb_s: float) -> None:
        """Config ``config_id`` went on screen at ``tb_s`` (station time)."""
        if not math.isfinite(tb_s):
            raise ValueError(f"tb_s is not finite: {tb_s}")
        self._tb[config_id] = tb_s

    def on_named_detection(
        self, config_id: int | None, t_arrival_s: float, *, max_sample_s: float | None = None
    ) -> float | None:
        """A frame that arrived at ``t_arrival_s`` named ``config_id``. Returns the new
        sample (s) when this was the first such frame after that config went on screen.

        ``max_sample_s``: the caller could not verify that the detector was seeing the
        marker just before (far away, a marker is found in a fraction of the frames, so
        its first naming frame may come long after tb); a sample above this bound is
        then not a latency but a late detection, and is dropped."""
        if config_id is None:
            return None
        prev, self._prev_named = self._prev_named, (config_id, t_arrival_s)
        if config_id in self._seen or config_id not in self._tb:
            return None
        self._seen.add(config_id)
        tb = self._tb[config_id]
        sample = t_arrival_s - tb
        if max_sample_s is not None and 0.0 <= max_sample_s < sample <= self.max_latency_s:
            self.n_late_dropped += 1
            return None
        if not 0.0 <= sample <= self.max_latency_s:
            return None  # a clock glitch or a stale config: not a latency
        self._samples.append(sample)
        if prev is not None and prev[0] < config_id:
            lower = prev[1] - tb  # an older config's frame: exposed before tb
            if 0.0 <= lower <= sample:
                self._lower.append(lower)
        return sample

    @property
    def n_samples(self) -> int:
        return len(self._samples)

    def estimate_s(self) -> float | None:
        """The latency estimate, or None until ``min_samples`` changes were seen."""
        if len(self._samples) < self.min_samples:
            return None
        # With few samples skip fewer, so the estimate never rests on the largest one.
        n = len(self._samples)
        k = min(self.trim_low, (n - 1) // 3)
        upper = sorted(self._samples)[k]
        if not self._lower:
            if self.frame_period_s is None:
                return upper
            return max(0.0, upper - self.frame_period_s * (k + 1) / (n + 1))
        k = min(self.trim_low, (len(self._lower) - 1) // 3)
        lower = sorted(self._lower, reverse=True)[k]
        return (lower + upper) / 2 if lower <= upper else upper

    def samples_s(self) -> list[float]:
        """The window's samples, oldest first (latency + exposure phase + jitter), s."""
        return list(self._samples)
