"""The calibration corpus (tests/cameras/calib_corpus/): files in the public formats
users bring (OpenCV's tutorial output old and new, FileStorage XML, ROS and ROS 2
camera_info, lists as Python writes them), written for this project with made-up but
realistic numbers, plus broken and implausible ones.

Each file goes through the loader and through ``dynmarker-station run``: good ones load
(and run prints what it read), bad ones exit 2 with a message naming the problem, and
nothing ever ends in a traceback."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import cv2
import numpy as np
import pytest

from dynmarker.cameras.calibration import CalibrationError, load_calibration
from dynmarker.station.cli import station_main

CORPUS = pathlib.Path(__file__).parent / "calib_corpus"

#: file -> (width, height, fx, cx, distortion model, number of coefficients, warning or None)
GOOD = {
    "opencv_tutorial_out_camera_data.yml": (640, 480, 648.129, 319.5, "plumb_bob", 5, None),
    "opencv_tutorial_current.yml": (1280, 720, 912.236, 641.219, "plumb_bob", 5, None),
    "opencv_storage.xml": (640, 480, 531.403, 321.861, "plumb_bob", 5, None),
    "ros_camera_info.yaml": (640, 480, 421.95036, 322.51288, "plumb_bob", 5, None),
    "ros_rational_polynomial.yaml": (1280, 720, 605.730, 639.319, "rational_polynomial", 8, None),
    "ros_8_coefficients_no_model.yaml": (
        1280,
        720,
        605.730,
        639.319,
        "rational_polynomial",
        8,
        None,
    ),
    "ros2_camera_info_echo.yaml": (640, 480, 462.137, 320.415, "plumb_bob", 5, None),
    "python_nested_list.yaml": (640, 480, 503.2, 318.7, "plumb_bob", 5, None),
    "python_nested_list_flow.yaml": (640, 480, 503.2, 318.7, "plumb_bob", 5, None),
    "python_nested_list.json": (640, 480, 503.2, 318.7, "plumb_bob", 5, None),
    "python_flat_list.json": (640, 480, 503.2, 318.7, "plumb_bob", 5, None),
    "suspicious_principal_point_off_centre.yml": (
        640,
        480,
        498.6,
        439.8,
        "plumb_bob",
        5,
        "principal point (cx 439.8, cy 251.2) is (+119.8, +11.2) px from the centre",
    ),
}

#: file -> words the error must contain
BAD = {
    "opencv_storage_nan.xml": "field 'camera_matrix' has NaN or inf",
    "python_json_nan.json": "field 'camera_matrix' has NaN or inf",
    "opencv_tutorial_fisheye.yml": "fisheye calibration (fisheye_model: 1)",
    "ros_plumb_bob_with_8_coefficients.yaml": (
        "distortion_model plumb_bob has 4 or 5 coefficients but 'distortion_coefficients' has 8"
    ),
    "projection_matrix_as_camera_matrix.yaml": "'camera_matrix' must be 3x3, got 3x4",
    "implausible_cx_outside_image.yml": (
        "principal point (cx 3056, cy 239.5) px is outside the declared 640x480 image"
    ),
    "implausible_focal_1e-9.yml": "fx 1e-09, fy 1e-09 px give a 180.0 x 180.0 deg field of view",
    "implausible_K_for_640x480_size_320x240.yml": (
        "(cx 319.5, cy 239.5) px is at the edge of the declared 320x240 image;"
        " this K looks made for a 640x480 image"
    ),
}


def _byte_cases(d: pathlib.Path) -> dict[str, tuple[pathlib.Path, str]]:
    """Files broken at the byte level, made from a good corpus file at test time."""
    good = (CORPUS / "ros_camera_info.yaml").read_bytes()
    cases = {
        "bom": (d / "bom.yaml", b"\xef\xbb\xbf" + good, "UTF-8 byte-order mark (BOM)"),
        "nul": (d / "nul.yaml", good[:40] + b"\x00\x00" + good[40:], "NUL bytes (first at 40)"),
        "empty": (d / "empty.yaml", b"", "is empty"),
        "blank": (d / "blank.yaml", b"\n  \n", "is empty"),
        "utf16": (d / "utf16.yaml", "x: 1\n".encode("utf-16"), "UTF-16"),
    }
    out = {}
    for key, (path, data, words) in cases.items():
        path.write_bytes(data)
        out[key] = (path, words.replace("(first at 40)", "(first at byte 40)"))
    (d / "calib_dir").mkdir()
    out["directory"] = (d / "calib_dir", "is a directory, not a calibration file")
    out["missing"] = (d / "nope.yaml", "calibration file not found")
    return out


def test_the_corpus_is_complete():
    assert sorted(p.name for p in CORPUS.iterdir()) == sorted([*GOOD, *BAD])


@pytest.mark.parametrize("name", sorted(GOOD))
def test_good_files_load_with_their_numbers(name):
    w, h, fx, cx, model, n_dist, warning = GOOD[name]
    loaded = load_calibration(CORPUS / name)
    cam = loaded.camera
    assert (cam.width_px, cam.height_px) == (w, h)
    assert cam.fx == pytest.approx(fx, abs=1e-3) and cam.cx == pytest.approx(cx, abs=1e-3)
    assert loaded.distortion_model == model and cam.dist.size == n_dist
    if warning is None:
        assert loaded.warnings == ()
    else:
        assert len(loaded.warnings) == 1 and warning in loaded.warnings[0]


def test_nested_and_flat_lists_give_the_same_camera():
    cams = [
        load_calibration(CORPUS / n).camera
        for n in (
            "python_nested_list.yaml",
            "python_nested_list_flow.yaml",
            "python_nested_list.json",
            "python_flat_list.json",
        )
    ]
    for c in cams[1:]:
        np.testing.assert_array_equal(c.K, cams[0].K)
        np.testing.assert_array_equal(c.dist, cams[0].dist)
    np.testing.assert_allclose(cams[0].dist, [-0.0412, 0.0731, 0.0, 0.0, -0.0215])


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_files_are_named_errors(name):
    with pytest.raises(CalibrationError) as info:
        load_calibration(CORPUS / name)
    assert BAD[name] in str(info.value) and name in str(info.value)


def test_byte_level_breakage_is_named(tmp_path):
    for path, words in _byte_cases(tmp_path).values():
        with pytest.raises(CalibrationError) as info:
            load_calibration(path)
        assert words in str(info.value) and str(path) in str(info.value), str(info.value)


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> pathlib.Path:
    """Two grey 640x480 frames: enough for run to open a camera and read a frame."""
    path = tmp_path_factory.mktemp("corpus") / "grey.mkv"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480), False)
    for _ in range(2):
        w.write(np.full((480, 640), 128, np.uint8))
    w.release()
    return path


def _run(video, calibration, capsys) -> tuple[int, str]:
    argv = ["run", "--camera", str(video), "--calibration", str(calibration)]
    rc = station_main([*argv, "--display", "static", "--pace", "fast", "--max-frames", "1"])
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(GOOD))
def test_run_prints_what_it_read_from_good_files(name, video, capsys):
    w, h, fx, _cx, model, _n, warning = GOOD[name]
    rc, err = _run(video, CORPUS / name, capsys)
    assert f"calibration {CORPUS / name}: {w}x{h} px, fx {fx:.1f}" in err
    assert f"{model} distortion" in err
    # The grey video is 640x480: other sizes load, then stop at the first frame.
    assert rc == (0 if (w, h) == (640, 480) else 3), err
    assert ("warning: calibration" in err) == (warning is not None)
    if warning:
        assert warning in err


@pytest.mark.parametrize("name", sorted(BAD))
def test_run_exits_2_naming_the_problem(name, video, capsys):
    rc, err = _run(video, CORPUS / name, capsys)
    assert rc == 2 and BAD[name] in err and "Traceback" not in err


def test_run_exits_2_on_byte_level_breakage(video, tmp_path, capsys):
    for path, words in _byte_cases(tmp_path).values():
        rc, err = _run(video, path, capsys)
        assert rc == 2 and words in err, err


def test_no_traceback_in_a_real_process(video, tmp_path):
    """The installed entry point's own process: stderr has the message, not a traceback."""
    cases = [CORPUS / "opencv_storage_nan.xml", _byte_cases(tmp_path)["bom"][0]]
    for cal in cases:
        entry = "import sys; from dynmarker.station.cli import station_main as m; sys.exit(m())"
        cmd = [sys.executable, "-c", entry, "run", "--camera", str(video)]
        cmd += ["--calibration", str(cal), "--display", "static"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr and str(cal) in proc.stderr
