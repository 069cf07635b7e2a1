"""A camera's auto-exposure loop, as cheap webcams and FPV cameras run it.

Each frame the sensor meters the image (centre-weighted mean grey), compares
it with a target and moves its exposure value (exposure time x analogue gain)
by a fraction of the error. The new value takes effect ``ae_delay_frames``
later (the sensor pipeline's registers), and the loop ignores that delay: with
a gain near 1 it overshoots after a brightness change and hunts for a few
frames before it settles, which is what real cameras show when a cloud
passes or the screen fills the image.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from dynmarker.sim.camera_settings import SensorSettings

#: Encoding gamma of the metered (8-bit) image: grey ratio -> radiance ratio.
_GAMMA = 2.2


class AutoExposure:
    """Exposure time and gain for the next frame; ``meter(image)`` after each frame."""

    def __init__(self, settings: SensorSettings, initial_exposure_s: float) -> None:
        if not initial_exposure_s > 0:
            raise ValueError(f"initial_exposure_s must be > 0, got {initial_exposure_s}")
        self.settings = settings
        self._log_ev = math.log(initial_exposure_s)  # commanded
        self._applied: deque[float] = deque([self._log_ev] * (settings.ae_delay_frames + 1))
        self.n_frames = 0

    @property
    def log_ev_max(self) -> float:
        s = self.settings
        return math.log(s.exposure_max_s * s.gain_max)

    def current(self) -> tuple[float, float]:
        """(exposure time s, analogue gain) of the frame about to be captured."""
        s = self.settings
        ev = math.exp(self._applied[0])
        t = min(max(ev, s.exposure_min_s), s.exposure_max_s)
        gain = min(max(ev / t, 1.0), s.gain_max)
        return t, gain

    def meter(self, image: np.ndarray) -> None:
        """Meter the frame just captured (uint8 (h, w)) and command the next exposure."""
        s = self.settings
        err = self._log_error(image)
        lo = math.log(s.exposure_min_s)
        self._log_ev = min(max(self._log_ev + s.ae_gain * err, lo), self.log_ev_max)
        self._applied.popleft()
        self._applied.append(self._log_ev)
        self.n_frames += 1

    def settle_step(self, image: np.ndarray) -> float:
        """One full step towards the exposure the loop settles at for the view of
        ``image`` (metered at the current exposure), applied at once: the state of
        a camera that has been streaming this view for a while. Returns the log
        error that was corrected (0 once settled)."""
        s = self.settings
        err = self._log_error(image)
        lo = math.log(s.exposure_min_s)
        self._log_ev = min(max(self._log_ev + err, lo), self.log_ev_max)
        self._applied = deque([self._log_ev] * len(self._applied))
        return err

    def _log_error(self, image: np.ndarray) -> float:
        """log(target / metered) in radiance terms, for a uint8 (h, w) image."""
        h, w = image.shape
        # Centre-weighted: the middle half of the image counts twice.
        grey = float(image[::8, ::8].mean()) + float(
            image[h // 4 : 3 * h // 4 : 8, w // 4 : 3 * w // 4 : 8].mean()
        )
        grey = max(grey / 2.0, 1.0)
        return _GAMMA * math.log(self.settings.ae_target_grey / grey)
