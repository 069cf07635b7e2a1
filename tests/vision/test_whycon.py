"""WhyCon detector on synthetic camera images with known ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.geometry.camera import CameraModel, preset
from dynmarker.geometry.transforms import make_T, rot_x, rot_y
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Blank, WhyCon
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.vision.whycon import WhyConDetector, search_thresholds

CAM = preset("640x480")  # with the preset's barrel distortion
# A 13.3" full-HD laptop panel, 294 x 166 mm.
SCREEN = ScreenGeometry(
    width_px=1920, height_px=1080, px_per_mm=math.hypot(1920, 1080) / (13.3 * 25.4)
)
SPEC_A = WhyCon(outer_diameter_mm=100, inner_diameter_mm=50)  # config 1, ratio 0.5
SPEC_B = WhyCon(outer_diameter_mm=100, inner_diameter_mm=70)  # config 2, ratio 0.7
MODELS = {1: SPEC_A.model_3d(), 2: SPEC_B.model_3d()}


@pytest.fixture(scope="module")
def sc() -> SyntheticCamera:
    return SyntheticCamera(CAM, SCREEN)


@pytest.fixture(scope="module")
def fb_a() -> np.ndarray:
    return render(SPEC_A, SCREEN)


@pytest.fixture(scope="module")
def fb_b() -> np.ndarray:
    return render(SPEC_B, SCREEN)


@pytest.fixture(scope="module")
def fb_blank() -> np.ndarray:
    return render(Blank(), SCREEN)


def dist_for_diameter(d_px: float, outer_m: float = 0.1) -> float:
    return CAM.fx * outer_m / d_px


def pose(dist_m: float, tilt_deg: float = 0.0, axis: str = "x", off=(0.0, 0.0)) -> np.ndarray:
    """T_cam_marker: the marker at ``dist_m`` along the ray (off_x, off_y, 1), tilted."""
    R = (rot_x if axis == "x" else rot_y)(math.radians(tilt_deg))
    ray = np.array([off[0], off[1], 1.0])
    return make_T(R, ray / np.linalg.norm(ray) * dist_m)


def circle_centre_cam(T: np.ndarray, spec: WhyCon = SPEC_A) -> np.ndarray:
    c = spec.model_3d().center_marker_m
    return T[:3, :3] @ c + T[:3, 3]


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b) / float(np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def test_threshold_search_spreads_out_in_linear_light():
    t = search_thresholds(2.2)
    assert t[:5] == [168, 202, 148, 186, 123]  # 60 % second: glare on the ring
    assert len(t) == len(set(t)) and all(0 < v < 255 for v in t)
    assert len(t) > 40  # eventually covers the whole range finely
    assert search_thresholds(1.0)[:3] == [102, 153, 76]  # 0.3 * 255 = 76.5 rounds to even


@pytest.mark.parametrize("d_px, max_rel_err", [(60, 0.005), (30, 0.005), (20, 0.005), (14, 0.01)])
def test_position_error_across_distance(sc, fb_a, d_px, max_rel_err):
    T = pose(dist_for_diameter(d_px), off=(0.1, -0.05))
    truth = circle_centre_cam(T)
    det = WhyConDetector(CAM)
    for seed in range(4):
        d = det.detect(sc.capture(fb_a, T, rng=seed), MODELS, t_capture_s=float(seed))
        assert d is not None
        assert d.family == "whycon" and d.yaw_observable is False
        assert d.config_id == 1
        assert d.t_capture_s == float(seed)
        err = np.linalg.norm(d.extra["center_cam_m"] - truth) / np.linalg.norm(truth)
        assert err < max_rel_err
        assert d.outer_diameter_px == pytest.approx(d_px, rel=0.05)
        assert d.diameter_ratio == pytest.approx(0.5, abs=0.05)
        # Facing the camera: the marker origin is the circle centre, yaw zero.
        assert np.allclose(d.t_cam_marker_m, truth, rtol=0, atol=max_rel_err * T[2, 3] * 2)


@pytest.mark.parametrize("axis, off", [("x", (0.15, 0.1)), ("y", (-0.2, 0.05))])
def test_tilt_40_normal_and_perspective_corrected_centre(sc, fb_a, axis, off):
    T = pose(dist_for_diameter(60), tilt_deg=40, axis=axis, off=off)
    truth = circle_centre_cam(T)
    centre_px = CAM.project_points(truth[None])[0]
    det = WhyConDetector(CAM)
    for seed in range(3):
        d = det.detect(sc.capture(fb_a, T, rng=seed), MODELS, 0.0, track=False)
        assert d is not None and d.config_id == 1
        # Two concentric circles decide the two-fold ambiguity at this size and tilt.
        assert d.extra["ambiguity"] == "concentric"
        assert angle_deg(d.extra["normal_cam"], T[:3, 2]) < 2.0
        assert angle_deg(d.T_cam_marker[:3, 2], T[:3, 2]) < 2.0
        assert angle_deg(d.extra["normal_cam_alt"], T[:3, 2]) > 30.0
        err_c = np.linalg.norm(d.extra["center_px"] - centre_px)
        err_e = np.linalg.norm(d.extra["ellipse_center_px"] - centre_px)
        assert err_c < 0.1
        # Outer diameter: the major axis (~ the head-on size); the minor axis
        # shrinks by the cosine of the angle between normal and line of sight.
        cos_view = float(T[:3, 2] @ truth) / np.linalg.norm(truth)
        assert d.outer_diameter_px == pytest.approx(60, rel=0.05)
        assert d.extra["minor_diameter_px"] == pytest.approx(60 * cos_view, rel=0.05)
        # The raw ellipse centre is measurably off: the correction matters here.
        assert err_e > 0.25
        assert np.linalg.norm(d.extra["center_cam_m"] - truth) < 0.005 * T[2, 3]


def test_big_close_tilted_ring(sc, fb_a):
    # Strong perspective: the disk's centroid is far from the ring's (~15 px).
    T = pose(dist_for_diameter(250), tilt_deg=40)
    d = WhyConDetector(CAM).detect(sc.capture(fb_a, T, rng=0), MODELS, 0.0)
    assert d is not None and d.config_id == 1
    assert np.linalg.norm(d.extra["center_cam_m"] - circle_centre_cam(T)) < 0.002 * T[2, 3]
    assert angle_deg(d.extra["normal_cam"], T[:3, 2]) < 1.0


def test_clipped_white_is_flagged(sc, fb_a):
    T = pose(dist_for_diameter(40), tilt_deg=20)
    normal = WhyConDetector(CAM).detect(sc.capture(fb_a, T, rng=0), MODELS, 0.0)
    over = WhyConDetector(CAM).detect(sc.capture(fb_a, T, rng=0, exposure=2.5), MODELS, 0.0)
    assert normal is not None and over is not None
    assert normal.extra["saturated"] is False and over.extra["saturated"] is True
    assert over.quality <= 0.5 * normal.quality + 1e-9


def test_blur_and_noise(fb_a):
    noisy = SyntheticCamera(CAM, SCREEN, blur_sigma_px=1.5, read_noise=0.02, seed=3)
    T = pose(dist_for_diameter(25), tilt_deg=25, off=(-0.1, 0.1))
    truth = circle_centre_cam(T)
    det = WhyConDetector(CAM)
    errs = []
    for seed in range(4):
        d = det.detect(noisy.capture(fb_a, T, rng=seed, motion_blur_px=(1.5, 0.5)), MODELS, 0.0)
        assert d is not None and d.config_id == 1
        errs.append(np.linalg.norm(d.extra["center_cam_m"] - truth) / np.linalg.norm(truth))
    assert max(errs) < 0.01


@pytest.mark.parametrize("d_px, tilt_deg", [(10, 0.0), (12, 40.0)])
def test_small_rings_are_detected(sc, fb_a, d_px, tilt_deg):
    T = pose(dist_for_diameter(d_px), tilt_deg=tilt_deg)
    det = WhyConDetector(CAM)
    found = 0
    for seed in range(20):
        d = det.detect(sc.capture(fb_a, T, rng=seed), MODELS, 0.0, track=False)
        if d is not None:
            found += 1
            assert np.linalg.norm(d.extra["center_cam_m"] - T[:3, 3]) < 0.03 * T[2, 3]
    assert found >= 19


def test_small_ring_filling_the_screen_is_detected():
    # The controller's default: the largest ring that fits, its quiet zone at
    # the screen's edge. Far away, blur then nearly joins the ring to the
    # mid-grey ground around the screen; the detector must keep them apart.
    screen = ScreenGeometry(
        width_px=1920, height_px=1080, px_per_mm=math.hypot(1920, 1080) / (15.6 * 25.4)
    )
    spec = WhyCon(outer_diameter_mm=150, inner_diameter_mm=75)
    sc15 = SyntheticCamera(CAM, screen)
    fb = render(spec, screen)
    for d_px, tilt_deg in ((10, 0.0), (11, 40.0)):
        T = pose(dist_for_diameter(d_px, 0.15), tilt_deg=tilt_deg)
        det = WhyConDetector(CAM)
        found = sum(
            det.detect(sc15.capture(fb, T, rng=k), {1: spec.model_3d()}, 0.05 * k) is not None
            for k in range(20)
        )
        assert found >= 19, (d_px, tilt_deg, found)


def test_blank_screen_after_a_detection_returns_none(sc, fb_a, fb_blank):
    T = pose(dist_for_diameter(40), tilt_deg=10)
    det = WhyConDetector(CAM)
    assert det.detect(sc.capture(fb_a, T, rng=0), MODELS, 0.0) is not None
    for k in range(3):  # the display goes blank between configs
        assert det.detect(sc.capture(fb_blank, T, rng=k + 1), MODELS, 0.1 * (k + 1)) is None
    d = det.detect(sc.capture(fb_a, T, rng=9), MODELS, 0.5)
    assert d is not None and d.t_capture_s == 0.5


def test_tracking_gives_the_cold_result(sc, fb_a):
    tracked, cold = WhyConDetector(CAM), WhyConDetector(CAM)
    for k in range(6):
        T = pose(dist_for_diameter(30 + 4 * k), tilt_deg=5 * k, off=(0.02 * k, -0.01 * k))
        img = sc.capture(fb_a, T, rng=k)
        a = tracked.detect(img, MODELS, float(k), track=True)
        b = cold.detect(img, MODELS, float(k), track=False)
        assert a is not None and b is not None
        np.testing.assert_allclose(a.T_cam_marker, b.T_cam_marker, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.extra["center_px"], b.extra["center_px"], atol=1e-9)
        assert a.config_id == b.config_id == 1


def test_ratio_names_the_config(sc, fb_a, fb_b):
    T = pose(dist_for_diameter(40), tilt_deg=20)
    det = WhyConDetector(CAM)
    da = det.detect(sc.capture(fb_a, T, rng=1), MODELS, 0.0, track=False)
    db = det.detect(sc.capture(fb_b, T, rng=2), MODELS, 0.0, track=False)
    assert (
        da is not None and da.config_id == 1 and da.diameter_ratio == pytest.approx(0.5, abs=0.03)
    )
    assert (
        db is not None and db.config_id == 2 and db.diameter_ratio == pytest.approx(0.7, abs=0.03)
    )
    # A ring whose ratio matches no model is not reported as a WhyCon.
    assert det.detect(sc.capture(fb_a, T, rng=3), {2: MODELS[2]}, 0.0) is None


def test_lens_distortion_is_undone(sc, fb_a):
    T = pose(dist_for_diameter(30), off=(0.5, 0.3))  # near the image corner
    truth = circle_centre_cam(T)
    img = sc.capture(fb_a, T, rng=0)
    d = WhyConDetector(CAM).detect(img, MODELS, 0.0)
    pinhole = CameraModel(CAM.width_px, CAM.height_px, CAM.K, np.zeros(5))
    d_naive = WhyConDetector(pinhole).detect(img, MODELS, 0.0)
    assert d is not None and d_naive is not None
    err = np.linalg.norm(d.extra["center_cam_m"] - truth)
    err_naive = np.linalg.norm(d_naive.extra["center_cam_m"] - truth)
    assert err < 0.005 * T[2, 3]
    assert err_naive > 3 * err


def test_model_offset_places_the_screen_origin(sc):
    spec = WhyCon(outer_diameter_mm=80, inner_diameter_mm=40, center_offset_mm=(50.0, -20.0))
    fb = render(spec, SCREEN)
    T = pose(dist_for_diameter(40, 0.08))
    d = WhyConDetector(CAM).detect(sc.capture(fb, T, rng=0), {5: spec.model_3d()}, 0.0)
    assert d is not None and d.config_id == 5
    truth = circle_centre_cam(T, spec)
    err_c = np.linalg.norm(d.extra["center_cam_m"] - truth)
    assert err_c < 0.005 * T[2, 3]
    # True yaw is zero, so the origin is off only by the offset (54 mm) turned
    # by the normal's error (a few degrees head-on, where the normal is weak).
    tilt_err = math.radians(angle_deg(d.extra["normal_cam"], T[:3, 2]))
    off_m = np.linalg.norm(spec.model_3d().center_marker_m)
    assert np.linalg.norm(d.t_cam_marker_m - T[:3, 3]) < err_c + off_m * tilt_err + 1e-4
    c = d.T_cam_marker @ np.append(spec.model_3d().center_marker_m, 1.0)
    assert np.allclose(c[:3], d.extra["center_cam_m"])


def test_normal_does_not_flip_along_a_smooth_trajectory(sc, fb_a):
    det = WhyConDetector(CAM)
    prev = None
    for k in range(10):
        T = pose(dist_for_diameter(22), tilt_deg=15 + 2 * k, axis="y", off=(0.01 * k, 0.0))
        d = det.detect(sc.capture(fb_a, T, rng=k), MODELS, 0.1 * k)
        assert d is not None
        n = d.extra["normal_cam"]
        if prev is not None:
            assert angle_deg(n, prev) < 8.0
        prev = n
    assert angle_deg(prev, T[:3, 2]) < 5.0


def test_bad_input_is_a_clear_error(sc, fb_a):
    det = WhyConDetector(CAM)
    img = sc.capture(fb_a, pose(1.0), rng=0)
    with pytest.raises(ValueError, match="uint8"):
        det.detect(img.astype(np.float32), MODELS, 0.0)
    with pytest.raises(ValueError, match="shape"):
        det.detect(img[:100], MODELS, 0.0)
    with pytest.raises(ValueError, match="models is empty"):
        det.detect(img, {}, 0.0)
    with pytest.raises(ValueError, match="thresholds_per_frame"):
        WhyConDetector(CAM, thresholds_per_frame=0)


def test_blur_sigma_estimate_inverts_the_edge_model():
    from dynmarker.vision.whycon import _blur_sigma_px, _mean_step_of_blurred_edge

    for sigma in (0.3, 0.7, 1.2, 2.5):
        step = float(_mean_step_of_blurred_edge(np.array([sigma]))[0])
        assert _blur_sigma_px(step) == pytest.approx(sigma, rel=0.02)
    # A sharp step rises by nearly all of the contrast within one pixel.
    assert float(_mean_step_of_blurred_edge(np.array([0.05]))[0]) > 0.95


def _drawn(shape: str) -> np.ndarray:
    """A 640x480 frame, white screen-like background, one dark shape drawn with cv2 (AA)."""
    import cv2

    img = np.full((480, 640), 230, np.uint8)
    c = (320, 240)
    if shape == "square_ring":
        cv2.rectangle(img, (280, 200), (360, 280), 30, -1)
        cv2.rectangle(img, (300, 220), (340, 260), 230, -1)
    elif shape == "eccentric_hole":
        cv2.circle(img, c, 40, 30, -1, cv2.LINE_AA)
        cv2.circle(img, (336, 240), 20, 230, -1, cv2.LINE_AA)
    elif shape == "wrong_ratio":  # inner/outer 0.25: no model near it
        cv2.circle(img, c, 40, 30, -1, cv2.LINE_AA)
        cv2.circle(img, c, 10, 230, -1, cv2.LINE_AA)
    elif shape == "solid_disk":
        cv2.circle(img, c, 40, 30, -1, cv2.LINE_AA)
    elif shape == "open_ring":  # a C open over 44 % of its outline: too little is left
        cv2.circle(img, c, 40, 30, -1, cv2.LINE_AA)
        cv2.circle(img, c, 20, 230, -1, cv2.LINE_AA)
        cv2.ellipse(img, c, (44, 44), 0, -80, 80, 230, -1, cv2.LINE_AA)
    elif shape == "slit_ring":  # a C with a narrow slit (a glare streak): still a ring
        cv2.circle(img, c, 40, 30, -1, cv2.LINE_AA)
        cv2.circle(img, c, 20, 230, -1, cv2.LINE_AA)
        cv2.rectangle(img, (315, 195), (325, 222), 230, -1)
    elif shape == "cut_by_border":
        cv2.circle(img, (20, 240), 40, 30, -1, cv2.LINE_AA)
        cv2.circle(img, (20, 240), 20, 230, -1, cv2.LINE_AA)
    elif shape == "good":
        cv2.circle(img, c, 40, 30, -1, cv2.LINE_AA)
        cv2.circle(img, c, 20, 230, -1, cv2.LINE_AA)
    return cv2.GaussianBlur(img, (0, 0), 0.7)


@pytest.mark.parametrize(
    "shape",
    ["square_ring", "eccentric_hole", "wrong_ratio", "solid_disk", "open_ring", "cut_by_border"],
)
def test_each_shape_test_rejects_a_non_whycon(shape):
    pinhole = CameraModel(CAM.width_px, CAM.height_px, CAM.K, np.zeros(5))
    det = WhyConDetector(pinhole, gamma=1.0)
    assert det.detect(_drawn(shape), MODELS, 0.0) is None
    # The same drawing with a proper hole is found: the shapes above fail on their defect.
    d = WhyConDetector(pinhole, gamma=1.0).detect(_drawn("good"), MODELS, 0.0)
    assert d is not None and d.config_id == 1
    assert d.outer_diameter_px == pytest.approx(81, abs=1.5)


def test_a_ring_broken_by_a_slit_is_kept_by_the_robust_fit():
    """The slit opens the hole to the outside (the pixel tests fail); the RANSAC fits to the
    remaining boundary keep the ring, with the full ring's diameter and centre."""
    pinhole = CameraModel(CAM.width_px, CAM.height_px, CAM.K, np.zeros(5))
    det = WhyConDetector(pinhole, gamma=1.0)
    d = det.detect(_drawn("slit_ring"), MODELS, 0.0, track=False)
    assert d is not None and d.config_id == 1
    assert d.extra["occluded"] is True
    assert d.outer_diameter_px == pytest.approx(81, abs=1.5)
    assert np.allclose(d.extra["ellipse_center_px"], (320, 240), atol=0.5)
    # Without the occlusion-tolerant fit (no cold tries) the same drawing gives nothing.
    strict = WhyConDetector(pinhole, gamma=1.0, cold_occlusion_tries=0)
    assert strict.detect(_drawn("slit_ring"), MODELS, 0.0, track=False) is None
