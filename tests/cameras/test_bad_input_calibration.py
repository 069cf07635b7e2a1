"""Calibration files with NaN, infinities or impossible numbers: a CalibrationError
(a ValueError) naming the file and the field. (Missing fields, malformed YAML and
ROS files are in tests/geometry/test_calibration.py.)"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dynmarker.cameras.calibration import load_camera


def write(path, K, dist=None, size=(640, 480)):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", size[0])
    fs.write("image_height", size[1])
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", np.zeros((1, 5)) if dist is None else dist)
    fs.release()


def K_good():
    return np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])


@pytest.mark.parametrize(
    ("where", "value", "message"),
    [
        ((0, 0), np.nan, "NaN or inf"),
        ((1, 1), np.inf, "NaN or inf"),
        ((0, 2), -np.inf, "NaN or inf"),
        ((0, 0), -500.0, "not a camera matrix"),
        ((1, 1), 0.0, "not a camera matrix"),
        ((2, 2), 7.0, "not a camera matrix"),
    ],
)
def test_bad_camera_matrix_is_named(tmp_path, where, value, message):
    K = K_good()
    K[where] = value
    path = tmp_path / "cam.yaml"
    write(path, K)
    with pytest.raises(ValueError, match=message) as info:
        load_camera(path)
    assert "camera_matrix" in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_distortion_is_refused(tmp_path, value):
    dist = np.zeros((1, 5))
    dist[0, 1] = value
    path = tmp_path / "cam.yaml"
    write(path, K_good(), dist)
    with pytest.raises(ValueError, match="distortion") as info:
        load_camera(path)
    assert str(path) in str(info.value)


def test_absurd_image_size_is_refused_by_name(tmp_path):
    path = tmp_path / "huge.yaml"
    write(path, K_good(), size=(1_000_000_000, 480))
    with pytest.raises(ValueError, match=r"huge\.yaml.*1000000000x480 exceeds 32768 px"):
        load_camera(path)
