"""``dynmarker-station print-marker``: PDF, SVG and PNG at true size. The PNG, taken as
paper at its dpi and filmed with the synthetic camera, gives the project's own detector
the pose of the page at the true distance (a print at the wrong scale would not)."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from PIL import Image

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.station.cli import station_main
from dynmarker.station.print_marker import layout, static_spec
from dynmarker.vision.aruco import ArucoBoardDetector
from dynmarker.vision.whycon import WhyConDetector

CAMERA = preset("640x480")
DPI = 150


def _print(tmp_path, capsys, *options):
    out = tmp_path / "m"
    rc = station_main(["print-marker", "--out", str(out), "--dpi", str(DPI), *options])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    return out, cap.out


def _detect_on_paper(png_path, spec, T_cam_page, family):
    gray = cv2.imread(str(png_path), cv2.IMREAD_GRAYSCALE)
    h, w = gray.shape
    ppmm = DPI / 25.4
    paper = ScreenGeometry(width_px=w, height_px=h, px_per_mm=ppmm)
    img = SyntheticCamera(CAMERA, paper).capture(gray, T_cam_page, rng=0)
    # The marker sits where the page layout put it: its offset from the page centre.
    cx_mm, cy_mm = layout(spec).marker_centre_mm
    offset = (cx_mm - w / 2 / ppmm, cy_mm - h / 2 / ppmm)
    model = spec.model_copy(update={"center_offset_mm": offset}).model_3d()
    if family == "whycon":
        return WhyConDetector(CAMERA).detect(img, {0: model}, 0.0)
    return ArucoBoardDetector(CAMERA, spec.dictionary).detect(img, {0: model}, 0.0)


@pytest.mark.parametrize(
    ("options", "family", "distance_m"),
    [
        ((), "whycon", 1.2),
        (("--marker", "aruco", "--dictionary", "DICT_APRILTAG_36h11"), "aruco_board", 0.8),
        (("--marker", "aruco"), "aruco_board", 0.8),
    ],
)
def test_printed_png_is_detected_at_its_printed_size(tmp_path, capsys, options, family, distance_m):
    out, text = _print(tmp_path, capsys, *options)
    marker = "aruco" if family == "aruco_board" else "whycon"
    dictionary = options[-1] if "--dictionary" in options else None
    spec = static_spec("tablet", marker, dictionary)
    assert "marker: " in text and f"wrote {out}.png" in text and f"wrote {out}.pdf" in text
    with Image.open(f"{out}.png") as im:
        # PNG stores pixels per metre: 150 dpi is 5906 px/m, 150.012 dpi.
        assert im.info["dpi"] == pytest.approx((DPI, DPI), abs=0.02)
    T_true = viewing_T_cam_marker(distance_m, tilt_rad=0.15, yaw_rad=0.3)
    det = _detect_on_paper(f"{out}.png", spec, T_true, family)
    assert det is not None and det.family == family
    err = np.linalg.norm(det.T_cam_marker[:3, 3] - T_true[:3, 3])
    assert err < 0.01 * distance_m, f"page pose {err * 1000:.1f} mm off at {distance_m} m"


def test_png_pixels_and_vector_pages_have_the_true_size(tmp_path, capsys):
    out, _ = _print(tmp_path, capsys)
    spec = static_spec("tablet", "whycon", None)
    page = layout(spec)
    gray = cv2.imread(f"{out}.png", cv2.IMREAD_GRAYSCALE)
    k = DPI / 25.4
    # Pixels are exactly 25.4 / dpi mm; the page ends on a whole pixel (the last part dropped).
    assert (
        abs(gray.shape[0] - page.height_mm * k) < 1 and abs(gray.shape[1] - page.width_mm * k) < 1
    )
    # The ring's black extent along the row through its centre: the outer diameter.
    cx, cy = (round(v * k) for v in page.marker_centre_mm)
    row = gray[cy] < 128
    xs = np.flatnonzero(row[: cx + 1])
    left = xs.min()
    right = cx + np.flatnonzero(row[cx:]).max()
    assert (right - left + 1) / k == pytest.approx(spec.outer_diameter_mm, abs=2 / k)
    svg = (tmp_path / "m.svg").read_text()
    assert f'width="{page.width_mm:.3f}mm"' in svg and f'height="{page.height_mm:.3f}mm"' in svg
    r_outer = float(re.search(r'<circle [^>]*r="([\d.]+)" fill="#000"', svg).group(1))
    assert 2 * r_outer == pytest.approx(spec.outer_diameter_mm, abs=1e-3)
    pdf = (tmp_path / "m.pdf").read_bytes()
    box = re.search(rb"/MediaBox \[ *0 +0 +([\d.]+) +([\d.]+) *\]", pdf)
    assert box is not None
    w_pt, h_pt = float(box.group(1)), float(box.group(2))
    assert w_pt == pytest.approx(page.width_mm / 25.4 * 72, abs=0.05)
    assert h_pt == pytest.approx(page.height_mm / 25.4 * 72, abs=0.05)


def test_any_spec_as_json_and_bad_specs(tmp_path, capsys):
    spec = '{"kind": "whycon", "outer_diameter_mm": 80, "inner_diameter_mm": 40}'
    out, text = _print(tmp_path, capsys, "--spec", spec, "--formats", "svg")
    assert "outer diameter 80.0 mm, inner 40.0 mm" in text
    assert (tmp_path / "m.svg").exists() and not (tmp_path / "m.png").exists()
    bad = [
        (["--spec", '{"kind": "whycon", "outer_diameter_mm": 80}'], "inner_diameter_mm"),
        (["--spec", '{"kind": "blank"}'], "nothing to print"),
        (["--spec", str(tmp_path / "none.json")], "No such file"),
        (["--formats", "gif"], "unknown gif"),
        (["--dictionary", "DICT_9X9_1", "--marker", "aruco"], "unknown ArUco dictionary"),
    ]
    for args, words in bad:
        rc = station_main(["print-marker", "--out", str(tmp_path / "x"), *args])
        err = capsys.readouterr().err
        assert rc == 2 and words in err and "Traceback" not in err, (args, err)
