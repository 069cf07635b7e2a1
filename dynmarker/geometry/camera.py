"""Pinhole camera with OpenCV's distortion model, and shipped presets.

Image coordinates follow OpenCV: pixel (u, v) has its centre at integer
(u, v); the camera frame has x right, y down, z along the optical axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Largest image side a camera model may claim (16K video is 15360 px wide).
MAX_IMAGE_SIDE_PX = 32768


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
        if self.width_px > MAX_IMAGE_SIDE_PX or self.height_px > MAX_IMAGE_SIDE_PX:
            # No camera is this big; a typo in a calibration file would otherwise
            # surface much later as an out-of-memory in the synthetic camera or the detector.
            raise ValueError(
                f"image size {self.width_px}x{self.height_px} exceeds {MAX_IMAGE_SIDE_PX} px "
                "per side"
            )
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

    @property
    def size_px(self) -> tuple[int, int]:
        """(width_px, height_px), the order OpenCV's dsize arguments take."""
        return (self.width_px, self.height_px)

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    def distort_normalized(self, xy_n: np.ndarray) -> np.ndarray:
        """OpenCV's distortion model on normalized coordinates (N, 2) -> (N, 2).

        Radial (k1, k2, k3, rational k4..k6), tangential (p1, p2) and thin
        prism (s1..s4) terms; the tilted-sensor terms (tau) must be zero.
        """
        xy = np.asarray(xy_n, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"xy_n: expected shape (N, 2), got {xy.shape}")
        d = np.zeros(14)
        d[: self.dist.size] = self.dist
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, tx, ty = d
        if tx != 0.0 or ty != 0.0:
            raise ValueError("tilted-sensor distortion (tau_x, tau_y) is not supported")
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
        return np.column_stack([xd, yd])

    def project_points(self, p_cam_m: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of camera-frame points (N, 3), with distortion.

        Same result as cv2.projectPoints with zero rvec/tvec; points must lie
        in front of the camera (z > 0), otherwise ValueError.
        """
        p = np.asarray(p_cam_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"p_cam_m: expected shape (N, 3), got {p.shape}")
        if np.any(p[:, 2] <= 0):
            raise ValueError("project_points: every point needs z > 0 (in front of the camera)")
        xy_n = p[:, :2] / p[:, 2:3]
        xy_d = self.distort_normalized(xy_n)
        u = self.fx * xy_d[:, 0] + self.K[0, 1] * xy_d[:, 1] + self.cx
        v = self.fy * xy_d[:, 1] + self.cy
        return np.column_stack([u, v])

    def undistort_pixels(self, uv_px: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Normalized undistorted coordinates (N, 2) of distorted pixels (N, 2).

        Fixed-point inversion of the distortion (as cv2.undistortPoints does);
        accurate to well below 1e-3 px inside the image for ordinary lenses.
        """
        uv = np.asarray(uv_px, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"uv_px: expected shape (N, 2), got {uv.shape}")
        yd = (uv[:, 1] - self.cy) / self.fy
        xd = (uv[:, 0] - self.cx - self.K[0, 1] * yd) / self.fx
        target = np.column_stack([xd, yd])
        if not self.has_distortion:
            return target
        d = np.zeros(14)
        d[: self.dist.size] = self.dist
        if np.any(d[2:4] != 0.0) or np.any(d[5:] != 0.0):
            xy = target.copy()
            for _ in range(iterations):
                xy = xy + (target - self.distort_normalized(xy))
            return xy
        # Radial k1, k2, k3 only (every preset, most calibrations): the same
        # fixed-point iteration on separate x, y arrays with the zero terms of
        # distort_normalized left out. Adding a zero term, or dividing by the
        # rational denominator 1.0, is exact in floating point, so the result is
        # bit-identical, at a third of the cost (the synthetic camera's setup
        # undistorts every sensor pixel).
        k1, k2, k3 = float(d[0]), float(d[1]), float(d[4])
        tx, ty = target[:, 0].copy(), target[:, 1].copy()
        out = np.empty_like(target)
        # In place on chunks that stay in cache, four scratch rows: the same
        # operations in the same order as
        #   r2 = x*x + y*y; r4 = r2*r2; radial = 1 + k1 r2 + k2 r4 + k3 (r4 r2)
        #   x, y = x + (tx - x radial), y + (ty - y radial)
        # (products commute exactly), so bit-identical, about 4x faster on the
        # 300k pixels of a sensor than whole-array temporaries (tested).
        chunk = 8192
        n = tx.size
        scratch = np.empty((4, min(chunk, n)))
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            txc, tyc = tx[s:e], ty[s:e]
            x, y = txc.copy(), tyc.copy()
            r2, r4, radial, t = (b[: e - s] for b in scratch)
            for _ in range(iterations):
                np.multiply(x, x, out=r2)
                np.multiply(y, y, out=t)
                r2 += t
                np.multiply(r2, r2, out=r4)
                np.multiply(r2, k1, out=radial)
                radial += 1.0
                np.multiply(r4, k2, out=t)
                radial += t
                np.multiply(r4, r2, out=t)
                t *= k3
                radial += t
                np.multiply(x, radial, out=t)
                np.subtract(txc, t, out=t)
                x += t
                np.multiply(y, radial, out=t)
                np.subtract(tyc, t, out=t)
                y += t
            out[s:e, 0] = x
            out[s:e, 1] = y
        return out

    def scaled(self, factor: float, name: str | None = None) -> CameraModel:
        """The same lens on a sensor read out at ``factor`` times the resolution."""
        if factor <= 0:
            raise ValueError(f"factor must be positive, got {factor}")
        K = self.K.copy()
        K[:2, :] *= factor
        # Pixel centres sit at integers: scaling keeps the image edges, not pixel 0.
        K[0, 2] = (self.cx + 0.5) * factor - 0.5
        K[1, 2] = (self.cy + 0.5) * factor - 0.5
        return CameraModel(
            width_px=round(self.width_px * factor),
            height_px=round(self.height_px * factor),
            K=K,
            dist=self.dist.copy(),
            name=name or f"{self.name}x{factor:g}",
        )


def _preset(name: str, w: int, h: int, hfov_deg: float, dist: tuple[float, ...]) -> CameraModel:
    f = (w / 2) / math.tan(math.radians(hfov_deg) / 2)
    K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
    return CameraModel(width_px=w, height_px=h, K=K, dist=np.array(dist), name=name)


#: Shipped presets: typical small-drone downward cameras. Square pixels,
#: principal point at the image centre, plumb-bob distortion (k1, k2, p1, p2, k3).
#: The figures are those of common modules, rounded; calibrate a real camera
#: (OpenCV or ROS YAML, see dynmarker.cameras.calibration) for real flights.
PRESETS: dict[str, CameraModel] = {
    # A 640×480 board camera (1/4" sensor, 3.6 mm M12 lens): ~70° horizontal,
    # ~55° vertical, fx ≈ 457 px, mild barrel distortion.
    "640x480": _preset("640x480", 640, 480, 70.0, (-0.08, 0.02, 0.0, 0.0, 0.0)),
    # A 1280×720 module (Raspberry Pi camera v2 class, 720p mode) with a
    # wider lens: ~80° horizontal, ~50° vertical, fx ≈ 763 px.
    "1280x720": _preset("1280x720", 1280, 720, 80.0, (-0.10, 0.03, 0.0, 0.0, 0.0)),
    # The paper's low-cost 320×240 WiFi camera (AR.Drone-era bottom camera
    # class): ~64° horizontal, ~50° vertical, fx ≈ 256 px.
    "320x240": _preset("320x240", 320, 240, 64.0, (-0.05, 0.0, 0.0, 0.0, 0.0)),
}


def preset(name: str) -> CameraModel:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown camera preset {name!r}; known: {', '.join(PRESETS)}") from None
