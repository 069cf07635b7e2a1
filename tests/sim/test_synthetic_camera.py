"""The synthetic camera: geometry against cv2.projectPoints, area sampling, determinism."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dynmarker.geometry.camera import CameraModel, preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Blank, WhyCon
from dynmarker.sim.synthetic_camera import Glare, SyntheticCamera

SCREEN = ScreenGeometry(width_px=1024, height_px=768, px_per_mm=5.0)  # 204.8 x 153.6 mm


@pytest.fixture(scope="module")
def cam640() -> CameraModel:
    return preset("640x480")


@pytest.fixture(scope="module")
def white_fb() -> np.ndarray:
    return render(Blank(), SCREEN)


def _project_cv2(camera: CameraModel, T: np.ndarray, p_marker: np.ndarray) -> np.ndarray:
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    uv, _ = cv2.projectPoints(p_marker.astype(np.float64), rvec, T[:3, 3], camera.K, camera.dist)
    return uv.reshape(-1, 2)


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    mx = uv[:, 0].astype(np.float32).reshape(1, -1)
    my = uv[:, 1].astype(np.float32).reshape(1, -1)
    return cv2.remap(img.astype(np.float32), mx, my, cv2.INTER_LINEAR).ravel()


def _edge_offsets_px(sc: SyntheticCamera, img: np.ndarray, T: np.ndarray) -> list[float]:
    """Signed distance between the rendered screen edge (50 % crossing) and the projected one.

    For each side of the display area, at 1/4, 1/2 and 3/4 of its length.
    """
    corners = sc.screen_corners_marker_m()
    centre_uv = _project_cv2(sc.camera, T, np.zeros((1, 3)))[0]
    out = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        for f in (0.25, 0.5, 0.75):
            p = a + f * (b - a)
            uv, uv2 = _project_cv2(sc.camera, T, np.array([p, p + 0.001 * (b - a)]))
            tangent = (uv2 - uv) / np.linalg.norm(uv2 - uv)
            normal = np.array([-tangent[1], tangent[0]])
            if np.dot(centre_uv - uv, normal) < 0:
                normal = -normal  # point into the screen
            s = np.linspace(-5, 5, 201)
            prof = _bilinear(img, uv[None, :] + s[:, None] * normal[None, :])
            lo, hi = prof[:20].mean(), prof[-20:].mean()
            assert hi - lo > 100, f"no edge at side {i}: {lo:.0f} -> {hi:.0f}"
            k = int(np.argmax(prof > (lo + hi) / 2))
            t = (((lo + hi) / 2) - prof[k - 1]) / (prof[k] - prof[k - 1])
            out.append(float(s[k - 1] + t * (s[k] - s[k - 1])))
    return out


@pytest.mark.parametrize(
    "distance_m, tilt_deg, azimuth_deg, yaw_deg",
    [(0.5, 0.0, 0.0, 0.0), (0.6, 40.0, 30.0, 10.0), (0.45, 25.0, 200.0, -70.0)],
)
def test_screen_edges_land_where_cv2_projects_them(
    cam640, white_fb, distance_m, tilt_deg, azimuth_deg, yaw_deg
):
    # An offset target puts the screen off-centre, where the lens distorts most.
    T = viewing_T_cam_marker(
        distance_m,
        tilt_rad=math.radians(tilt_deg),
        tilt_azimuth_rad=math.radians(azimuth_deg),
        yaw_rad=math.radians(yaw_deg),
        target_marker_m=np.array([0.02, -0.015, 0.0]),
    )
    # A wide bezel so the dark side of every edge profile is bezel, not ground.
    sc = SyntheticCamera(cam640, SCREEN, bezel_mm=25)
    img = sc.capture(white_fb, T, noise=False, gamma=1.0)
    offsets = _edge_offsets_px(sc, img, T)
    assert max(abs(o) for o in offsets) < 0.15, offsets


def test_projection_matches_cv2(cam640):
    sc = SyntheticCamera(cam640, SCREEN)
    T = viewing_T_cam_marker(0.7, tilt_rad=0.5, tilt_azimuth_rad=1.0, yaw_rad=0.3)
    pts = np.array([[0.1, 0.07, 0.0], [-0.1, 0.07, 0.0], [0.0, 0.0, 0.0], [0.05, -0.2, 0.0]])
    np.testing.assert_allclose(
        sc.project_marker_points(T, pts), _project_cv2(cam640, T, pts), atol=1e-6
    )


def test_same_seed_same_image_other_seed_other_noise(cam640):
    fb = render(WhyCon(outer_diameter_mm=100, inner_diameter_mm=50), SCREEN)
    T = viewing_T_cam_marker(1.0, tilt_rad=0.3)
    a = SyntheticCamera(cam640, SCREEN).capture(fb, T, rng=7, velocity_cam_mps=[0.3, 0, 0])
    b = SyntheticCamera(cam640, SCREEN).capture(fb, T, rng=7, velocity_cam_mps=[0.3, 0, 0])
    c = SyntheticCamera(cam640, SCREEN).capture(fb, T, rng=8, velocity_cam_mps=[0.3, 0, 0])
    assert a.dtype == np.uint8 and a.shape == (480, 640)
    assert np.array_equal(a, b)
    diff = np.abs(a.astype(int) - c.astype(int))
    assert diff.mean() > 0.5  # noise differs
    assert diff.mean() < 6.0  # the scene does not


def test_camera_generator_sequence_is_reproducible(cam640, white_fb):
    T = viewing_T_cam_marker(1.0)
    s1, s2 = SyntheticCamera(cam640, SCREEN, seed=3), SyntheticCamera(cam640, SCREEN, seed=3)
    seq1 = [s1.capture(white_fb, T) for _ in range(3)]
    seq2 = [s2.capture(white_fb, T) for _ in range(3)]
    assert all(np.array_equal(x, y) for x, y in zip(seq1, seq2, strict=True))
    assert not np.array_equal(seq1[0], seq1[1])


def test_far_fine_pattern_averages_instead_of_aliasing(cam640):
    # One-pixel stripes, far away: each camera pixel covers ~20 screen pixels.
    fb = np.zeros((SCREEN.height_px, SCREEN.width_px), np.uint8)
    fb[:, ::2] = 255
    T = viewing_T_cam_marker(2.0, tilt_rad=math.radians(20), yaw_rad=0.2)
    sc = SyntheticCamera(cam640, SCREEN)
    img = sc.capture(fb, T, noise=False, gamma=1.0).astype(float)
    centre = _project_cv2(cam640, T, np.zeros((1, 3)))[0]
    u, v = int(round(centre[0])), int(round(centre[1]))
    patch = img[v - 6 : v + 7, u - 8 : u + 9]
    # Mean of the display's emitted radiance for 0 and 255 (display gamma 2.2).
    expected = 255 * (sc.screen_black + sc.screen_white) / 2
    assert abs(patch.mean() - expected) < 6
    assert patch.std() < 2.0  # no moiré


def test_ground_is_textured_and_bezel_dark(cam640, white_fb):
    T = viewing_T_cam_marker(0.8)
    sc = SyntheticCamera(cam640, SCREEN, bezel_mm=10)
    img = sc.capture(white_fb, T, noise=False)
    assert img[:40, :40].std() > 5  # ground texture, not a flat fill
    # A point in the middle of the bezel, left of the screen.
    p = np.array([[-SCREEN.width_mm / 2000 - 0.005, 0.0, 0.0]])
    u, v = sc.project_marker_points(T, p)[0]
    assert img[int(round(v)), int(round(u))] < 80
    assert img[240, 320] > 200


def test_motion_blur_widens_edges(cam640, white_fb):
    T = viewing_T_cam_marker(0.6)
    sc = SyntheticCamera(cam640, SCREEN)
    sharp = sc.capture(white_fb, T, noise=False).astype(float)
    moving = sc.capture(
        white_fb, T, noise=False, velocity_cam_mps=[2.0, 0.0, 0.0], exposure_time_s=0.01
    ).astype(float)
    # Horizontal gradient across the left screen edge: peak drops as the edge smears
    # over the expected 2.0 m/s * 10 ms * fx / 0.6 m ≈ 15 px.
    row = 240
    g_sharp = np.abs(np.diff(sharp[row])).max()
    g_moving = np.abs(np.diff(moving[row])).max()
    assert g_moving < g_sharp / 5


def test_glare_brightens_the_screen_only(cam640):
    fb = np.zeros((SCREEN.height_px, SCREEN.width_px), np.uint8)  # black screen
    T = viewing_T_cam_marker(0.6)
    sc = SyntheticCamera(cam640, SCREEN)
    plain = sc.capture(fb, T, noise=False).astype(float)
    glare = Glare(center_marker_m=(0.03, 0.0), radius_m=0.01, strength=0.6)
    lit = sc.capture(fb, T, noise=False, glare=glare).astype(float)
    u, v = sc.project_marker_points(T, np.array([[0.03, 0.0, 0.0]]))[0]
    assert lit[int(v), int(u)] - plain[int(v), int(u)] > 80
    assert np.array_equal(lit[:50], plain[:50])  # far from the glare nothing changes


def test_exposure_gamma_and_jpeg(cam640, white_fb):
    T = viewing_T_cam_marker(0.8)
    sc = SyntheticCamera(cam640, SCREEN)
    normal = sc.capture(white_fb, T, noise=False)
    dark = sc.capture(white_fb, T, noise=False, exposure=0.25)
    assert dark[240, 320] < normal[240, 320] * 0.7
    jpg = sc.capture(white_fb, T, noise=False, jpeg_quality=30)
    assert jpg.shape == normal.shape and jpg.dtype == np.uint8
    assert not np.array_equal(jpg, normal)
    assert np.abs(jpg.astype(int) - normal.astype(int)).mean() < 8


def test_bad_inputs_are_value_errors(cam640, white_fb):
    sc = SyntheticCamera(cam640, SCREEN)
    with pytest.raises(ValueError, match="framebuffer shape"):
        sc.capture(np.zeros((10, 10), np.uint8), viewing_T_cam_marker(1.0))
    with pytest.raises(ValueError, match="uint8"):
        sc.capture(white_fb.astype(np.float32), viewing_T_cam_marker(1.0))
    behind = np.eye(4)
    behind[2, 3] = -1.0  # the marker 1 m behind the camera: camera on the wrong side
    with pytest.raises(ValueError, match="in front of the screen"):
        sc.capture(white_fb, behind)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        sc.capture(white_fb, np.eye(3))


def test_steep_view_shows_sky_above_horizon(cam640, white_fb):
    # 80° from the normal with a ~55° vertical FOV: the top of the image misses the ground.
    T = viewing_T_cam_marker(1.0, tilt_rad=math.radians(80), tilt_azimuth_rad=math.pi)
    sc = SyntheticCamera(cam640, SCREEN, sky_radiance=0.7)
    img = sc.capture(white_fb, T, noise=False, gamma=1.0)
    sky = img[:, 320]
    assert np.count_nonzero(np.abs(sky.astype(int) - round(0.7 * 255)) <= 2) > 20


def test_half_resolution_ground_keeps_the_screen_and_the_texture(cam640, white_fb):
    T = viewing_T_cam_marker(0.8, tilt_rad=0.3)
    full = SyntheticCamera(cam640, SCREEN).capture(white_fb, T, noise=False).astype(float)
    half = (
        SyntheticCamera(cam640, SCREEN, ground_resolution=0.5)
        .capture(white_fb, T, noise=False)
        .astype(float)
    )
    # The screen (drawn at full resolution) is the same; the ground is the same
    # texture, only softer.
    assert np.abs(full[200:280, 280:360] - half[200:280, 280:360]).max() < 2
    corner_full, corner_half = full[:60, :60], half[:60, :60]
    assert np.corrcoef(corner_full.ravel(), corner_half.ravel())[0, 1] > 0.8
    assert corner_half.std() > 3
    with pytest.raises(ValueError, match="ground_resolution"):
        SyntheticCamera(cam640, SCREEN, ground_resolution=0.1)
