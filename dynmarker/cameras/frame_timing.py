"""How late a camera frame is, judged only from when frames arrive. Pure: times are arguments.

A camera exposes frames on a steady clock (period T); a WiFi link delivers
them with jitter, and after a stall all the frames it held come at once.
The station sees only arrival instants. Between two arrivals Δ apart, a
frame that was not held back arrives about T after the previous one; any
excess Δ − T is delay the link added to this frame (or a frame that was
lost), and a burst (Δ ≪ T) pays that delay back. The backlog

    b_i = max(0, b_{i-1} · exp(−Δ/τ) + Δ − T)

is therefore how late frame i is compared with the least delayed recent
frames (a Lindley recursion). It is forgotten with time constant τ because
a lost frame looks like a one-period stall, and a lasting extra delay is a
latency change, which the latency estimator measures from marker changes.

``capture_error_s`` is the spread the station has measured: a high quantile
of the backlog over recent frames, i.e. how far apart the capture times of
two frames stamped with the same latency can really be.
"""

from __future__ import annotations

import math
from collections import deque


class ArrivalBacklog:
    """Per-frame lateness from arrival spacing, and its measured spread, seconds."""

    def __init__(
        self,
        frame_period_s: float,
        forget_s: float = 0.3,
        window: int = 300,
        quantile: float = 0.95,
        min_frames: int = 30,
    ) -> None:
        if not (math.isfinite(frame_period_s) and frame_period_s > 0):
            raise ValueError(f"frame_period_s must be > 0, got {frame_period_s}")
        if not forget_s > 0:
            raise ValueError(f"forget_s must be > 0, got {forget_s}")
        if not 0.0 < quantile < 1.0:
            raise ValueError(f"quantile must be in (0, 1), got {quantile}")
        if window < 1 or min_frames < 1:
            raise ValueError("window and min_frames must be >= 1")
        self.frame_period_s = frame_period_s
        self.forget_s = forget_s
        self.quantile = quantile
        self.min_frames = min_frames
        self._last_arrival_s: float | None = None
        self._backlog_s = 0.0
        self._history: deque[float] = deque(maxlen=window)

    @property
    def backlog_s(self) -> float:
        return self._backlog_s

    def on_arrival(self, t_arrive_s: float) -> float:
        """A frame arrived at ``t_arrive_s``; returns its backlog, s."""
        if not math.isfinite(t_arrive_s):
            raise ValueError(f"t_arrive_s must be finite, got {t_arrive_s}")
        last = self._last_arrival_s
        if last is not None:
            if t_arrive_s < last:
                raise ValueError(f"arrivals go backwards: {t_arrive_s} < {last}")
            dt = t_arrive_s - last
            b = self._backlog_s * math.exp(-dt / self.forget_s) + dt - self.frame_period_s
            self._backlog_s = max(0.0, b)
        self._last_arrival_s = t_arrive_s
        self._history.append(self._backlog_s)
        return self._backlog_s

    def capture_error_s(self) -> float | None:
        """The measured spread of per-frame delay (``quantile`` of recent backlogs), s;
        None until ``min_frames`` frames arrived."""
        if len(self._history) < self.min_frames:
            return None
        xs = sorted(self._history)
        return xs[min(len(xs) - 1, int(self.quantile * len(xs)))]
