"""``run --dictionary``: AprilTag and custom-file boards, rendered and filmed with the
synthetic camera, read back through the `run` CLI with the right pose; the marker a static
run looks for is printed at start."""

from __future__ import annotations

import json
import pathlib

import cv2
import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.station.cli import station_main
from dynmarker.station.print_marker import static_spec

CAMERA = preset("640x480")
SCREEN = screen_preset("tablet").geometry()
T_TRUE = viewing_T_cam_marker(0.9, tilt_rad=0.12, yaw_rad=0.5)


def _calibration(d: pathlib.Path) -> pathlib.Path:
    cal = d / "camera.yaml"
    fs = cv2.FileStorage(str(cal), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", CAMERA.K)
    fs.write("distortion_coefficients", CAMERA.dist.reshape(1, -1))
    fs.release()
    return cal


def _video(d: pathlib.Path, spec, n: int = 5) -> pathlib.Path:
    synth = SyntheticCamera(CAMERA, SCREEN)
    fb = render(spec, SCREEN)
    path = d / "board.mkv"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480), False)
    for i in range(n):
        w.write(synth.capture(fb, T_TRUE, rng=i))
    w.release()
    return path


def _run(argv, capsys):
    rc = station_main(["run", *argv, "--json"])
    cap = capsys.readouterr()
    lines = cap.out.strip().splitlines()
    return rc, (json.loads(lines[-1]) if lines else None), cap.err


def _poses(rec: pathlib.Path) -> list[np.ndarray]:
    rows = [json.loads(x) for x in (rec / "results.jsonl").read_text().splitlines()]
    return [np.array(r["T_cam_marker"]) for r in rows if r["T_cam_marker"] is not None]


@pytest.mark.parametrize("name", ["DICT_APRILTAG_36h11", "DICT_ARUCO_ORIGINAL"])
def test_run_reads_a_board_of_another_dictionary(tmp_path, capsys, name):
    spec = static_spec("tablet", "aruco", name)
    assert spec.dictionary == name
    video, cal = _video(tmp_path, spec), _calibration(tmp_path)
    argv = ["--camera", str(video), "--calibration", str(cal), "--display", "static"]
    argv += ["--marker", "aruco", "--dictionary", name, "--pace", "fast"]
    rc, summary, err = _run([*argv, "--record", str(tmp_path / "rec")], capsys)
    assert rc == 0 and summary["paired"] == 5, err
    assert f"static display: looking for an ArUco board, {name}" in err
    for T in _poses(tmp_path / "rec"):
        np.testing.assert_allclose(T[:3, 3], T_TRUE[:3, 3], atol=0.02)
    # The recording remembers the dictionary: its replay needs no --dictionary.
    rc, replay, err = _run(["--camera", str(tmp_path / "rec")], capsys)
    assert rc == 0 and replay["replay_mismatches"] == [] and replay["paired"] == 5, err
    # The default dictionary does not see this board at all.
    rc, other, _ = _run([*argv[:-4], "--pace", "fast"], capsys)
    assert rc == 0 and other["detections"] == 0


def test_run_reads_a_custom_dictionary_file(tmp_path, capsys):
    ref = cv2.aruco.extendDictionary(6, 6, randomSeed=11)
    dict_file = tmp_path / "my_board_dict.yml"
    fs = cv2.FileStorage(str(dict_file), cv2.FILE_STORAGE_WRITE)
    ref.writeDictionary(fs)
    fs.release()
    spec = static_spec("tablet", "aruco", str(dict_file))
    assert spec.dictionary == "custom:my_board_dict"
    video, cal = _video(tmp_path, spec), _calibration(tmp_path)
    # OpenCV with the original dictionary reads the rendered marker: the bits are the file's.
    first = cv2.VideoCapture(str(video)).read()[1]
    _, ids, _ = cv2.aruco.ArucoDetector(ref).detectMarkers(first)
    assert ids is not None and sorted(ids.ravel().tolist()) == sorted(spec.ids)
    argv = ["--camera", str(video), "--calibration", str(cal), "--display", "static"]
    argv += ["--marker", "aruco", "--dictionary", str(dict_file), "--pace", "fast"]
    rc, summary, err = _run(argv, capsys)
    assert rc == 0 and summary["paired"] == 5, err


def test_bad_dictionary_options_exit_2(tmp_path, capsys):
    video = _video(tmp_path, static_spec("tablet", "aruco", None), n=1)
    base = ["--camera", str(video), "--calibration", str(_calibration(tmp_path))]
    rc, _, err = _run([*base, "--display", "static", "--dictionary", "DICT_9X9_50"], capsys)
    assert rc == 2 and "unknown ArUco dictionary 'DICT_9X9_50'" in err
    bad = tmp_path / "bad_dict.yml"
    bad.write_text('%YAML:1.0\nmarkersize: 4\nmarker_0: "0101"\n')
    rc, _, err = _run([*base, "--display", "static", "--dictionary", str(bad)], capsys)
    assert rc == 2 and "field 'marker_0' must be 16 characters" in err
    ok = tmp_path / "ok_dict.yml"
    fs = cv2.FileStorage(str(ok), cv2.FILE_STORAGE_WRITE)
    cv2.aruco.extendDictionary(2, 4, randomSeed=1).writeDictionary(fs)
    fs.release()
    rc, _, err = _run([*base, "--display", "web", "--dictionary", str(ok)], capsys)
    assert rc == 2 and "custom dictionary needs --display static" in err
