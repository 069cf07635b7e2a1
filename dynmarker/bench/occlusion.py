"""Partial occluders painted on a camera image with known geometry: glare, a landing leg, a shadow.

The synthetic camera renders the screen, the ground and a Gaussian glare
spot; what it does not render is a hard occluder covering part of the
marker. This module paints one on the captured 8-bit image, in linear light
(gamma ``gamma``), from the marker's true pose, so the covered fraction is
known exactly:

* ``glare``: a saturating bright disc (the sun's reflection on the glass at
  its worst), centred on the ring's band, its area ``fraction`` of the
  marker's outer disk;
* ``leg``: a dark bar entering from outside (a landing leg or a propeller
  arm in the camera's view); it covers the circular segment of the outer
  disk beyond a chord (``fraction`` of the disk's area) and runs on outward;
* ``shadow``: everything beyond such a chord (marker and ground) darkened to
  ``shadow_factor`` of its radiance (a shadow on the glass and the ground).

The occluder is defined in the marker plane and projected with the camera
model (distortion included), then anti-aliased (drawn at 4x sub-pixel
precision and blurred by the camera's 0.6 px optics). Its edges are not
noisy; the image's own noise stays under it.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from dynmarker.geometry.camera import CameraModel

KINDS = ("glare", "leg", "shadow")


def segment_chord_distance(fraction: float) -> float:
    """Distance of a chord from a unit circle's centre cutting off ``fraction`` of its area."""
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must be in (0, 1), got {fraction}")
    lo, hi = 0.0, math.pi  # central angle theta of the segment: area = (theta - sin theta) / 2
    for _ in range(60):
        th = 0.5 * (lo + hi)
        if (th - math.sin(th)) / (2 * math.pi) < fraction:
            lo = th
        else:
            hi = th
    th = 0.5 * (lo + hi)
    # theta up to pi covers fractions up to 0.5: larger ones are the other side.
    return math.cos(th / 2.0)


def occluder_polygon_marker_m(
    kind: str, fraction: float, center_m: np.ndarray, radius_m: float, angle_rad: float
) -> np.ndarray:
    """The occluder's outline in the marker plane (N, 3), metres (z = 0)."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    c = np.asarray(center_m, float)[:2]
    u = np.array([math.cos(angle_rad), math.sin(angle_rad)])  # towards the occluder
    v = np.array([-u[1], u[0]])
    if kind == "glare":
        r = radius_m * math.sqrt(fraction)
        a = np.linspace(0, 2 * math.pi, 64, endpoint=False)
        mid = c + 0.75 * radius_m * u  # on the ring's band
        pts = mid + r * np.column_stack([np.cos(a), np.sin(a)])
    else:
        d = segment_chord_distance(fraction) * radius_m
        far = 6.0 * radius_m
        half = math.sqrt(max(radius_m**2 - d**2, 0.0))
        if kind == "leg":
            # A bar as wide as the chord, from the chord outward.
            w = half
        else:
            w = far  # a half-plane (within a big square)
        pts = np.array(
            [c + d * u - w * v, c + d * u + w * v, c + far * u + w * v, c + far * u - w * v]
        )
    return np.column_stack([pts, np.zeros(len(pts))])


def paint_occluder(
    image: np.ndarray,
    camera: CameraModel,
    T_cam_marker: np.ndarray,
    center_marker_m: np.ndarray,
    outer_radius_m: float,
    kind: str,
    fraction: float,
    angle_rad: float,
    *,
    gamma: float = 2.2,
    glare_radiance: float = 1.0,
    leg_radiance: float = 0.03,
    shadow_factor: float = 0.3,
    blur_sigma_px: float = 0.6,
) -> np.ndarray:
    """A copy of ``image`` (uint8 (H, W)) with the occluder painted on; see the module doc."""
    if image.dtype != np.uint8 or image.ndim != 2:
        raise ValueError(f"image: expected uint8 (H, W), got {image.dtype} {image.shape}")
    poly_m = occluder_polygon_marker_m(kind, fraction, center_marker_m, outer_radius_m, angle_rad)
    p_cam = poly_m @ T_cam_marker[:3, :3].T + T_cam_marker[:3, 3]
    p_cam[:, 2] = np.maximum(p_cam[:, 2], 1e-3)  # far corners of a half-plane behind the camera
    px, _ = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), camera.K, camera.dist)
    px = px.reshape(-1, 2)
    h, w = image.shape
    shift = 4
    pts = np.round(np.clip(px, -4 * w, 5 * w) * (1 << shift)).astype(np.int32)
    cover = np.zeros((h, w), np.float32)
    cv2.fillPoly(cover, [pts.reshape(-1, 1, 2)], 1.0, lineType=cv2.LINE_AA, shift=shift)
    if blur_sigma_px > 0:
        cover = cv2.GaussianBlur(cover, (0, 0), blur_sigma_px)
    lin = (image.astype(np.float32) / 255.0) ** gamma
    if kind == "glare":
        lin = lin * (1 - cover) + cover * glare_radiance
    elif kind == "leg":
        lin = lin * (1 - cover) + cover * leg_radiance
    else:
        lin = lin * (1 - cover * (1 - shadow_factor))
    out = 255.0 * np.clip(lin, 0.0, 1.0) ** (1.0 / gamma)
    return np.round(out).astype(np.uint8)
