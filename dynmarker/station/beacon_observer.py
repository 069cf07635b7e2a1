"""The beacon as an observation for the landing pilot (station side, no simulator).

While the display shows a beacon config, every frame goes to the
:class:`~dynmarker.vision.beacon.BeaconDetector` with the config's presented
time (the displayed-ack in station time; until it is known nothing is
paired). A fix is a bearing; with the autopilot's attitude at the capture time
and its reported height above the ground, the bearing becomes the marker's
position in the levelled camera frame (the frame the pilot's levelled poses
use): the ray, levelled, scaled so that it reaches the ground plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynmarker.markers.specs import Beacon
from dynmarker.vision.beacon import BeaconDetector, BeaconFix, BeaconTiming


@dataclass(frozen=True)
class BeaconObservation:
    """A beacon fix and, when attitude and height were known, where the screen is.

    ``p_lcam_marker_m`` (3,): the screen centre in the levelled camera frame, metres
    (None without attitude or height); ``distance_m``: its norm.
    """

    config_id: int
    fix: BeaconFix
    p_lcam_marker_m: np.ndarray | None
    distance_m: float | None


def ground_point_level(bearing_cam: np.ndarray, R_lcam_cam: np.ndarray, height_m: float):
    """The ray ``bearing_cam`` (3,) levelled by ``R_lcam_cam`` (3, 3) and scaled to meet
    the ground ``height_m`` below (levelled camera z points down): (3,) or None when the
    ray does not point down."""
    if not height_m > 0:
        raise ValueError(f"height_m must be > 0, got {height_m}")
    ray = np.asarray(R_lcam_cam, dtype=np.float64) @ np.asarray(bearing_cam, dtype=np.float64)
    if ray[2] <= 1e-6:
        return None
    return ray * (height_m / ray[2])


class BeaconObserver:
    def __init__(self, camera, timing: BeaconTiming | None = None) -> None:
        self.detector = BeaconDetector(camera, timing)
        self._config_id: int | None = None
        self.n_fixes = 0

    def observe(
        self,
        image: np.ndarray,
        t_capture_s: float,
        config_id: int | None,
        spec,
        tb_s: float | None,
        R_lcam_cam: np.ndarray | None = None,
        height_m: float | None = None,
    ) -> BeaconObservation | None:
        """One frame; ``spec`` the config on screen (anything but a Beacon: no fix)."""
        if not isinstance(spec, Beacon):
            if self._config_id is not None:
                self.detector.reset()
                self._config_id = None
            return None
        if config_id != self._config_id:
            self.detector.reset()  # a new beacon config restarts its code
            self._config_id = config_id
        fix = self.detector.detect(image, t_capture_s, tb_s, spec.code, spec.chip_ms / 1000.0)
        if fix is None:
            return None
        self.n_fixes += 1
        p = None
        if R_lcam_cam is not None and height_m is not None and height_m > 0:
            p = ground_point_level(fix.bearing_cam, R_lcam_cam, height_m)
        return BeaconObservation(config_id, fix, p, None if p is None else float(np.linalg.norm(p)))
