"""The station's calibration of the camera: close to the real lens, never equal to it.

The world renders with the true lens (``CameraRig``); the station detects and
estimates poses with the camera model its operator calibrated. A careful
checkerboard calibration leaves focal lengths within about ±1.5 %, the
principal point within about ±4 px and distortion coefficients within about
±20 %; a bad one (rushed, few views, a lens refocused since) several times
that. ``station_camera`` draws that error per seed; it is the world's doing
(the calibration session), and only the station's model — not the error —
is handed to the station.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynmarker.geometry.camera import CameraModel


@dataclass(frozen=True)
class CalibrationError:
    """Half-widths of the uniform errors: focal length (fraction), principal point
    (px), distortion coefficients (fraction of each)."""

    focal_frac: float
    principal_px: float
    dist_frac: float


LEVELS: dict[str, CalibrationError] = {
    "none": CalibrationError(0.0, 0.0, 0.0),
    "careful": CalibrationError(0.015, 4.0, 0.20),
    "bad": CalibrationError(0.05, 15.0, 0.60),
}


def station_camera(true_camera: CameraModel, level: str, seed: int) -> CameraModel:
    """The camera model the station calibrated, for the lens ``true_camera`` (seeded).

    ``level`` is one of ``LEVELS``; "none" returns ``true_camera`` itself.
    """
    try:
        err = LEVELS[level]
    except KeyError:
        raise ValueError(
            f"unknown calibration error {level!r}; known: {', '.join(LEVELS)}"
        ) from None
    if level == "none":
        return true_camera
    rng = np.random.default_rng([seed, 0xCA11B])
    K = true_camera.K.copy()
    K[0, 0] *= 1.0 + float(rng.uniform(-err.focal_frac, err.focal_frac))
    K[1, 1] *= 1.0 + float(rng.uniform(-err.focal_frac, err.focal_frac))
    K[0, 2] += float(rng.uniform(-err.principal_px, err.principal_px))
    K[1, 2] += float(rng.uniform(-err.principal_px, err.principal_px))
    dist = true_camera.dist * (
        1.0 + rng.uniform(-err.dist_frac, err.dist_frac, true_camera.dist.size)
    )
    return CameraModel(
        width_px=true_camera.width_px,
        height_px=true_camera.height_px,
        K=K,
        dist=dist,
        name=f"{true_camera.name} (calibrated)",
    )
