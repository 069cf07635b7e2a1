"""CameraModel projection against OpenCV, presets and pose helpers."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dynmarker.geometry.camera import PRESETS, CameraModel, preset
from dynmarker.geometry.pose import (
    look_at_T_cam_marker,
    normal_angle_rad,
    rotation_angle_rad,
    viewing_T_cam_marker,
    yaw_error_rad,
)

DIST8 = np.array([-0.2, 0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005])


@pytest.mark.parametrize("dist", [np.zeros(5), PRESETS["640x480"].dist, DIST8])
def test_project_points_matches_cv2(dist):
    cam = CameraModel(640, 480, PRESETS["640x480"].K, dist)
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), rng.uniform(0.8, 3.0, 50)])
    uv_cv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(cam.project_points(p), uv_cv.reshape(-1, 2), atol=1e-6)
    # And back: undistorting the pixels gives the normalized rays.
    np.testing.assert_allclose(
        cam.undistort_pixels(cam.project_points(p)), p[:, :2] / p[:, 2:], atol=1e-7
    )


def test_project_points_rejects_points_behind():
    with pytest.raises(ValueError, match="z > 0"):
        preset("640x480").project_points(np.array([[0.0, 0.0, -1.0]]))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        preset("640x480").project_points(np.zeros(3))


def test_presets_are_realistic():
    for name, (w, h, hfov_lo, hfov_hi) in {
        "640x480": (640, 480, 60, 80),
        "1280x720": (1280, 720, 60, 90),
        "320x240": (320, 240, 55, 75),
    }.items():
        cam = preset(name)
        assert (cam.width_px, cam.height_px) == (w, h)
        assert hfov_lo < math.degrees(cam.hfov_rad) < hfov_hi
        assert cam.half_fov_min_rad == pytest.approx(min(cam.hfov_rad, cam.vfov_rad) / 2)
        assert abs(cam.dist[0]) < 0.2  # mild barrel, as small M12 / module lenses have
    with pytest.raises(ValueError, match="unknown camera preset"):
        preset("4k")


def test_scaled_camera_keeps_the_fov():
    cam = preset("640x480")
    big = cam.scaled(2.0)
    assert (big.width_px, big.height_px) == (1280, 960)
    assert big.hfov_rad == pytest.approx(cam.hfov_rad, abs=1e-9)


def test_viewing_pose_geometry():
    T = viewing_T_cam_marker(2.0)
    np.testing.assert_allclose(
        T, np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 2.0], [0, 0, 0, 1]]), atol=1e-12
    )
    T = viewing_T_cam_marker(2.0, tilt_rad=math.radians(40), tilt_azimuth_rad=0.7, yaw_rad=0.3)
    assert np.linalg.norm(T[:3, 3]) == pytest.approx(2.0)
    np.testing.assert_allclose(T[:2, 3], 0.0, atol=1e-12)  # the origin on the optical axis
    # The angle between the optical axis and the marker normal is the tilt.
    assert normal_angle_rad(np.eye(3), T[:3, :3]) == pytest.approx(math.radians(40))
    eye = -T[:3, :3].T @ T[:3, 3]
    assert eye[2] < 0  # in front of the screen
    with pytest.raises(ValueError):
        look_at_T_cam_marker(np.zeros(3), np.zeros(3))


def test_rotation_metrics():
    T1 = viewing_T_cam_marker(1.0, yaw_rad=0.0)
    T2 = viewing_T_cam_marker(1.0, yaw_rad=0.25)
    assert rotation_angle_rad(T1[:3, :3], T2[:3, :3]) == pytest.approx(0.25)
    assert abs(yaw_error_rad(T1[:3, :3], T2[:3, :3])) == pytest.approx(0.25)


def _plain_undistort(cam, uv: np.ndarray, iterations: int = 20) -> np.ndarray:
    yd = (uv[:, 1] - cam.cy) / cam.fy
    xd = (uv[:, 0] - cam.cx - cam.K[0, 1] * yd) / cam.fx
    target = np.column_stack([xd, yd])
    xy = target.copy()
    for _ in range(iterations):
        xy = xy + (target - cam.distort_normalized(xy))
    return xy


@pytest.mark.parametrize(
    "dist",
    [
        (-0.08, 0.02, 0.0, 0.0, 0.0),  # radial only: the fast path
        (-0.1, 0.03, 0.0, 0.0, 0.01),
        (-0.1, 0.03, 0.001, -0.002, 0.0),  # tangential: the general path
        (-0.1, 0.03, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0),  # rational: the general path
    ],
)
def test_radial_fast_undistort_is_bit_identical_to_the_general_iteration(dist):
    base = preset("640x480")
    cam = CameraModel(base.width_px, base.height_px, base.K, np.array(dist))
    u, v = np.meshgrid(np.arange(0.0, 640.0, 7.0), np.arange(0.0, 480.0, 5.0))
    uv = np.column_stack([u.ravel(), v.ravel()])
    np.testing.assert_array_equal(cam.undistort_pixels(uv), _plain_undistort(cam, uv))


def test_chunked_undistort_of_every_sensor_pixel_is_bit_identical():
    # The synthetic camera's use: every pixel of the sensor, many chunks of the
    # in-place iteration and a short last one.
    cam = preset("640x480")
    u, v = np.meshgrid(np.arange(640.0), np.arange(481.0))  # one row more: a ragged chunk
    uv = np.column_stack([u.ravel(), v.ravel()])
    np.testing.assert_array_equal(cam.undistort_pixels(uv), _plain_undistort(cam, uv))
    assert cam.undistort_pixels(uv[:0]).shape == (0, 2)
