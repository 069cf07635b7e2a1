"""The synthetic camera's setup caches and per-frame shortcuts against the plain computation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dynmarker.geometry.camera import CameraModel, preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.sim import synthetic_camera as sc_mod
from dynmarker.sim import textures
from dynmarker.sim.synthetic_camera import SyntheticCamera, moved_pose

SCREEN = ScreenGeometry(width_px=1024, height_px=768, px_per_mm=5.0)


def _plain_fractal_noise(rng: np.random.Generator, size_px: int, beta: float) -> np.ndarray:
    # The full complex transform the half-spectrum one replaced.
    white = rng.standard_normal((size_px, size_px))
    f = np.fft.fftfreq(size_px)
    fr = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    fr[0, 0] = 1.0
    amp = fr ** (-beta / 2.0)
    amp[0, 0] = 0.0
    noise = np.real(np.fft.ifft2(np.fft.fft2(white) * amp))
    return (noise - noise.mean()) / (noise.std() + 1e-12)


@pytest.mark.parametrize("seed,size_px", [(0, 1024), (3, 1024), (6, 1024), (5, 256)])
def test_half_spectrum_ground_texture_is_bit_identical(monkeypatch, seed, size_px):
    # The rig uses ground seeds 0..6 at 1024 texels (all seven checked when written).
    fast = textures.ground_texture(seed, size_px)
    monkeypatch.setattr(textures, "_fractal_noise", _plain_fractal_noise)
    plain = textures.ground_texture(seed, size_px)
    np.testing.assert_array_equal(fast, plain)


def test_canvas_maps_and_ground_are_cached_process_wide_and_equal_fresh_ones():
    cam = preset("640x480")
    same_lens = CameraModel(cam.width_px, cam.height_px, cam.K.copy(), cam.dist.copy(), "other")
    cached = sc_mod._canvas_maps(cam)
    assert sc_mod._canvas_maps(same_lens) is cached
    fresh = sc_mod._CanvasMaps(cam)
    assert cached.offset == fresh.offset and cached.size == fresh.size
    np.testing.assert_array_equal(cached.map1, fresh.map1)
    np.testing.assert_array_equal(cached.map2, fresh.map2)
    a = SyntheticCamera(cam, SCREEN, ground_texture_seed=3)
    b = SyntheticCamera(same_lens, SCREEN, ground_texture_seed=3)
    assert a._ground is b._ground and a._maps is b._maps
    np.testing.assert_array_equal(a._ground[0], textures.ground_texture(3, 1024))


@pytest.mark.parametrize(
    "v_cam,w_cam,t_exp,readout",
    [
        # descent with a sideways drift: many sub-exposure samples
        ((0.4, -0.2, 0.6), (0.0, 0.0, 0.0), 0.016, 0.03),
        # a fast roll: rotation dominates
        ((0.0, 0.0, 0.2), (1.5, 0.3, 0.4), 0.008, 0.02),
        # slow: one sample (the n == 1 path)
        ((0.0, 0.0, 0.05), (0.0, 0.0, 0.0), 0.002, 0.01),
    ],
)
def test_motion_maps_match_the_exact_per_pixel_geometry(v_cam, w_cam, t_exp, readout):
    cam = preset("640x480")
    sc = SyntheticCamera(cam, SCREEN)
    T = viewing_T_cam_marker(
        1.2, tilt_rad=np.deg2rad(12.0), tilt_azimuth_rad=np.deg2rad(30.0), yaw_rad=0.2
    )
    ox, oy = sc._maps.offset
    to_canvas = np.array([[1.0, 0.0, -ox], [0.0, 1.0, -oy], [0.0, 0.0, 1.0]])
    G = to_canvas @ cam.K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])
    v, w = np.array(v_cam), np.array(w_cam)
    tables, residual = sc._motion_maps(G, T, v, w, t_exp, readout)
    maps = [np.dstack(t) for t in tables]
    n = len(maps)
    assert maps[0].shape == (cam.height_px, cam.width_px, 2) and maps[0].dtype == np.float32
    if v_cam[2] == 0.05:
        assert n == 1
    else:
        assert n > 2
    rng = np.random.default_rng(1)
    uv = np.column_stack([rng.integers(0, 640, 40), rng.integers(0, 480, 40)]).astype(float)
    rays = np.column_stack([cam.undistort_pixels(uv), np.ones(len(uv))])
    for j in (0, n // 2, n - 1):
        offset = -t_exp / 2 + (j + 0.5) / n * t_exp
        tau = readout * ((uv[:, 1] + 0.5) / cam.height_px - 0.5) + offset
        R_t, t_t = moved_pose(T, v, w, tau)
        H_t = np.stack([R_t[:, :, 0], R_t[:, :, 1], t_t], axis=-1)  # plane -> ray, per pixel
        plane = np.linalg.solve(H_t, rays[:, :, None])[:, :, 0]
        c = plane @ G.T
        expect = c[:, :2] / c[:, 2:3]
        got = maps[j][uv[:, 1].astype(int), uv[:, 0].astype(int)]
        # Bilinear upsampling of a smooth field from a 16 px grid: within 0.05 px
        # (the distortion's curvature is the largest term); float32 storage adds 1e-4.
        assert np.abs(got - expect).max() < 0.05


def test_multi_sample_maps_are_evenly_spaced_along_the_sweep():
    # Over one exposure each pixel moves on a straight line: the samples are
    # evenly spaced up to float32 rounding of coordinates of ~700 px.
    cam = preset("640x480")
    sc = SyntheticCamera(cam, SCREEN)
    T = viewing_T_cam_marker(1.0, tilt_rad=0.1, tilt_azimuth_rad=0.5, yaw_rad=0.0)
    ox, oy = sc._maps.offset
    to_canvas = np.array([[1.0, 0.0, -ox], [0.0, 1.0, -oy], [0.0, 0.0, 1.0]])
    G = to_canvas @ cam.K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])
    tables, _ = sc._motion_maps(G, T, np.array([0.5, 0.0, 0.8]), np.zeros(3), 0.016, 0.03)
    maps = [np.dstack(t) for t in tables]
    n = len(maps)
    assert n >= 4
    step = (maps[-1] - maps[0]) / (n - 1)
    for j in range(n):
        assert np.abs(maps[j] - (maps[0] + j * step)).max() < 2e-3


def test_integrate_with_a_scratch_buffer_equals_the_plain_average():
    rng = np.random.default_rng(3)
    canvas = rng.random((120, 160), dtype=np.float32)
    u, v = np.meshgrid(np.arange(150, dtype=np.float32), np.arange(100, dtype=np.float32))
    maps = [(u + 0.3 * j, v + 0.2 * j) for j in range(4)]
    plain = sum(cv2.remap(canvas, a, b, cv2.INTER_LINEAR) for a, b in maps) * np.float32(0.25)
    np.testing.assert_array_equal(sc_mod._integrate(canvas, maps), plain.astype(np.float32))
    one = sc_mod._integrate(canvas, maps[:1])
    np.testing.assert_array_equal(one, cv2.remap(canvas, *maps[0], cv2.INTER_LINEAR))


def test_a_screen_filling_the_canvas_is_warped_in_place():
    # So near, the screen's box spans whole canvas rows and is warped straight into
    # the canvas (no copy): the screen must still be there, with its light.
    cam = preset("320x240")
    sc = SyntheticCamera(cam, SCREEN, blur_sigma_px=0.0)
    ox, oy = sc._maps.offset
    T = viewing_T_cam_marker(0.12, tilt_rad=0.0, tilt_azimuth_rad=0.0, yaw_rad=0.0)
    white = np.full((SCREEN.height_px, SCREEN.width_px), 255, np.uint8)
    img = sc.capture(white, T, noise=False, gamma=1.0)
    # 0.9 linear white on 8 bits; the ground (mean 0.35) would be ~90.
    assert abs(int(img[120, 160]) - round(0.9 * 255)) <= 1
    lit = sc.capture(white, T, noise=False, gamma=1.0, viewing_angle_falloff=4.0)
    # Contrast loss pulls white towards mid grey away from the axis, not at the centre.
    assert abs(int(lit[120, 160]) - int(img[120, 160])) <= 1
    assert int(lit[5, 5]) < int(img[5, 5]) - 3


def test_screen_radiance_by_cv2_lut_equals_the_table_indexed_by_numpy():
    sc = SyntheticCamera(preset("320x240"), SCREEN, bezel_mm=0.0)
    rng = np.random.default_rng(5)
    fb = rng.integers(0, 256, (SCREEN.height_px, SCREEN.width_px), dtype=np.uint8)
    levels = sc._screen_levels(fb)
    np.testing.assert_array_equal(levels[0], sc._display_lut[fb])
    assert levels[0].dtype == np.float32
    # Every grey level, through the bezel path too.
    ramp = np.tile(np.arange(256, dtype=np.uint8), SCREEN.width_px * SCREEN.height_px // 256)
    ramp = ramp.reshape(SCREEN.height_px, SCREEN.width_px)
    framed = SyntheticCamera(preset("320x240"), SCREEN, bezel_mm=4.0)
    b = framed._bezel_px
    np.testing.assert_array_equal(
        framed._screen_levels(ramp)[0][b:-b, b:-b], framed._display_lut[ramp]
    )
