"""Plain result objects of the detectors: no OpenCV types leak out of dynmarker.vision."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np


@dataclass(frozen=True)
class Detection:
    """One marker found in one camera frame.

    ``T_cam_marker`` (4, 4): the marker frame (screen centre, x right, y down,
    z into the screen) in the camera frame, metres. For WhyCon only the
    translation is measured: ``yaw_observable`` is False and the rotation is
    the one implied by the chosen circle normal (yaw set to zero);
    ``T_cam_marker_alt`` holds the other of the two-fold ambiguous normals.

    ``config_id`` is the config the detection itself names (ArUco ids from an
    id bank, WhyCon by its measured inner/outer ratio), or None when it names
    none unambiguously.
    """

    t_capture_s: float
    family: Literal["whycon", "aruco_board"]
    T_cam_marker: np.ndarray
    config_id: int | None = None
    yaw_observable: bool = True
    quality: float = 1.0  # 0..1, higher is better
    reprojection_error_px: float | None = None
    markers_used: tuple[int, ...] = ()
    image_points_px: np.ndarray | None = None  # for drawing: (N, 2)
    T_cam_marker_alt: np.ndarray | None = None
    diameter_ratio: float | None = None  # WhyCon: measured inner/outer
    outer_diameter_px: float | None = None  # WhyCon: apparent size
    extra: dict = field(default_factory=dict)

    @property
    def t_cam_marker_m(self) -> np.ndarray:
        """Translation of the marker origin in the camera frame, metres, shape (3,)."""
        return self.T_cam_marker[:3, 3]

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.T_cam_marker[:3, 3]))
