"""ArUco board detection and pose on synthetic camera images with known ground truth."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import (
    normal_angle_rad,
    rotation_angle_rad,
    viewing_T_cam_marker,
    yaw_error_rad,
)
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard, Blank
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.vision.aruco import ArucoBoardDetector
from dynmarker.vision.draw import draw_detection

CAM = preset("640x480")
SCREEN = ScreenGeometry(width_px=1920, height_px=1080, px_per_mm=5.0)  # 384 x 216 mm
BOARD_A = ArucoBoard(ids=(0, 1, 2, 3, 4, 5), cols=3, rows=2, marker_length_mm=50, separation_mm=12)
BOARD_B = ArucoBoard(
    ids=(6, 7, 8, 9, 10, 11), cols=3, rows=2, marker_length_mm=50, separation_mm=12
)
SINGLE = ArucoBoard(ids=(20,), marker_length_mm=150)
MODELS = {1: BOARD_A.model_3d(), 2: BOARD_B.model_3d(), 3: SINGLE.model_3d()}


@pytest.fixture(scope="module")
def sc() -> SyntheticCamera:
    return SyntheticCamera(CAM, SCREEN)


@pytest.fixture(scope="module")
def fbs() -> dict[str, np.ndarray]:
    return {
        "a": render(BOARD_A, SCREEN),
        "b": render(BOARD_B, SCREEN),
        "single": render(SINGLE, SCREEN),
        "blank": render(Blank(), SCREEN),
    }


def _pose_errors(det, T):
    pos = float(np.linalg.norm(det.T_cam_marker[:3, 3] - T[:3, 3]))
    yaw = abs(math.degrees(yaw_error_rad(T[:3, :3], det.T_cam_marker[:3, :3])))
    normal = math.degrees(normal_angle_rad(T[:3, :3], det.T_cam_marker[:3, :3]))
    return pos, yaw, normal


@pytest.mark.parametrize(
    "distance_m, tilt_deg, blur_px, noise, min_markers, max_rel_pos, max_yaw_deg",
    [
        (0.5, 0.0, 0.6, 1.0, 6, 0.002, 0.3),
        (0.8, 25.0, 0.6, 1.0, 6, 0.003, 0.4),
        (0.8, 40.0, 0.6, 1.0, 5, 0.004, 0.6),
        # Heavy blur or noise on ~23 px markers: some markers are lost, the pose is not.
        (0.9, 40.0, 1.0, 2.0, 2, 0.008, 1.0),
        (1.0, 10.0, 0.8, 3.0, 2, 0.01, 1.5),
    ],
)
def test_board_pose_across_distance_tilt_blur_noise(
    fbs, distance_m, tilt_deg, blur_px, noise, min_markers, max_rel_pos, max_yaw_deg
):
    sc = SyntheticCamera(
        CAM, SCREEN, blur_sigma_px=blur_px, read_noise=0.006 * noise, shot_noise=0.03 * noise
    )
    det = ArucoBoardDetector(CAM)
    rng = np.random.default_rng(int(distance_m * 100 + tilt_deg))
    found = 0
    pos_errs, yaw_errs = [], []
    n = 8
    for k in range(n):
        T = viewing_T_cam_marker(
            distance_m,
            tilt_rad=math.radians(tilt_deg),
            tilt_azimuth_rad=rng.uniform(0, 2 * math.pi),
            yaw_rad=rng.uniform(-math.pi, math.pi),
            target_marker_m=np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02), 0]),
        )
        d = det.detect(sc.capture(fbs["a"], T, rng=rng), MODELS, t_capture_s=0.1 * k)
        if d is None:
            continue
        found += 1
        assert d.family == "aruco_board" and d.config_id == 1
        assert d.yaw_observable
        assert set(d.markers_used) <= set(BOARD_A.ids) and len(d.markers_used) >= min_markers
        assert d.image_points_px.shape == (4 * len(d.markers_used), 2)
        assert d.reprojection_error_px < 1.0
        assert 0.0 < d.quality <= 1.0
        pos, yaw, _ = _pose_errors(d, T)
        pos_errs.append(pos / distance_m)
        yaw_errs.append(yaw)
    assert found == n
    assert np.median(pos_errs) < max_rel_pos, pos_errs
    assert max(pos_errs) < 2.5 * max_rel_pos, pos_errs
    assert np.median(yaw_errs) < max_yaw_deg, yaw_errs


@pytest.mark.parametrize("side_px, min_rate, max_rel_pos", [(40, 1.0, 0.003), (22, 0.95, 0.01)])
def test_single_marker_rate_and_error_by_size(sc, fbs, side_px, min_rate, max_rel_pos):
    distance_m = CAM.fx * 0.150 / side_px
    det = ArucoBoardDetector(CAM)
    rng = np.random.default_rng(side_px)
    n, found, errs = 20, 0, []
    for _ in range(n):
        T = viewing_T_cam_marker(
            distance_m,
            tilt_rad=math.radians(rng.uniform(0, 20)),
            tilt_azimuth_rad=rng.uniform(0, 2 * math.pi),
            yaw_rad=rng.uniform(-math.pi, math.pi),
        )
        det.reset()
        d = det.detect(sc.capture(fbs["single"], T, rng=rng), MODELS, 0.0)
        if d is not None:
            assert d.config_id == 3 and d.markers_used == (20,)
            found += 1
            errs.append(np.linalg.norm(d.T_cam_marker[:3, 3] - T[:3, 3]) / distance_m)
    assert found / n >= min_rate
    assert np.median(errs) < max_rel_pos


def test_corners_match_the_projection(sc, fbs):
    T = viewing_T_cam_marker(1.2, tilt_rad=math.radians(30), tilt_azimuth_rad=1.0, yaw_rad=0.4)
    det = ArucoBoardDetector(CAM)
    markers = det.detect_markers(sc.capture(fbs["single"], T, rng=1))
    assert [m.marker_id for m in markers] == [20]
    truth = sc.project_marker_points(T, SINGLE.model_3d().corners_marker_m[20])
    # OpenCV's corner order (top-left first, clockwise) and sub-pixel accuracy.
    assert np.abs(markers[0].corners_px - truth).max() < 0.25


def test_ids_name_the_config(sc, fbs):
    det = ArucoBoardDetector(CAM)
    T = viewing_T_cam_marker(0.9, tilt_rad=0.3)
    d = det.detect(sc.capture(fbs["b"], T, rng=2), MODELS, 0.0)
    assert d.config_id == 2 and set(d.markers_used) == set(BOARD_B.ids)
    assert "other_configs" not in d.extra
    # Only the model of A offered: B's ids match nothing, so no detection.
    assert det.detect(sc.capture(fbs["b"], T, rng=3), {1: MODELS[1]}, 0.1) is None


def test_two_configs_seen_reports_the_larger_and_flags_it(sc):
    # Config 1 on the left with all six markers, two of config 2's on the right.
    left = ArucoBoard(
        ids=(0, 1, 2, 3, 4, 5),
        cols=3,
        rows=2,
        marker_length_mm=30,
        separation_mm=8,
        center_offset_mm=(-80, 0),
    )
    right = ArucoBoard(
        ids=(6, 7), cols=1, rows=2, marker_length_mm=30, separation_mm=8, center_offset_mm=(100, 0)
    )
    fb = np.minimum(render(left, SCREEN), render(right, SCREEN))
    models = {1: left.model_3d(), 2: right.model_3d()}
    d = ArucoBoardDetector(CAM).detect(
        sc.capture(fb, viewing_T_cam_marker(0.7), rng=4), models, 0.0
    )
    assert d.config_id == 1
    assert d.extra["other_configs"] == {2: 2}
    assert abs(d.T_cam_marker[2, 3] - 0.7) < 0.01


def test_tied_configs_without_id_banks_name_no_config(sc, fbs):
    shared = {1: MODELS[1], 4: BOARD_A.model_copy(update={"rotation_deg": 0.0}).model_3d()}
    d = ArucoBoardDetector(CAM).detect(
        sc.capture(fbs["a"], viewing_T_cam_marker(0.8), rng=5), shared, 0.0
    )
    assert d is not None and d.config_id is None
    assert d.extra["tied_configs"] == [1, 4]


def test_blank_after_detection_is_no_detection(sc, fbs):
    det = ArucoBoardDetector(CAM)
    T = viewing_T_cam_marker(0.8)
    assert det.detect(sc.capture(fbs["a"], T, rng=6), MODELS, 0.0) is not None
    for k in range(5):
        assert det.detect(sc.capture(fbs["blank"], T, rng=7 + k), MODELS, 0.04 * (k + 1)) is None


TILT0_DEG = 15.0


def _flip_trajectory():
    """An approach to a small (about 20 px) single marker: from 32 degrees off its
    normal, where the pose is clear, to 12-18 degrees, where IPPE's two
    solutions (normals mirrored about the line of sight, ~30 degrees apart)
    fit about equally well and noise picks the wrong one in many frames if
    nothing else decides."""
    for k in range(50):
        a = 2 * math.pi * k / 40
        deg = 32 - (32 - TILT0_DEG) * k / 10 if k < 10 else TILT0_DEG + 3 * math.sin(a)
        yield (
            k,
            viewing_T_cam_marker(
                3.5,
                tilt_rad=math.radians(deg),
                tilt_azimuth_rad=0.5 + 0.3 * math.cos(a),
                yaw_rad=0.01 * k,
            ),
        )


def _run_trajectory(sc, fb, det, reset_each_frame):
    normal_errs, jumps, ambiguous = [], [], 0
    prev = None
    for k, T in _flip_trajectory():
        if reset_each_frame:
            det.reset()
        d = det.detect(sc.capture(fb, T, rng=100 + k), MODELS, t_capture_s=0.033 * k)
        assert d is not None, f"frame {k}: no detection"
        ambiguous += bool(d.extra["ambiguous"])
        normal_errs.append(math.degrees(normal_angle_rad(T[:3, :3], d.T_cam_marker[:3, :3])))
        if prev is not None:
            jumps.append(math.degrees(rotation_angle_rad(prev, d.T_cam_marker[:3, :3])))
        prev = d.T_cam_marker[:3, :3]
    # A flip puts the normal on the wrong side of the line of sight: error ~ 2x tilt.
    flips = sum(e > TILT0_DEG for e in normal_errs)
    return flips, max(jumps), ambiguous, float(np.median(normal_errs))


def test_single_marker_pose_never_flips_on_a_smooth_trajectory(sc, fbs):
    flips, max_jump, ambiguous, median_err = _run_trajectory(
        sc, fbs["single"], ArucoBoardDetector(CAM), reset_each_frame=False
    )
    assert ambiguous >= 20  # the trajectory does exercise the ambiguity
    assert flips == 0
    # The true motion is < 2 degrees per frame; noise on a 20 px marker adds up to ~13.
    assert max_jump < 20.0
    assert median_err < 3.0


def test_without_continuity_the_same_frames_do_flip(sc, fbs):
    # The control for the test above: best-reprojection choice alone, frame by frame.
    flips, max_jump, _, _ = _run_trajectory(
        sc, fbs["single"], ArucoBoardDetector(CAM, prior_max_age_s=0.0), reset_each_frame=True
    )
    assert flips >= 3
    assert max_jump > 20.0


def test_prior_argument_picks_the_branch(sc, fbs):
    T = viewing_T_cam_marker(3.5, tilt_rad=math.radians(TILT0_DEG), tilt_azimuth_rad=0.5)
    img = sc.capture(fbs["single"], T, rng=11)
    det = ArucoBoardDetector(CAM)
    d = det.detect(img, MODELS, 0.0)
    assert d.T_cam_marker_alt is not None
    assert d.extra["ambiguous"]
    chosen = []
    for prior in (d.T_cam_marker, d.T_cam_marker_alt):
        det.reset()
        e = det.detect(img, MODELS, 0.0, prior_T_cam_marker=prior)
        assert e.extra["flip_resolved_by"] == "prior"
        assert rotation_angle_rad(e.T_cam_marker[:3, :3], prior[:3, :3]) < math.radians(3)
        chosen.append(e.T_cam_marker)
    # The two priors selected the two different branches.
    assert rotation_angle_rad(chosen[0][:3, :3], chosen[1][:3, :3]) > math.radians(10)


def test_bad_inputs(sc, fbs):
    det = ArucoBoardDetector(CAM)
    with pytest.raises(ValueError, match="uint8"):
        det.detect(np.zeros((480, 640), np.float32), MODELS, 0.0)
    with pytest.raises(ValueError, match="does not match the camera"):
        det.detect(np.zeros((240, 320), np.uint8), MODELS, 0.0)
    with pytest.raises(ValueError, match="not an ArucoBoardModel"):
        det.detect(np.zeros((480, 640), np.uint8), {1: "board"}, 0.0)
    with pytest.raises(ValueError, match="unknown ArUco dictionary"):
        ArucoBoardDetector(CAM, "DICT_3X3_9")
    assert det.detect(np.zeros((480, 640), np.uint8), {}, 0.0) is None


def test_draw_detection_outputs_bgr_with_the_outline(sc, fbs):
    T = viewing_T_cam_marker(0.8, tilt_rad=0.3)
    img = sc.capture(fbs["a"], T, rng=12)
    d = ArucoBoardDetector(CAM).detect(img, MODELS, 0.0)
    out = draw_detection(img, d, CAM)
    assert out.shape == (480, 640, 3) and out.dtype == np.uint8
    # Some pixels along the outlines are now coloured (not gray).
    colourful = np.abs(out[..., 1].astype(int) - out[..., 0].astype(int)) > 60
    assert colourful.sum() > 200
    assert np.array_equal(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)[:20, :20], out[:20, :20])


def test_guided_decoding_recovers_the_markers_the_detector_missed(fbs):
    # Heavy noise on ~23 px markers: OpenCV's own decoding loses some markers.
    sc = SyntheticCamera(CAM, SCREEN, blur_sigma_px=0.8, read_noise=0.018, shot_noise=0.09)
    rng = np.random.default_rng(5)
    models = {1: MODELS[1]}
    plain = ArucoBoardDetector(CAM, guided_decoding=False)
    guided = ArucoBoardDetector(CAM)
    n_plain, n_guided, n_by_guided = 0, 0, 0
    for _ in range(10):
        T = viewing_T_cam_marker(
            1.0,
            tilt_rad=math.radians(10),
            tilt_azimuth_rad=rng.uniform(0, 2 * math.pi),
            yaw_rad=rng.uniform(-math.pi, math.pi),
        )
        img = sc.capture(fbs["a"], T, rng=rng)
        a = plain.detect(img, models, 0.0, track=False)
        b = guided.detect(img, models, 0.0, track=False)
        n_plain += len(a.markers_used)
        n_guided += len(b.markers_used)
        n_by_guided += sum(v == "guided" for v in b.extra["decoders"].values())
        assert set(a.markers_used) <= set(b.markers_used)
        assert np.linalg.norm(b.T_cam_marker[:3, 3] - T[:3, 3]) < 0.01
    assert n_by_guided >= 5
    assert n_guided == n_plain + n_by_guided
    assert n_guided >= 0.95 * 60


def test_upscaled_pass_finds_markers_under_16_px(fbs):
    # 14-15 px side (2.3-2.5 px per cell): OpenCV's contour stage misses some of
    # these quads at the native size; the x2 pass finds them, the decoder reads them.
    sc = SyntheticCamera(CAM, SCREEN)
    rng = np.random.default_rng(14)
    native = ArucoBoardDetector(CAM, upscale_fallback=False)
    both = ArucoBoardDetector(CAM)
    n, n_native, n_both, n_up, errs = 30, 0, 0, 0, []
    for k in range(n):
        distance_m = CAM.fx * 0.150 / (14.0 + k % 2)
        T = viewing_T_cam_marker(
            distance_m,
            tilt_azimuth_rad=rng.uniform(0, 2 * math.pi),
            yaw_rad=rng.uniform(-math.pi, math.pi),
            target_marker_m=np.array([*rng.uniform(-0.08, 0.08, 2) * distance_m, 0.0]),
        )
        img = sc.capture(fbs["single"], T, rng=rng)
        native.reset()
        both.reset()
        a = native.detect(img, MODELS, 0.0)
        b = both.detect(img, MODELS, 0.0)
        n_native += a is not None
        assert a is None or not a.extra["upscaled"]
        if b is not None:
            assert b.config_id == 3 and b.markers_used == (20,)
            n_both += 1
            n_up += b.extra["upscaled"]
            errs.append(np.linalg.norm(b.T_cam_marker[:3, 3] - T[:3, 3]) / distance_m)
    # The x2 pass runs only when the native one found nothing, and adds those frames.
    assert n_up >= 2
    assert n_both == n_native + n_up
    assert n_both >= 0.95 * n
    assert np.median(errs) < 0.03


def test_upscaled_corners_map_back_to_the_pixel_centres(sc, fbs):
    # Raw OpenCV corners of the x2 pass, mapped back, centre on the true marker
    # centre: mapping x_up / 2 (ignoring the pixel-centre shift) would be off by
    # -0.25 px in x and y.
    det = ArucoBoardDetector(CAM)
    rng = np.random.default_rng(30)
    bias = []
    for _ in range(8):
        T = viewing_T_cam_marker(
            CAM.fx * 0.150 / 32.0,
            tilt_rad=math.radians(10),
            tilt_azimuth_rad=rng.uniform(0, 2 * math.pi),
            yaw_rad=rng.uniform(-math.pi, math.pi),
        )
        truth = sc.project_marker_points(T, SINGLE.model_3d().corners_marker_m[20])
        gray = det._gray(sc.capture(fbs["single"], T, rng=rng))
        found = det._candidates(
            gray, det._linearise(gray), (0, 0), "DICT_4X4_50", None, upscaled=True
        )
        assert [m.marker_id for m in found] == [20]
        bias.append(found[0].corners_px.mean(axis=0) - truth.mean(axis=0))
    mean_bias = np.mean(bias, axis=0)
    assert np.all(np.abs(mean_bias) < 0.12), mean_bias
    assert np.all(np.abs(mean_bias - 0.25) > 0.15)


def test_predicted_tracking_follows_and_falls_back_on_a_jump(sc, fbs):
    # While tracking, the board is decoded where the last pose puts it (no
    # contour search); a jump beyond the edge refinement's reach falls back
    # to the window / whole-frame search, with the right pose either way.
    det = ArucoBoardDetector(CAM)
    tracked = []
    for k in range(12):
        x_m = 0.002 * k if k < 8 else 0.06  # 1 px per frame, then ~34 px at once
        T = viewing_T_cam_marker(
            0.8, tilt_rad=math.radians(15), yaw_rad=0.3, target_marker_m=np.array([x_m, 0, 0])
        )
        d = det.detect(sc.capture(fbs["a"], T, rng=200 + k), MODELS, 0.033 * k)
        assert d is not None and d.config_id == 1
        assert len(d.markers_used) >= 5
        assert np.linalg.norm(d.T_cam_marker[:3, 3] - T[:3, 3]) < 0.004
        tracked.append(d.extra.get("tracked"))
    assert tracked[0] is None  # first frame: whole-frame search
    assert tracked[1:8] == ["predicted"] * 7
    assert tracked[8] != "predicted"  # the jump
    assert tracked[9:] == ["predicted"] * 3


def test_predicted_tracking_gives_way_to_the_next_config(sc, fbs):
    det = ArucoBoardDetector(CAM)
    T = viewing_T_cam_marker(0.9, tilt_rad=0.2)
    for k in range(3):
        d = det.detect(sc.capture(fbs["a"], T, rng=300 + k), MODELS, 0.033 * k)
        assert d.config_id == 1
    assert d.extra["tracked"] == "predicted"
    d = det.detect(sc.capture(fbs["b"], T, rng=303), MODELS, 0.1)
    assert d is not None and d.config_id == 2 and set(d.markers_used) == set(BOARD_B.ids)
