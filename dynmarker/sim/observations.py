"""What the simulated world hands the station: observations, never its state.

This module is the truth boundary of the simulator. A station over real
hardware receives images with the instant they arrived (in its own clock),
the display's protocol messages and the autopilot's telemetry; it never
receives a capture instant, a camera pose, the video link's latency or
jitter, the true calibration or the display's true presentation times. The
drivers (``dynmarker.station.sim_fast`` / ``sim_realtime``) give the
station's pipeline only these types; the truth that goes with each
observation stays in the world and reaches only the scorer (the run's
summary, the benches).

* ``CameraFrame`` — one image as the camera reader hands it over.
* Display messages are not wrapped here: they already reach the station as
  protocol text through its ``StationSession`` (fast mode: over
  ``virtual_net.Link``; real time: over a real WebSocket).
* Telemetry (attitude, position, heartbeats) is the vehicle model's to add
  (issue 13): a frozen dataclass per message here, with its arrival time in
  station time and no field the autopilot itself would not report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraFrame:
    """One camera image as the station receives it.

    ``image``: uint8 (h, w) grey image after the video link.
    ``t_arrive_s``: when the station's reader got it, station time (s). No
    capture time and no pose: the station must estimate the capture time from
    the arrival (its latency belief) as it does over a real video link.
    """

    image: np.ndarray
    t_arrive_s: float

    def __post_init__(self) -> None:
        if not math.isfinite(self.t_arrive_s):
            raise ValueError(f"t_arrive_s must be finite, got {self.t_arrive_s}")
        if not isinstance(self.image, np.ndarray) or self.image.ndim != 2:
            shape = getattr(self.image, "shape", None)
            raise ValueError(f"image: expected a 2-D array, got shape {shape}")
