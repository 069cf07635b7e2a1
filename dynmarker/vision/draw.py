"""Draw detections on camera frames (BGR) for videos, run records and the operator page."""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

from dynmarker.geometry.camera import CameraModel
from dynmarker.vision.results import Detection

#: BGR colours per family: orange for WhyCon, green for ArUco boards.
FAMILY_COLOURS: dict[str, tuple[int, int, int]] = {
    "whycon": (0, 140, 255),
    "aruco_board": (60, 200, 40),
}
_AXIS_COLOURS = ((0, 0, 255), (0, 200, 0), (255, 80, 0))  # x red, y green, z blue


def to_bgr(image: np.ndarray) -> np.ndarray:
    """A BGR uint8 copy of a gray (H, W) or BGR (H, W, 3) uint8 image."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise ValueError(f"image: expected uint8, got {getattr(image, 'dtype', type(image))}")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 3:
        return image.copy()
    raise ValueError(f"image: expected (H, W) or (H, W, 3), got shape {image.shape}")


def _project(
    camera: CameraModel, T_cam_marker: np.ndarray, p_marker: np.ndarray
) -> np.ndarray | None:
    p_cam = p_marker @ T_cam_marker[:3, :3].T + T_cam_marker[:3, 3]
    if np.any(p_cam[:, 2] <= 1e-3):
        return None
    return camera.project_points(p_cam)


def _pt(p: np.ndarray) -> tuple[int, int]:
    # Fixed-point drawing (shift=4) keeps sub-pixel positions on small markers.
    return (int(round(p[0] * 16)), int(round(p[1] * 16)))


def draw_detection(
    image: np.ndarray,
    detection: Detection,
    camera: CameraModel,
    *,
    axis_length_m: float | None = None,
    label: str | None = None,
) -> np.ndarray:
    """Draw one detection; returns a new BGR image.

    ArUco boards: each marker's outline (from ``image_points_px``, four
    corners per marker) with its id, and the board axes. WhyCon: the fitted
    outline points if present, the centre and the axes of the chosen normal.
    The label (default: family, config and distance) goes by the marker.
    """
    out = to_bgr(image)
    colour = FAMILY_COLOURS.get(detection.family, (255, 0, 255))
    T = detection.T_cam_marker
    pts = detection.image_points_px
    anchor = None
    if detection.family == "aruco_board" and pts is not None and len(pts) % 4 == 0:
        quads = np.asarray(pts, dtype=np.float64).reshape(-1, 4, 2)
        ids = list(detection.markers_used)
        for i, q in enumerate(quads):
            poly = np.array([_pt(p) for p in q], np.int32).reshape(-1, 1, 2)
            cv2.polylines(out, [poly], True, colour, 1, cv2.LINE_AA, 4)
            cv2.circle(out, _pt(q[0]), 3 * 16, (0, 0, 255), 1, cv2.LINE_AA, 4)  # first corner
            if i < len(ids):
                c = q.mean(axis=0)
                cv2.putText(
                    out,
                    str(ids[i]),
                    (int(c[0]) - 6, int(c[1]) + 4),
                    cv2.FONT_HERSHEY_PLAIN,
                    0.9,
                    (0, 0, 255),
                    1,
                    cv2.LINE_AA,
                )
        anchor = quads.reshape(-1, 2).min(axis=0)
        extent = float(np.ptp(quads.reshape(-1, 2), axis=0).max())
    elif pts is not None and len(pts):
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        poly = np.array([_pt(q) for q in p], np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [poly], True, colour, 1, cv2.LINE_AA, 4)
        anchor = p.min(axis=0)
        extent = float(np.ptp(p, axis=0).max())
    else:
        extent = 0.0
    centre = _project(camera, T, np.zeros((1, 3)))
    if centre is not None:
        cv2.drawMarker(
            out,
            (int(round(centre[0, 0])), int(round(centre[0, 1]))),
            colour,
            cv2.MARKER_CROSS,
            10,
            1,
            cv2.LINE_AA,
        )
        if anchor is None:
            anchor = centre[0] - 10
    # Axes: a third of the marker's extent unless told, in metres from the pose.
    if axis_length_m is None:
        d = max(detection.distance_m, 1e-3)
        axis_length_m = max(0.3 * extent * d / camera.fx, 0.01) if extent else 0.05 * d
    ends = _project(camera, T, np.vstack([np.zeros(3), np.eye(3) * axis_length_m]))
    if ends is not None:
        axes = range(3) if detection.yaw_observable else (2,)
        for k in axes:
            cv2.line(out, _pt(ends[0]), _pt(ends[k + 1]), _AXIS_COLOURS[k], 2, cv2.LINE_AA, 4)
    if label is None:
        cfg = "?" if detection.config_id is None else str(detection.config_id)
        label = f"{detection.family} cfg {cfg} {detection.distance_m:.2f} m"
    if anchor is not None:
        org = (max(0, int(anchor[0])), max(12, int(anchor[1]) - 6))
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    return out


def draw_detections(
    image: np.ndarray,
    detections: Iterable[Detection | None],
    camera: CameraModel,
    *,
    status: str | None = None,
) -> np.ndarray:
    """Draw every detection (None entries are skipped) and an optional status line."""
    out = to_bgr(image)
    for det in detections:
        if det is not None:
            out = draw_detection(out, det, camera)
    if status:
        cv2.putText(
            out,
            status,
            (6, out.shape[0] - 8),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 0),
            3,
            cv2.LINE_AA,
        )
        cv2.putText(
            out,
            status,
            (6, out.shape[0] - 8),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
    return out
