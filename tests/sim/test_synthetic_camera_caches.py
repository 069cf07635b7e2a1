"""The synthetic camera's speed-ups give the same image as the plain computation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import WhyCon
from dynmarker.sim import synthetic_camera as sc_mod
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.sim.textures import ground_texture
from dynmarker.sim.world import FramebufferCache

SCREEN = ScreenGeometry(width_px=1024, height_px=768, px_per_mm=5.0)


@pytest.fixture(scope="module")
def tile() -> np.ndarray:
    return ground_texture(seed=2, size_px=128)


@pytest.mark.parametrize(
    "M",
    [
        # level texels -> output pixels: magnified, compressed, rotated, perspective
        np.array([[2.0, 0.0, -50.0], [0.0, 2.0, 30.0], [0.0, 0.0, 1.0]]),
        np.array([[0.7, 0.3, 400.0], [-0.3, 0.7, -900.0], [0.0, 0.0, 1.0]]),
        np.array([[0.9, 0.1, 100.0], [-0.1, 0.9, 50.0], [2e-4, 1e-4, 1.0]]),
    ],
)
def test_tiled_ground_source_gives_the_wrapped_warp(tile, M):
    size = (320, 240)
    ref = cv2.warpPerspective(tile, M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    src, M2, border = sc_mod._ground_source(("test", 0), tile, M, size)
    assert src.shape[0] % tile.shape[0] == 0 and src.shape[1] % tile.shape[1] == 0
    # The tiled source covers the footprint, so the fast border mode is safe.
    assert border == cv2.BORDER_REPLICATE
    out = cv2.warpPerspective(src, M2, size, flags=cv2.INTER_LINEAR, borderMode=border)
    # Same texels; only OpenCV's fixed-point sub-pixel weights may round differently.
    assert np.abs(out - ref).max() < 0.02
    assert np.abs(out - ref).mean() < 1e-3


def test_ground_source_falls_back_when_rays_miss_the_plane(tile):
    # The bottom rows of this output map to points at infinity (w <= 0).
    M = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -0.01, 1.0]])
    src, M2, border = sc_mod._ground_source(("test", 0), tile, np.linalg.inv(M), (320, 240))
    assert src is tile and border == cv2.BORDER_WRAP
    np.testing.assert_array_equal(M2, np.linalg.inv(M))


def test_read_only_framebuffer_pyramid_is_shared_between_cameras():
    cam = preset("320x240")
    fb = render(WhyCon(outer_diameter_mm=100.0, inner_diameter_mm=50.0), SCREEN)
    fb.setflags(write=False)
    a = SyntheticCamera(cam, SCREEN)
    b = SyntheticCamera(cam, SCREEN)
    assert a._screen_levels(fb) is b._screen_levels(fb)
    # Other display radiances: a pyramid of their own.
    c = SyntheticCamera(cam, SCREEN, screen_white=0.5)
    assert c._screen_levels(fb) is not a._screen_levels(fb)
    assert c._screen_levels(fb)[0].max() < a._screen_levels(fb)[0].max()


def test_writable_framebuffer_edited_in_place_is_not_served_stale():
    cam = preset("320x240")
    fb = render(WhyCon(outer_diameter_mm=100.0, inner_diameter_mm=50.0), SCREEN)
    sc = SyntheticCamera(cam, SCREEN)
    before = sc._screen_levels(fb)[0].copy()
    fb[:] = 255 - fb
    after = sc._screen_levels(fb)[0]
    assert np.abs(after - before).max() > 0.5


def test_framebuffer_caches_share_renders_across_landings():
    spec = WhyCon(outer_diameter_mm=90.0, inner_diameter_mm=45.0)
    a = FramebufferCache(SCREEN).get(spec)
    b = FramebufferCache(SCREEN).get(spec)
    assert a is b and not a.flags.writeable
    np.testing.assert_array_equal(a, render(spec, SCREEN))
    other = ScreenGeometry(width_px=800, height_px=600, px_per_mm=5.0)
    assert FramebufferCache(other).get(spec).shape == (600, 800)


def test_encoding_saturates_and_rounds_like_the_4096_level_table():
    cam = preset("320x240")
    sc = SyntheticCamera(cam, SCREEN)
    img = np.array([[-0.2, 0.0, 1e-4, 0.25, 0.5, 1.0, 1.5]], dtype=np.float32)
    out = sc._encode(img, 2.2)
    idx = np.clip(np.round(img * 4095.0), 0, 4095) / 4095.0
    expected = np.round(255.0 * idx ** (1 / 2.2)).astype(np.uint8)
    np.testing.assert_array_equal(out, expected)
    assert out[0, 0] == 0 and out[0, -1] == 255


def test_capture_is_deterministic_per_seed_with_shared_caches():
    cam = preset("640x480")
    fb = FramebufferCache(SCREEN).get(WhyCon(outer_diameter_mm=100.0, inner_diameter_mm=50.0))
    T = viewing_T_cam_marker(
        1.5, tilt_rad=np.deg2rad(10.0), tilt_azimuth_rad=np.deg2rad(40.0), yaw_rad=0.1
    )
    a = SyntheticCamera(cam, SCREEN, seed=4).capture(fb, T, rng=11)
    b = SyntheticCamera(cam, SCREEN, seed=4).capture(fb, T, rng=11)
    c = SyntheticCamera(cam, SCREEN, seed=4).capture(fb, T, rng=12)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c).max() > 0


@pytest.mark.parametrize("sigma_px", [0.3, 0.6, 0.7, 1.0, 2.0])
def test_trimmed_blur_kernel_matches_opencvs_automatic_size(sigma_px):
    img = ground_texture(seed=1, size_px=128)
    ksize = sc_mod._blur_ksize(sigma_px)
    assert ksize % 2 == 1 and ksize <= (round(8.0 * sigma_px + 1.0) | 1)
    trimmed = cv2.GaussianBlur(img, (ksize, ksize), sigma_px)
    auto = cv2.GaussianBlur(img, (0, 0), sigma_px)
    # Far below one grey level of the 12-bit encoding table (1/4095).
    assert np.abs(trimmed - auto).max() < 2e-5


def test_float_lens_maps_sample_the_distortion_model():
    cam = preset("640x480")
    maps = sc_mod._canvas_maps(cam)
    ox, oy = maps.offset
    uv = np.array([[0.0, 0.0], [639.0, 0.0], [320.0, 240.0], [17.0, 463.0]])
    xy = cam.undistort_pixels(uv)
    expect_u = cam.fx * xy[:, 0] + cam.cx - ox
    expect_v = cam.fy * xy[:, 1] + cam.cy - oy
    u, v = uv[:, 0].astype(int), uv[:, 1].astype(int)
    # float32 maps: exact to float precision, no fixed-point 1/32 px steps.
    np.testing.assert_allclose(maps.map1[v, u], expect_u, atol=1e-3)
    np.testing.assert_allclose(maps.map2[v, u], expect_v, atol=1e-3)


def test_closed_form_compression_matches_the_svd():
    rng = np.random.default_rng(5)
    for _ in range(50):
        G = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
        G[2] = [0.05 * rng.standard_normal(), 0.05 * rng.standard_normal(), 1.0]
        X, Y = rng.uniform(-0.5, 0.5, 2)
        h = G @ np.array([X, Y, 1.0])
        J = (G[:2, :2] * h[2] - np.outer(h[:2], G[2, :2])) / (h[2] * h[2])
        expect = 1000.0 / np.linalg.svd(J, compute_uv=False)[-1]
        assert sc_mod._compression(G, X, Y, 1000.0) == pytest.approx(expect, rel=1e-9)
    # Behind the camera: no compression.
    assert sc_mod._compression(np.diag([1.0, 1.0, -1.0]), 0.0, 0.0, 1000.0) is None


def test_encoding_table_lookup_matches_numpy(monkeypatch):
    cam = SyntheticCamera(preset("320x240"), SCREEN)
    img = np.linspace(-0.1, 1.2, 320 * 240, dtype=np.float32).reshape(240, 320)
    fast = cam._encode(img, 2.2)
    monkeypatch.setattr(sc_mod, "_LUT_TAKES_16_BIT", False)  # the OpenCV 4 path
    plain = cam._encode(img, 2.2)
    np.testing.assert_array_equal(fast, plain)
    assert fast.dtype == np.uint8 and fast[0, 0] == 0 and fast[-1, -1] == 255
