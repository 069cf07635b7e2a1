"""ArUco dictionaries: every OpenCV predefined one and custom files in OpenCV's own format,
the same for specs, the renderer, the detector and the web display's table."""

from __future__ import annotations

import json
import pathlib
import re

import cv2
import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.dictionaries import ARUCO_DICTIONARIES, PREDEFINED, canonical_name
from dynmarker.markers.render import aruco_bits, render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.vision.aruco import ArucoBoardDetector
from dynmarker.vision.dictionary_file import load_dictionary_file

ROOT = pathlib.Path(__file__).resolve().parents[2]
CAMERA = preset("640x480")
SCREEN = ScreenGeometry(width_px=800, height_px=600, px_per_mm=4.0)


def test_every_predefined_opencv_dictionary_is_known_with_its_size():
    names = {n for n in dir(cv2.aruco) if n.startswith("DICT_")}
    # OpenCV spells some twice (DICT_APRILTAG_36h11 and _36H11): one canonical name each.
    canon = {canonical_name(n) for n in names}
    assert canon == set(PREDEFINED)
    for name in PREDEFINED:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        assert ARUCO_DICTIONARIES[name] == (d.markerSize, d.bytesList.shape[0]), name
    assert canonical_name("DICT_APRILTAG_36H11") == "DICT_APRILTAG_36h11"
    with pytest.raises(ValueError, match="unknown ArUco dictionary 'DICT_9X9_5'.*DICT_APRILTAG"):
        canonical_name("DICT_9X9_5")


def test_the_display_page_knows_the_same_predefined_dictionaries():
    text = (ROOT / "display_web" / "protocol.js").read_text()
    block = text[text.index("export const ARUCO_DICTIONARIES") :]
    block = block[: block.index("});")]
    js = {m[0]: (int(m[1]), int(m[2])) for m in re.findall(r"(DICT_\w+): \[(\d+), (\d+)\]", block)}
    assert js == {n: ARUCO_DICTIONARIES[n] for n in PREDEFINED}


@pytest.mark.parametrize("name", sorted(PREDEFINED))
def test_rendered_boards_of_every_dictionary_are_detected_with_their_pose(name):
    n_ids = ARUCO_DICTIONARIES[name][1]
    ids = (0, n_ids // 2, n_ids - 1, 1)
    spec = ArucoBoard(
        dictionary=name, ids=ids, cols=2, rows=2, marker_length_mm=50.0, separation_mm=8.0
    )
    fb = render(spec, SCREEN)
    T_true = viewing_T_cam_marker(0.45, tilt_rad=0.15, yaw_rad=0.4)
    img = SyntheticCamera(CAMERA, SCREEN).capture(fb, T_true, rng=1)
    det = ArucoBoardDetector(CAMERA, name).detect(img, {7: spec.model_3d()}, 0.0)
    assert det is not None and det.config_id == 7, name
    assert sorted(det.markers_used) == sorted(ids)
    np.testing.assert_allclose(det.T_cam_marker[:3, 3], T_true[:3, 3], atol=0.01)


def _write_custom(path: pathlib.Path, n: int, size: int, seed: int, nest: str | None = None):
    d = cv2.aruco.extendDictionary(n, size, randomSeed=seed)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if nest is None:
        d.writeDictionary(fs)
    else:
        d.writeDictionary(fs, nest)
    fs.release()
    return d


@pytest.mark.parametrize(("ext", "nest"), [("yml", None), ("json", "board_dict"), ("xml", None)])
def test_custom_dictionary_file_as_opencv_writes_it(tmp_path, ext, nest):
    path = tmp_path / f"tutorial_{ext}.{ext}"
    ref = _write_custom(path, 12, 5, seed=3, nest=nest)
    d = load_dictionary_file(path)
    assert d.name == f"custom:tutorial_{ext}" and d.marker_size == 5 and d.n_ids == 12
    assert ARUCO_DICTIONARIES[d.name] == (5, 12)
    for i in range(12):
        ref_img = cv2.aruco.generateImageMarker(ref, i, 7, borderBits=1)
        assert (aruco_bits(d.name, i) == (ref_img > 127)).all()
    # The detector decodes what the renderer drew, as OpenCV's own dictionary would.
    spec = ArucoBoard(
        dictionary=d.name, ids=(11, 4), cols=2, rows=1, marker_length_mm=60.0, separation_mm=10.0
    )
    img = SyntheticCamera(CAMERA, SCREEN).capture(
        render(spec, SCREEN), viewing_T_cam_marker(0.5, tilt_rad=0.1), rng=2
    )
    det = ArucoBoardDetector(CAMERA, d.name).detect(img, {1: spec.model_3d()}, 0.0)
    assert det is not None and sorted(det.markers_used) == [4, 11]
    corners, ids, _ = cv2.aruco.ArucoDetector(ref).detectMarkers(img)
    assert sorted(ids.ravel().tolist()) == [4, 11]


def test_custom_dictionary_errors_name_file_and_field(tmp_path):
    good = tmp_path / "d.yml"
    _write_custom(good, 3, 4, seed=1)
    text = good.read_text()
    cases = {
        "short.yml": (text.replace('marker_2: "', 'marker_2: "01'), "field 'marker_2' must be 16"),
        "missing.yml": (re.sub(r"marker_1: .*\n", "", text), "missing field 'marker_1'"),
        "nosize.yml": (re.sub(r"markersize: .*\n", "", text), "missing field 'markersize'"),
        "bigsize.yml": (text.replace("markersize: 4", "markersize: 40"), "'markersize' must be in"),
    }
    for name, (body, words) in cases.items():
        p = tmp_path / name
        p.write_text(body)
        with pytest.raises(ValueError, match=re.escape(words)) as info:
            load_dictionary_file(p)
        assert name in str(info.value)
    with pytest.raises(ValueError, match="dictionary file not found"):
        load_dictionary_file(tmp_path / "nope.yml")
    # Same name, other bits: refused rather than silently changing what a name means.
    other = tmp_path / "again" / "d.yml"
    other.parent.mkdir()
    load_dictionary_file(good)
    _write_custom(other, 3, 4, seed=99)
    with pytest.raises(ValueError, match="different dictionary is already registered"):
        load_dictionary_file(other)
    json.loads(json.dumps(ARUCO_DICTIONARIES))  # still plain data
