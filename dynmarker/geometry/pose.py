"""Pose helpers for tests, benchmarks and the simulator: pure numpy, no OpenCV.

Frames: the marker frame has x right, y down the screen, z into the screen;
the camera frame x right, y down, z along the optical axis (OpenCV). A camera
looking straight at the screen from distance d has ``T_cam_marker`` equal to
a pure translation (0, 0, d).
"""

from __future__ import annotations

import math

import numpy as np

from dynmarker.geometry.transforms import make_T, rot_x, rot_y


def look_at_T_cam_marker(
    eye_marker_m: np.ndarray,
    target_marker_m: np.ndarray | None = None,
    up_marker: np.ndarray | None = None,
) -> np.ndarray:
    """T_cam_marker (4, 4) of a camera at ``eye_marker_m`` (3,) looking at the target (3,).

    ``up_marker`` (3,) is the direction that should point up in the image
    (default: marker -y, so a facing camera sees the screen upright). The
    camera must be in front of the screen (eye z < target z is not required,
    but eye and target must differ and up must not be parallel to the view).
    """
    eye = np.asarray(eye_marker_m, dtype=np.float64).ravel()
    target = np.zeros(3) if target_marker_m is None else np.asarray(target_marker_m, float).ravel()
    up = np.array([0.0, -1.0, 0.0]) if up_marker is None else np.asarray(up_marker, float).ravel()
    if eye.shape != (3,) or target.shape != (3,) or up.shape != (3,):
        raise ValueError("eye, target and up must each have shape (3,)")
    z = target - eye
    n = np.linalg.norm(z)
    if n < 1e-12:
        raise ValueError("eye and target coincide")
    z = z / n
    y = -(up - np.dot(up, z) * z)
    ny = np.linalg.norm(y)
    if ny < 1e-9:
        raise ValueError("up_marker is parallel to the viewing direction")
    y = y / ny
    x = np.cross(y, z)
    R_marker_cam = np.column_stack([x, y, z])
    R_cam_marker = R_marker_cam.T
    return make_T(R_cam_marker, -R_cam_marker @ eye)


def viewing_T_cam_marker(
    distance_m: float,
    *,
    tilt_rad: float = 0.0,
    tilt_azimuth_rad: float = 0.0,
    yaw_rad: float = 0.0,
    target_marker_m: np.ndarray | None = None,
) -> np.ndarray:
    """A camera ``distance_m`` from the target, its line of sight tilted from the normal.

    ``tilt_rad`` is the angle between the line of sight and the screen
    normal; ``tilt_azimuth_rad`` turns the direction of the tilt about the
    normal (0: the camera moves towards marker -y, i.e. up the screen);
    ``yaw_rad`` rolls the camera about its optical axis. The target (default
    the marker origin) is on the optical axis, at the image centre.
    """
    if distance_m <= 0:
        raise ValueError(f"distance_m must be positive, got {distance_m}")
    target = np.zeros(3) if target_marker_m is None else np.asarray(target_marker_m, float).ravel()
    # Direction from target to eye: the normal towards the viewer (-z), tilted.
    d = np.array([0.0, -math.sin(tilt_rad), -math.cos(tilt_rad)])
    c, s = math.cos(tilt_azimuth_rad), math.sin(tilt_azimuth_rad)
    d = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
    eye = target + distance_m * d
    T = look_at_T_cam_marker(eye, target)
    if yaw_rad != 0.0:
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        R_roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        T = make_T(R_roll @ T[:3, :3], R_roll @ T[:3, 3])
    return T


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of the rotation taking R_a to R_b (both (3, 3)), radians in [0, π]."""
    R = np.asarray(R_a, float).T @ np.asarray(R_b, float)
    c = max(-1.0, min(1.0, (float(R.trace()) - 1.0) / 2.0))
    return math.acos(c)


def normal_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle between the marker normals (z axes) of two rotations (3, 3), radians."""
    za = np.asarray(R_a, float)[:, 2]
    zb = np.asarray(R_b, float)[:, 2]
    c = max(-1.0, min(1.0, float(np.dot(za, zb))))
    return math.acos(c)


def yaw_error_rad(R_true: np.ndarray, R_est: np.ndarray) -> float:
    """Rotation about the marker normal between truth and estimate, wrapped to (-π, π]."""
    R = np.asarray(R_true, float).T @ np.asarray(R_est, float)
    return math.atan2(R[1, 0], R[0, 0])


def rot_xy(tilt_x_rad: float, tilt_y_rad: float) -> np.ndarray:
    """R = rot_x(a) @ rot_y(b): a convenience for small test perturbations."""
    return rot_x(tilt_x_rad) @ rot_y(tilt_y_rad)
