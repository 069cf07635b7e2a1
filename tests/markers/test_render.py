import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from dynmarker.markers.render import SpecDoesNotFitError, render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard, Blank, WhyCon

LAPTOP = ScreenGeometry(width_px=1920, height_px=1080, px_per_mm=1920 / 293.5)


def _detect(img: np.ndarray, dictionary: str = "DICT_4X4_50"):
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    corners, ids, _ = cv2.aruco.ArucoDetector(d).detectMarkers(img)
    return corners, ([] if ids is None else sorted(int(i) for i in ids.ravel()))


def test_board_is_detected_with_all_ids_where_the_model_says():
    spec = ArucoBoard(ids=(0, 1, 2, 3, 4, 5), cols=3, rows=2, marker_length_mm=50, separation_mm=10)
    img = render(spec, LAPTOP)
    corners, ids = _detect(img)
    assert ids == [0, 1, 2, 3, 4, 5]
    model = spec.model_3d()
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    corners, found, _ = cv2.aruco.ArucoDetector(d).detectMarkers(img)
    for c, marker_id in zip(corners, found.ravel(), strict=True):
        # Model corners in screen pixels (pixel-edge convention); OpenCV reports
        # corners at the outermost black pixel centres, i.e. within ~1 px.
        p_px = model.corners_marker_m[int(marker_id)][:, :2] * 1000 * LAPTOP.px_per_mm
        p_px += np.array([LAPTOP.width_px / 2, LAPTOP.height_px / 2])
        assert np.abs(c[0] - p_px).max() < 1.5


def test_rotated_and_offset_board_model_matches_detection():
    spec = ArucoBoard(
        ids=(11,), marker_length_mm=60, rotation_deg=90, center_offset_mm=(40.0, -20.0)
    )
    img = render(spec, LAPTOP)
    corners, ids = _detect(img)
    assert ids == [11]
    p_px = spec.model_3d().corners_marker_m[11][:, :2] * 1000 * LAPTOP.px_per_mm
    p_px += np.array([960.0, 540.0])
    # OpenCV's corner order follows the marker's own orientation, as ours does.
    assert np.abs(corners[0][0] - p_px).max() < 1.5


def test_whycon_ring_has_the_commanded_radii():
    spec = WhyCon(outer_diameter_mm=120, inner_diameter_mm=60)
    img = render(spec, LAPTOP)
    ppmm = LAPTOP.px_per_mm
    row = img[540]
    dark = np.flatnonzero(row == 0)
    # Outer extent of the dark run and the white hole in the middle.
    assert abs((dark.max() - dark.min() + 1) - 120 * ppmm) <= 1.0
    assert row[960] == 255
    assert img.dtype == np.uint8 and img.shape == (1080, 1920)


def test_blank_is_white():
    img = render(Blank(), LAPTOP)
    assert img.min() == 255


def test_too_large_is_refused_naming_the_sizes():
    with pytest.raises(SpecDoesNotFitError, match=r"needs 180\.0 x 180\.0 mm.*293\.5 x 165\.1 mm"):
        render(WhyCon(outer_diameter_mm=150, inner_diameter_mm=75), LAPTOP)


def test_specs_validate():
    with pytest.raises(ValidationError, match="must be smaller"):
        WhyCon(outer_diameter_mm=50, inner_diameter_mm=60)
    with pytest.raises(ValidationError, match="needs 4"):
        ArucoBoard(ids=(1, 2, 3), cols=2, rows=2, marker_length_mm=10)
    with pytest.raises(ValidationError, match="unknown ArUco dictionary"):
        ArucoBoard(ids=(1,), marker_length_mm=10, dictionary="DICT_9X9_1")
    with pytest.raises(ValidationError, match="outside"):
        ArucoBoard(ids=(50,), marker_length_mm=10)


def test_axis_aligned_fast_path_equals_the_general_rule():
    # The fast path must give the very pixels of the per-pixel rule (the one
    # render.js implements) for every multiple of 90 degrees, offsets included.
    from dynmarker.markers import render as R

    rng = np.random.default_rng(7)
    screen = ScreenGeometry(width_px=640, height_px=400, px_per_mm=3.7)
    checked = 0
    for _ in range(40):
        cols, rows = int(rng.integers(1, 4)), int(rng.integers(1, 4))
        spec = ArucoBoard(
            ids=tuple(int(i) for i in rng.choice(50, cols * rows, replace=False)),
            cols=cols,
            rows=rows,
            marker_length_mm=float(rng.uniform(5, 30)),
            separation_mm=float(rng.uniform(0, 8)),
            rotation_deg=float(rng.choice([0, 90, 180, 270, -90, 360])),
            center_offset_mm=(float(rng.uniform(-10, 10)), float(rng.uniform(-10, 10))),
        )
        try:
            R.check_fits(spec, screen)
        except SpecDoesNotFitError:
            continue
        rows_sl, cols_sl = R._window(spec, screen)
        fast = R._render_board_axis_aligned(spec, screen, rows_sl, cols_sl)
        general = R._render_board_general(spec, screen, rows_sl, cols_sl)
        assert np.array_equal(fast, general), spec
        checked += 1
    assert checked >= 20
