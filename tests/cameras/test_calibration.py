"""Calibration loaders: OpenCV FileStorage and ROS camera_info YAML, and their errors."""

from __future__ import annotations

import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from dynmarker.cameras.calibration import (
    CalibrationError,
    load_camera,
    load_opencv_yaml,
    load_ros_camera_info,
)

ROS_YAML = """\
image_width: 1280
image_height: 720
camera_name: down_cam
camera_matrix:
  rows: 3
  cols: 3
  data: [700.5, 0.0, 641.2, 0.0, 702.0, 359.4, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.12, 0.034, 0.001, -0.002, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [700.5, 0, 641.2, 0, 0, 702.0, 359.4, 0, 0, 0, 1, 0]
"""


def _write_opencv(path, K, dist, w=640, h=480, skip=()):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if "image_width" not in skip:
        fs.write("image_width", w)
    if "image_height" not in skip:
        fs.write("image_height", h)
    if "camera_matrix" not in skip:
        fs.write("camera_matrix", K)
    if "distortion_coefficients" not in skip:
        fs.write("distortion_coefficients", dist)
    fs.release()


K640 = np.array([[455.0, 0.0, 318.5], [0.0, 456.0, 241.0], [0.0, 0.0, 1.0]])
D640 = np.array([[-0.081, 0.021, 0.0005, -0.0003, 0.002]])


def test_opencv_yaml_round_trip(tmp_path):
    f = tmp_path / "calibration.yml"
    _write_opencv(f, K640, D640)
    cam = load_camera(f)
    np.testing.assert_array_equal(cam.K, K640)
    np.testing.assert_array_equal(cam.dist, D640.ravel())
    assert (cam.width_px, cam.height_px) == (640, 480)
    assert cam.name == "calibration"
    assert load_opencv_yaml(f, name="x").name == "x"
    # FOV from the intrinsics: 2 atan(w/2 / f) within the half-pixel convention.
    assert cam.hfov_rad == pytest.approx(2 * math.atan(320 / 455.0), abs=2e-3)


def test_opencv_xml_is_read_too(tmp_path):
    f = tmp_path / "calibration.xml"
    _write_opencv(f, K640, D640)
    assert load_camera(f).fx == 455.0


def test_ros_camera_info(tmp_path):
    f = tmp_path / "down_cam.yaml"
    f.write_text(ROS_YAML)
    for cam in (load_camera(f), load_ros_camera_info(f)):
        assert (cam.width_px, cam.height_px) == (1280, 720)
        assert cam.fx == 700.5 and cam.fy == 702.0 and cam.cx == 641.2 and cam.cy == 359.4
        np.testing.assert_allclose(cam.dist, [-0.12, 0.034, 0.001, -0.002, 0.0])
        assert cam.name == "down_cam"
        assert cam.vfov_rad == pytest.approx(
            math.atan2(359.9, 702.0) + math.atan2(720 - 0.5 - 359.4, 702.0)
        )


def test_missing_file(tmp_path):
    with pytest.raises(CalibrationError, match="not found") as e:
        load_camera(tmp_path / "nope.yaml")
    assert "nope.yaml" in str(e.value)
    assert isinstance(e.value, ValueError)


@pytest.mark.parametrize(
    "field", ["image_width", "image_height", "camera_matrix", "distortion_coefficients"]
)
def test_opencv_missing_field_is_named(tmp_path, field):
    f = tmp_path / "c.yml"
    _write_opencv(f, K640, D640, skip=(field,))
    with pytest.raises(CalibrationError, match=f"missing field '{field}'"):
        load_opencv_yaml(f)


def test_malformed_yaml(tmp_path):
    f = tmp_path / "broken.yaml"
    f.write_text("image_width: [1, 2\n  : : foo\n")
    with pytest.raises(CalibrationError, match="broken.yaml: not a readable"):
        load_camera(f)


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            "data: [700.5, 0.0, 641.2, 0.0, 702.0, 359.4, 0.0, 0.0, 1.0]",
            "data: [700.5, 0.0, 641.2, 0.0, 702.0, 359.4]",
            "camera_matrix",
        ),
        (
            "data: [700.5, 0.0, 641.2, 0.0, 702.0, 359.4, 0.0, 0.0, 1.0]",
            "data: [-700.5, 0.0, 641.2, 0.0, 702.0, 359.4, 0.0, 0.0, 1.0]",
            "fx, fy > 0",
        ),
        (
            "data: [700.5, 0.0, 641.2, 0.0, 702.0, 359.4, 0.0, 0.0, 1.0]",
            "data: [700.5, 0.0, foo, 0.0, 702.0, 359.4, 0.0, 0.0, 1.0]",
            "camera_matrix.data",
        ),
        ("distortion_model: plumb_bob", "distortion_model: equidistant", "distortion_model"),
        ("image_width: 1280", "image_width: -3", "image_width"),
        ("image_height: 720\n", "", "missing field 'image_height'"),
        (
            "data: [-0.12, 0.034, 0.001, -0.002, 0.0]",
            "data: [-0.12, 0.034, 0.001]",
            "distortion_coefficients",
        ),
    ],
)
def test_ros_malformed_fields_are_named(tmp_path, old, new, message):
    f = tmp_path / "ros.yaml"
    assert old in ROS_YAML
    f.write_text(ROS_YAML.replace(old, new, 1))
    with pytest.raises(CalibrationError, match=message):
        load_camera(f)


def test_top_level_not_a_mapping(tmp_path):
    f = tmp_path / "list.yaml"
    f.write_text("- 1\n- 2\n")
    with pytest.raises(CalibrationError, match="list.yaml"):
        load_camera(f)


def test_geometry_import_pulls_in_no_cv2():
    code = (
        "import sys; import dynmarker.cameras.calibration, dynmarker.geometry.camera, "
        "dynmarker.geometry.pose; print('cv2' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
