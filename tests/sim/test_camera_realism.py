"""Camera realism, per pixel: rolling shutter, per-pixel motion blur, light, auto-exposure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.geometry.transforms import make_T
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Blank
from dynmarker.sim.auto_exposure import AutoExposure
from dynmarker.sim.camera_settings import SensorSettings
from dynmarker.sim.scenarios import ImageLink
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.sim.vehicle import R_BODY_CAM_DOWN, screen_pose
from dynmarker.sim.world import CameraRig

SCREEN = ScreenGeometry(width_px=1024, height_px=768, px_per_mm=5.0)  # 204.8 x 153.6 mm


@pytest.fixture(scope="module")
def cam():
    return preset("640x480")


@pytest.fixture(scope="module")
def white_fb():
    return render(Blank(), SCREEN)


def _left_edge_col(img: np.ndarray, row: int) -> float:
    """Sub-pixel column where the row first crosses half-way up to the white screen."""
    r = img[row].astype(float)
    lo, hi = np.percentile(r, 5), r.max()
    k = int(np.argmax(r > (lo + hi) / 2))
    a, b = r[k - 1], r[k]
    return k - 1 + ((lo + hi) / 2 - a) / (b - a)


def test_rolling_shutter_slants_a_vertical_edge(cam, white_fb):
    # Camera moving sideways at 1 m/s, 0.5 m from the screen, 30 ms readout, short exposure:
    # the bottom rows are read 30 ms * (rows apart / h) later, the screen has moved on.
    T = viewing_T_cam_marker(0.5)
    sc = SyntheticCamera(cam, SCREEN, blur_sigma_px=0.0)
    kw = dict(noise=False, gamma=1.0, exposure_time_s=0.0001)
    v = np.array([1.0, 0.0, 0.0])
    still = sc.capture(white_fb, T, readout_s=0.030, **kw)
    rolled = sc.capture(white_fb, T, readout_s=0.030, velocity_cam_mps=v, **kw)
    glob = sc.capture(white_fb, T, readout_s=0.0, velocity_cam_mps=v, **kw)
    r_top, r_bot = 170, 310
    dt = 0.030 * (r_bot - r_top) / cam.height_px
    expected = -cam.fx * 1.0 * dt / 0.5  # camera right: the scene moves left
    skew = _left_edge_col(rolled, r_bot) - _left_edge_col(rolled, r_top)
    skew_still = _left_edge_col(still, r_bot) - _left_edge_col(still, r_top)
    skew_global = _left_edge_col(glob, r_bot) - _left_edge_col(glob, r_top)
    assert skew - skew_still == pytest.approx(expected, abs=0.6)
    assert abs(skew_global - skew_still) < 0.2  # a global shutter: no slant


def test_motion_blur_follows_each_pixel(cam):
    # A yaw about the optical axis: pixels far from the centre smear, the centre does not.
    fb = np.zeros((SCREEN.height_px, SCREEN.width_px), np.uint8)
    yy, xx = np.mgrid[: SCREEN.height_px, : SCREEN.width_px]
    fb[((yy // 24) + (xx // 24)) % 2 == 0] = 255  # a checkerboard of ~8.8 px cells
    T = viewing_T_cam_marker(0.25)
    sc = SyntheticCamera(cam, SCREEN, blur_sigma_px=0.8)
    kw = dict(noise=False, exposure_time_s=0.02)
    sharp = sc.capture(fb, T, **kw).astype(float)
    spun = sc.capture(fb, T, angular_velocity_cam_radps=[0.0, 0.0, 1.0], **kw).astype(float)
    # 1 rad/s for 20 ms: 0.02 rad, i.e. 0.02 * r px of smear at radius r (on the screen,
    # which spans columns ~133..507 here): < 0.3 px near the centre, ~3 px at r = 160.
    centre = np.abs(spun[230:250, 310:330] - sharp[230:250, 310:330]).mean()
    side = np.abs(spun[220:260, 460:500] - sharp[220:260, 460:500]).mean()
    assert side > 4 * centre
    # Right of the centre a yaw moves pixels vertically: horizontal edges smear
    # (vertical gradients drop), vertical edges do not.
    a, b = sharp[220:260, 460:500], spun[220:260, 460:500]
    # (gradient energy: a smear spreads an edge's step over more pixels).
    gy = (np.diff(b, axis=0) ** 2).mean() / (np.diff(a, axis=0) ** 2).mean()
    gx = (np.diff(b, axis=1) ** 2).mean() / (np.diff(a, axis=1) ** 2).mean()
    assert gy < 0.75 and gy < 0.9 * gx


def test_viewing_angle_and_reflection_reduce_contrast(cam):
    fb = np.zeros((SCREEN.height_px, SCREEN.width_px), np.uint8)
    fb[:, : SCREEN.width_px // 2] = 255  # half white, half black
    sc = SyntheticCamera(cam, SCREEN)
    kw = dict(noise=False, gamma=1.0)

    def contrast(img, T):
        p = np.array([[-0.03, 0.0, 0.0], [0.03, 0.0, 0.0]])
        (u0, v0), (u1, v1) = sc.project_marker_points(T, p)
        return float(img[int(v0), int(u0)]) - float(img[int(v1), int(u1)])

    T0 = viewing_T_cam_marker(0.6)
    T60 = viewing_T_cam_marker(0.6, tilt_rad=math.radians(60))
    c0 = contrast(sc.capture(fb, T0, viewing_angle_falloff=1.0, **kw), T0)
    c60 = contrast(sc.capture(fb, T60, viewing_angle_falloff=1.0, **kw), T60)
    c60_ideal = contrast(sc.capture(fb, T60, **kw), T60)
    assert c60 == pytest.approx(0.5 * c60_ideal, rel=0.1)  # cos(60 deg) = 0.5
    assert c0 == pytest.approx(contrast(sc.capture(fb, T0, **kw), T0), rel=0.03)
    lit = sc.capture(fb, T0, screen_reflectance=0.1, **kw)
    dark = sc.capture(fb, T0, **kw)
    u, v = sc.project_marker_points(T0, np.array([[0.03, 0.0, 0.0]]))[0]
    assert float(lit[int(v), int(u)]) - float(dark[int(v), int(u)]) == pytest.approx(
        255 * 0.1, abs=3
    )


def test_auto_exposure_overshoots_then_settles():
    s = SensorSettings(ae_target_grey=110.0, exposure_max_s=0.05, gain_max=8.0)
    ae = AutoExposure(s, 0.008)
    radiance = 0.3  # the scene at exposure 1 (8 ms)

    def frame() -> np.ndarray:
        t, g = ae.current()
        lin = min(radiance * t * g / 0.008, 1.0)
        return np.full((48, 64), round(255 * lin ** (1 / 2.2)), np.uint8)

    for _ in range(40):
        ae.meter(frame())
    settled = ae.current()[0] * ae.current()[1]
    radiance *= 0.45  # a cloud
    evs = []
    for _ in range(60):
        ae.meter(frame())
        t, g = ae.current()
        evs.append(t * g)
    target = settled / 0.45
    assert max(evs) > 1.1 * target  # overshoots: it hunts
    assert min(evs[np.argmax(evs) :]) < 0.97 * target  # and swings back below
    assert evs[-1] == pytest.approx(target, rel=0.03)  # then settles


def test_auto_exposure_settle_jumps_to_where_the_loop_settles():
    s = SensorSettings(ae_target_grey=110.0, exposure_max_s=0.05, gain_max=8.0)
    radiance = 0.3

    def frame(ae) -> np.ndarray:
        t, g = ae.current()
        lin = min(radiance * t * g / 0.008, 1.0)
        return np.full((48, 64), round(255 * lin ** (1 / 2.2)), np.uint8)

    looped = AutoExposure(s, 0.030)  # far too long: the first frames are washed out
    for _ in range(200):
        looped.meter(frame(looped))
    settled = AutoExposure(s, 0.030)
    errs = [settled.settle_step(frame(settled)) for _ in range(4)]
    assert abs(errs[0]) > 0.5 and abs(errs[-1]) < 0.02
    ev = settled.current()[0] * settled.current()[1]
    assert ev == pytest.approx(looped.current()[0] * looped.current()[1], rel=0.03)
    # Every register holds it: the next frames are exposed alike (no delayed step).
    for _ in range(3):
        settled.meter(frame(settled))
        assert settled.current()[0] * settled.current()[1] == pytest.approx(ev, rel=0.02)


def test_rig_starts_with_the_exposure_settled_on_its_first_view(white_fb):
    cam = preset("640x480")
    link = ImageLink(exposure_s=0.030)  # the nominal exposure is far from right here
    T_world_cam = make_T(R_BODY_CAM_DOWN, np.array([0.05, -0.03, 1.5]))
    rig = CameraRig(cam, SCREEN, screen_pose(), link, seed=3)
    first = rig.capture(T_world_cam, white_fb)
    assert rig._ae is not None and rig._ae_settled
    assert abs(rig._ae._log_error(first)) < 0.1  # metered at the target already
    assert rig._exposure()[0] < 0.5 * link.exposure_s
    # Without settling, the same first frame is washed out.
    raw = CameraRig(cam, SCREEN, screen_pose(), link, seed=3)
    raw._ae_settled = True
    assert raw._ae._log_error(raw.capture(T_world_cam, white_fb)) < -0.5


def test_rig_glare_sits_at_the_mirror_point():
    cam = preset("640x480")
    screen = SCREEN
    rig = CameraRig(cam, screen, screen_pose(), ImageLink(), seed=0)
    sun = rig._sun_down_marker
    for h in (0.4, 1.0, 2.5):
        T_world_cam = make_T(R_BODY_CAM_DOWN, np.array([0.05, -0.03, h]))
        T = rig.T_cam_marker(T_world_cam)
        g = rig.glare(T)
        eye = -T[:3, :3].T @ T[:3, 3]
        if g is None:
            continue
        p = np.array([*g.center_marker_m, 0.0])
        # Reflection law: the ray to the eye is the sun's ray with z flipped.
        to_eye = (eye - p) / np.linalg.norm(eye - p)
        assert np.allclose(to_eye, sun * np.array([1, 1, -1]), atol=1e-9)


def test_rig_readout_and_cloud_are_per_seed_and_bounded():
    cam = preset("640x480")
    a = CameraRig(cam, SCREEN, screen_pose(), ImageLink(), seed=1)
    b = CameraRig(cam, SCREEN, screen_pose(), ImageLink(), seed=2)
    s = a.sensor
    for r in (a, b):
        assert abs(r.readout_s / s.readout_s - 1) <= s.readout_tolerance
        assert r.window_s <= s.window_s  # the declared window bounds the true one
    assert a.readout_s != b.readout_s
    t = a.t_cloud_s
    assert a.illumination(t - 0.1) == pytest.approx(1.0)
    assert a.illumination(t + s.cloud_ramp_s + 0.1) == pytest.approx(s.cloud_illumination)
    assert a.illumination(t + s.cloud_duration_s + s.cloud_ramp_s + 0.1) == pytest.approx(1.0)
    clean = CameraRig(cam, SCREEN, screen_pose(), ImageLink(sensor=SensorSettings.clean()))
    assert clean.readout_s == 0.0 and clean.illumination(t + 1.0) == 1.0


def test_bad_settings_are_value_errors(cam, white_fb):
    with pytest.raises(ValueError, match="ae_gain"):
        SensorSettings(ae_gain=1.5)
    with pytest.raises(ValueError, match="readout_s"):
        SensorSettings(readout_s=-0.01)
    sc = SyntheticCamera(cam, SCREEN)
    T = viewing_T_cam_marker(1.0)
    with pytest.raises(ValueError, match="readout_s"):
        sc.capture(white_fb, T, readout_s=-1.0)
    with pytest.raises(ValueError, match="screen_frames is empty"):
        sc.capture(None, T, screen_frames=[])
    with pytest.raises(ValueError, match="finite"):
        sc.capture(white_fb, T, velocity_cam_mps=[np.nan, 0.0, 0.0])
