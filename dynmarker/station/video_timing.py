"""The station's belief about its video timing, estimated online as on real hardware.

A station over a real camera knows when each frame *arrived*, the marker
changes it commanded and the display's acks (through clock sync). From
those alone it estimates

* the video latency: ``cameras.latency.VideoLatencyEstimator``, the same
  estimator ``run --video-latency-ms auto`` uses, fed the same way (each
  displayed-ack's tb, and the arrival of the first frame that names a new
  config), starting from the operator's nominal prior;
* how late each frame is compared with its neighbours
  (``cameras.frame_timing.ArrivalBacklog``): a frame held by a WiFi stall is
  stamped earlier by the backlog, so a burst does not look fresh;
* the capture-time uncertainty (the measured backlog spread plus the latency
  estimate's own resolution) and the clock-sync error (half the round trip
  of the sync sample, plus one refresh period: displays report presentation
  times one refresh off now and then), which make the timeline's margin.

No scenario value reaches this class; the simulator's drivers and any real
driver build it from operator configuration only. Pure: times are arguments.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from dynmarker.cameras.frame_timing import ArrivalBacklog
from dynmarker.cameras.latency import VideoLatencyEstimator
from dynmarker.protocol.events import DisplayConnected, ShowDisplayed

#: The nominal video latency an operator configures before anything is measured
#: (``run --video-latency-ms auto`` starts from the same figure).
NOMINAL_VIDEO_LATENCY_S = 0.100


@dataclass(frozen=True)
class FrameStamp:
    """The station's timing belief for one frame, station time, s."""

    t_arrive_s: float
    t_capture_s: float  # arrival - backlog - latency estimate
    latency_s: float  # the latency belief it was stamped with
    backlog_s: float  # how late the frame was judged to be


class VideoTiming:
    """Latency, per-frame lateness and the timeline's error terms, from observations only."""

    def __init__(
        self,
        frame_period_s: float,
        prior_latency_s: float = NOMINAL_VIDEO_LATENCY_S,
        prior_capture_error_s: float = 0.030,
        min_capture_error_s: float = 0.004,
    ) -> None:
        for name, v in (
            ("prior_latency_s", prior_latency_s),
            ("prior_capture_error_s", prior_capture_error_s),
            ("min_capture_error_s", min_capture_error_s),
        ):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        self.frame_period_s = frame_period_s
        self.prior_latency_s = prior_latency_s
        self.prior_capture_error_s = prior_capture_error_s
        self.min_capture_error_s = min_capture_error_s
        self.latency = VideoLatencyEstimator(frame_period_s=frame_period_s)
        self.backlog = ArrivalBacklog(frame_period_s)
        self._refresh_hz: float | None = None
        self._clock_rtt_s: float | None = None
        self._recent: deque[FrameStamp] = deque(maxlen=32)  # the last stamps, newest last

    # --- inputs ---------------------------------------------------------------

    def on_display_event(self, event) -> None:
        if isinstance(event, DisplayConnected):
            self._refresh_hz = event.refresh_hz if event.refresh_hz > 0 else None
        elif isinstance(event, ShowDisplayed):
            self.latency.on_displayed(event.config_id, event.tb_s)
            if math.isfinite(event.clock_rtt_s) and event.clock_rtt_s >= 0:
                self._clock_rtt_s = event.clock_rtt_s

    def stamp(self, t_arrive_s: float) -> FrameStamp:
        """A frame arrived: its capture time as the station believes it."""
        b = self.backlog.on_arrival(t_arrive_s)
        lat = self.latency_s
        out = FrameStamp(t_arrive_s, t_arrive_s - b - lat, lat, b)
        self._recent.append(out)
        return out

    def on_named_detection(
        self,
        stamp: FrameStamp,
        config_id: int | None,
        first_sighting_t_capture_s: float | None = None,
    ) -> None:
        """The frame of ``stamp`` gave a detection that names ``config_id`` (or None).

        ``first_sighting_t_capture_s``: the stamped capture time of an earlier frame
        that, searched again, shows the same config (``StepResult``): the change is
        timed from that frame's arrival instead.
        """
        if first_sighting_t_capture_s is not None:
            for s in self._recent:
                if s.t_capture_s == first_sighting_t_capture_s:
                    stamp = s
                    break
        # The backlog-corrected arrival: a frame a stall held is not a latency sample.
        self.latency.on_named_detection(config_id, stamp.t_arrive_s - stamp.backlog_s)

    # --- beliefs ----------------------------------------------------------------

    @property
    def latency_s(self) -> float:
        est = self.latency.estimate_s()
        return self.prior_latency_s if est is None else est

    @property
    def latency_measured(self) -> bool:
        return self.latency.estimate_s() is not None

    def capture_time_error_s(self) -> float:
        """How wrong a stamped capture time may be, s (measured; the prior until then)."""
        spread = self.backlog.capture_error_s()
        if spread is None or not self.latency_measured:
            return self.prior_capture_error_s
        # The latency estimate is a low order statistic of samples that hold the
        # exposure phase, uniform over a frame period: it resolves the latency to
        # about a period over the number of samples.
        n = self.latency.n_samples
        resolution = self.frame_period_s * 2.0 / (n + 1)
        return max(self.min_capture_error_s, spread + resolution)

    def clock_sync_error_s(self) -> float:
        """How wrong a presented time tb in station time may be, s."""
        rtt = self._clock_rtt_s if self._clock_rtt_s is not None else 0.004
        refresh = 1.0 / self._refresh_hz if self._refresh_hz else 0.0
        return rtt / 2.0 + refresh
