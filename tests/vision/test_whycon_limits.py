"""WhyCon at its limit: occlusion, 70 deg views, small rings, several rings in view.

Rendered with the synthetic camera (known ground truth); occluders painted
with ``dynmarker.bench.occlusion`` from the true pose.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.bench.occlusion import (
    occluder_polygon_marker_m,
    paint_occluder,
    segment_chord_distance,
)
from dynmarker.bench.perception_eval import DEGRADATIONS, capture_kwargs, view_for_size
from dynmarker.geometry.camera import preset
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import WhyCon
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.vision.whycon import WhyConDetector

CAM = preset("640x480")
SCREEN = ScreenGeometry(width_px=1920, height_px=1080, px_per_mm=5.0)  # 384 x 216 mm
SPEC = WhyCon(outer_diameter_mm=150, inner_diameter_mm=75)  # ratio 0.5
OTHER = WhyCon(outer_diameter_mm=150, inner_diameter_mm=105)  # ratio 0.7
MODELS = {1: SPEC.model_3d(), 2: OTHER.model_3d()}
REALISTIC = DEGRADATIONS["realistic"]


@pytest.fixture(scope="module")
def sc() -> SyntheticCamera:
    return SyntheticCamera(CAM, SCREEN)


@pytest.fixture(scope="module")
def fb() -> np.ndarray:
    return render(SPEC, SCREEN)


def rel_err(det, T: np.ndarray, model=MODELS[1]) -> float:
    truth = T[:3, :3] @ model.center_marker_m + T[:3, 3]
    return float(np.linalg.norm(det.extra["center_cam_m"] - truth) / np.linalg.norm(truth))


def capture(sc, fb, T, seed, deg=REALISTIC):
    rng = np.random.default_rng(seed)
    return sc.capture(fb, T, rng=rng, **capture_kwargs(deg, CAM, T, 0.15, rng))


def test_occluder_covers_the_stated_fraction():
    # A chord at 0.404 R cuts off 25 % of a disk, at 0.687 R 10 %: the segment's area
    # (theta - sin theta) / 2 with theta = 2 acos(d).
    for frac, d_expect in ((0.25, 0.4040), (0.10, 0.6870)):
        d = segment_chord_distance(frac)
        assert d == pytest.approx(d_expect, abs=1e-3)
        th = 2 * math.acos(d)
        assert (th - math.sin(th)) / (2 * math.pi) == pytest.approx(frac, abs=1e-6)
    import cv2

    # The painted glare disc on a head-on view covers 10 % of the ring's disk.
    poly = occluder_polygon_marker_m("glare", 0.10, np.zeros(3), 1.0, 0.0)[:, :2]
    assert cv2.contourArea(poly.astype(np.float32)) == pytest.approx(0.1 * math.pi, rel=0.01)
    with pytest.raises(ValueError, match="kind"):
        occluder_polygon_marker_m("smoke", 0.1, np.zeros(3), 1.0, 0.0)


@pytest.mark.parametrize(
    ("kind", "fraction"), [("glare", 0.10), ("leg", 0.25), ("shadow", 0.25), ("glare", 0.25)]
)
def test_tracked_ring_survives_partial_occlusion(sc, fb, kind, fraction):
    """One clean frame to acquire, then the occluded frame: the ring is kept, accurate."""
    m = MODELS[1]
    T0 = view_for_size(CAM, 0.15, 40, tilt_deg=15, tilt_azimuth_rad=0.7, yaw_rad=0.3)
    T1 = T0.copy()
    T1[0, 3] += 0.01  # the vehicle drifted ~1.3 px
    results = {}
    for effort in (True, False):
        det = WhyConDetector(CAM, track_effort=effort, cold_occlusion_tries=3 if effort else 0)
        assert det.detect(capture(sc, fb, T0, 1), MODELS, 0.0) is not None
        img = paint_occluder(
            capture(sc, fb, T1, 2), CAM, T1, m.center_marker_m, 0.075, kind, fraction, 2.0
        )
        results[effort] = det.detect(img, MODELS, 0.033)
    d = results[True]
    assert d is not None and d.config_id == 1
    assert rel_err(d, T1) < 0.02
    # Without the extra effort (tracking window, occlusion-tolerant fits) it is lost.
    assert results[False] is None


def test_occluded_fit_of_a_foreign_ring_is_not_kept(sc):
    """The occlusion-tolerant fit needs a ratio that names a model: a 0.7 ring tracked
    with only the 0.5 model searched is never kept when occluded."""
    fb_other = render(OTHER, SCREEN)
    T = view_for_size(CAM, 0.15, 40, tilt_deg=10)
    det = WhyConDetector(CAM)
    assert det.detect(capture(sc, fb_other, T, 3), MODELS, 0.0).config_id == 2
    m = MODELS[2]
    img = paint_occluder(
        capture(sc, fb_other, T, 4), CAM, T, m.center_marker_m, 0.075, "leg", 0.25, 1.0
    )
    assert det.detect(img, {1: MODELS[1]}, 0.033) is None


def test_70_degree_view_clean(sc, fb):
    """60 px seen 70 deg off the normal, clean camera: found cold, accurate, one normal right."""
    for seed in range(3):
        rng = np.random.default_rng(seed)
        az = float(rng.uniform(0, 6.28))
        T = view_for_size(CAM, 0.15, 60, tilt_deg=70, tilt_azimuth_rad=az, yaw_rad=0.4)
        img = capture(sc, fb, T, 10 + seed, DEGRADATIONS["clean"])
        d = WhyConDetector(CAM).detect(img, MODELS, 0.0, track=False)
        assert d is not None and d.config_id == 1
        assert rel_err(d, T) < 0.02
        n = T[:3, 2]
        best = min(
            math.degrees(math.acos(min(1.0, abs(float(d.extra[k] @ n)))))
            for k in ("normal_cam", "normal_cam_alt")
        )
        assert best < 3.0


@pytest.mark.parametrize("camera_name", ["640x480", "320x240"])
def test_70_degree_view_realistic_gives_a_correct_pose(fb, camera_name):
    """60 px seen 70 deg off the normal on the default rig's camera conditions (glare
    spot on the band, contrast lost to the angle, rolling shutter, JPEG), any tilt
    direction and in-plane rotation, on both rigs' cameras: found cold with the pose
    within 5 % and the right config in at least 9 of 10 frames, never a wrong one, and
    the primary normal the true one (within 3 deg; the other is ~40 deg off).
    (Before the steep-view work: 3 in 10 found; without the inner-support rule the
    "facing" fallback gives the wrong normal in some of these frames.)"""
    cam = preset(camera_name)
    sc_ = SyntheticCamera(cam, SCREEN)
    correct = 0
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        T = view_for_size(
            cam,
            0.15,
            60,
            tilt_deg=70,
            tilt_azimuth_rad=float(rng.uniform(0, 2 * math.pi)),
            yaw_rad=float(rng.uniform(-math.pi, math.pi)),
        )
        rng = np.random.default_rng(seed)
        img = sc_.capture(fb, T, rng=rng, **capture_kwargs(REALISTIC, cam, T, 0.15, rng))
        d = WhyConDetector(cam).detect(img, MODELS, 0.0, track=False)
        if d is not None:
            assert d.config_id == 1 and rel_err(d, T) < 0.05
            cos_n = min(1.0, abs(float(d.extra["normal_cam"] @ T[:3, 2])))
            assert math.degrees(math.acos(cos_n)) < 3.0, d.extra["ambiguity"]
            correct += 1
    assert correct >= 9


def test_70_degree_view_with_glare_in_the_middle_of_the_band(sc, fb):
    """The glare spot centred on the band, at four places round it, 60 and 90 px: the
    ring is broken open and found by the cold robust fit, its pose within 3 %."""
    from dynmarker.sim.synthetic_camera import Glare

    for k, d_px in enumerate((60, 90, 60, 90)):
        T = view_for_size(CAM, 0.15, d_px, tilt_deg=70, tilt_azimuth_rad=0.3 + k, yaw_rad=0.2)
        rng = np.random.default_rng(k)
        kw = capture_kwargs(REALISTIC, CAM, T, 0.15, rng)
        b = 0.7 + 1.6 * k
        kw["glare"] = Glare((0.045 * math.cos(b), 0.045 * math.sin(b)), 0.019, 0.6)
        det = WhyConDetector(CAM)
        d = det.detect(sc.capture(fb, T, rng=rng, **kw), MODELS, 0.0, track=False)
        assert d is not None and d.config_id == 1
        assert rel_err(d, T) < 0.03
        assert d.extra["occluded"]


def test_every_ring_in_view_is_returned_at_60_degrees(sc):
    """detect_all at a steep view: both rings (ratios 0.5 and 0.7) with their configs."""
    a, b, fb2 = _two_rings(0.7)
    models = {1: a.model_3d(), 2: b.model_3d()}
    for seed, az in ((1, 0.0), (2, 1.2)):
        T = view_for_size(CAM, 0.3, 120, tilt_deg=60, tilt_azimuth_rad=az)
        img = capture(sc, fb2, T, seed, DEGRADATIONS["clean"])
        dets = WhyConDetector(CAM).detect_all(img, models, 0.0)
        assert sorted(d.config_id for d in dets) == [1, 2]
        for d in dets:
            assert rel_err(d, T, models[d.config_id]) < 0.03


@pytest.mark.parametrize("d_px", [8.0, 9.0])
def test_small_ring_clean(sc, fb, d_px):
    T = view_for_size(CAM, 0.15, d_px, tilt_deg=10)
    hits = 0
    for seed in range(5):
        d = WhyConDetector(CAM).detect(
            capture(sc, fb, T, seed, DEGRADATIONS["clean"]), MODELS, 0.0, track=False
        )
        hits += d is not None and d.config_id == 1 and rel_err(d, T) < 0.05
    assert hits == 5


def _two_rings(foreign_ratio: float, foreign_mm: float = 120.0):
    """Screen with the expected ring (100 mm, ratio 0.5) left and a foreign one right."""
    a = WhyCon(outer_diameter_mm=80, inner_diameter_mm=40, center_offset_mm=(-90.0, 0.0))
    b = WhyCon(
        outer_diameter_mm=foreign_mm,
        inner_diameter_mm=foreign_mm * foreign_ratio,
        center_offset_mm=(80.0, 0.0),
    )
    fb2 = np.minimum(render(a, SCREEN), render(b, SCREEN))
    return a, b, fb2


def test_every_ring_in_view_is_returned(sc):
    a, b, fb2 = _two_rings(0.7)
    T = view_for_size(CAM, 0.15, 40, tilt_deg=10)
    img = capture(sc, fb2, T, 5, DEGRADATIONS["clean"])
    models = {1: a.model_3d(), 2: b.model_3d()}
    dets = WhyConDetector(CAM).detect_all(img, models, 0.0)
    assert sorted(d.config_id for d in dets) == [1, 2]
    for d in dets:
        assert rel_err(d, T, models[d.config_id]) < 0.02
    # The single-ring API returns the expected one whichever is searched.
    for cid in (1, 2):
        d = WhyConDetector(CAM).detect(img, {cid: models[cid]}, 0.0)
        assert d is not None and d.config_id == cid
        assert rel_err(d, T, models[cid]) < 0.02


def test_a_larger_foreign_ring_never_lends_its_geometry(sc):
    """A foreign ring (ratio 0.6, larger, so searched first) names no model; the expected
    ring (0.5) is returned, never the foreign one scaled by the expected model."""
    a, _, fb2 = _two_rings(0.6, foreign_mm=130.0)
    T = view_for_size(CAM, 0.15, 40, tilt_deg=10)
    ma = a.model_3d()
    for seed in range(3):
        img = capture(sc, fb2, T, 20 + seed, DEGRADATIONS["clean"])
        det = WhyConDetector(CAM)
        d = det.detect(img, {1: ma}, 0.0, track=False)
        assert d is not None and d.config_id == 1
        assert rel_err(d, T, ma) < 0.02
        # detect_all sees both; the foreign one is unnamed and listed after.
        dets = WhyConDetector(CAM).detect_all(img, {1: ma}, 0.0)
        assert [x.config_id for x in dets] == [1, None]


def test_unnamed_ring_needs_contrast():
    """A ring whose ratio (0.36) names no model is returned (config None) only when it
    stands out by twice ``min_contrast``: 55 grey levels pass 2 x 20, not 2 x 30."""
    import cv2

    from dynmarker.geometry.camera import CameraModel

    img = np.full((480, 640), 155, np.uint8)
    cv2.circle(img, (320, 240), 40, 100, -1, cv2.LINE_AA)
    cv2.circle(img, (320, 240), 14, 155, -1, cv2.LINE_AA)
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    pinhole = CameraModel(CAM.width_px, CAM.height_px, CAM.K, np.zeros(5))
    d = WhyConDetector(pinhole, gamma=1.0).detect(img, MODELS, 0.0, track=False)
    assert d is not None and d.config_id is None
    assert d.diameter_ratio == pytest.approx(0.35, abs=0.03)
    strict = WhyConDetector(pinhole, gamma=1.0, min_contrast=30.0)
    assert strict.detect(img, MODELS, 0.0, track=False) is None
    assert strict.rejections["unnamed_contrast"] >= 1
