"""Pinhole camera with OpenCV's distortion model, and shipped presets.

Image coordinates follow OpenCV: pixel (u, v) has its centre at integer
(u, v); the camera frame has x right, y down, z along the optical axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics K (3, 3), distortion (k1, k2, p1, p2, k3) and image size in pixels."""

    width_px: int
    height_px: int
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    name: str = "camera"

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
        dist = np.asarray(self.dist, dtype=np.float64).ravel()
        if dist.size not in (4, 5, 8, 12, 14):
            raise ValueError(f"dist: expected 4, 5, 8, 12 or 14 coefficients, got {dist.size}")
        if self.width_px <= 0 or self.height_px <= 0:
            raise ValueError(f"image size must be positive, got {self.width_px}x{self.height_px}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def hfov_rad(self) -> float:
        """Full horizontal field of view of the undistorted pinhole, radians."""
        return math.atan2(self.cx + 0.5, self.fx) + math.atan2(
            self.width_px - 0.5 - self.cx, self.fx
        )

    @property
    def vfov_rad(self) -> float:
        """Full vertical field of view, radians."""
        return math.atan2(self.cy + 0.5, self.fy) + math.atan2(
            self.height_px - 0.5 - self.cy, self.fy
        )

    @property
    def half_fov_min_rad(self) -> float:
        """Half of the narrower field of view: the paper's φ for the size rule."""
        return min(self.hfov_rad, self.vfov_rad) / 2.0


def _preset(name: str, w: int, h: int, hfov_deg: float, dist: tuple[float, ...]) -> CameraModel:
    f = (w / 2) / math.tan(math.radians(hfov_deg) / 2)
    K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
    return CameraModel(width_px=w, height_px=h, K=K, dist=np.array(dist), name=name)


#: Shipped presets: typical small-drone downward cameras.
PRESETS: dict[str, CameraModel] = {
    # A 640×480 board camera with a ~70° horizontal lens, mild barrel distortion.
    "640x480": _preset("640x480", 640, 480, 70.0, (-0.08, 0.02, 0.0, 0.0, 0.0)),
    # A 1280×720 action-camera-like module in its narrower mode, ~80° horizontal.
    "1280x720": _preset("1280x720", 1280, 720, 80.0, (-0.10, 0.03, 0.0, 0.0, 0.0)),
    # The paper's low-cost 320×240 WiFi camera (AR.Drone-era), ~64° horizontal.
    "320x240": _preset("320x240", 320, 240, 64.0, (-0.05, 0.0, 0.0, 0.0, 0.0)),
}


def preset(name: str) -> CameraModel:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown camera preset {name!r}; known: {', '.join(PRESETS)}") from None
