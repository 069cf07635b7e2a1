"""Small WhyCon rings: the blurred two-ellipse model fit (``whycon_fit``) and its checks.

Rendered with the synthetic camera (known truth), on seeds the benchmark does
not use. Asserted: the fit's size against the projected truth, the range
error with and without it, tracking a 9 px ring through the model fit, and
the small-ring contrast floor firing (and not firing on a large ring).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dynmarker.bench.perception_eval import DEGRADATIONS, capture_kwargs, sample_view
from dynmarker.geometry.camera import preset
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import WhyCon
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.vision import whycon_fit
from dynmarker.vision.whycon import WhyConDetector

CAM = preset("640x480")
SCREEN = ScreenGeometry(width_px=1920, height_px=1080, px_per_mm=5.0)  # 384 x 216 mm
SPEC = WhyCon(outer_diameter_mm=150, inner_diameter_mm=75)  # ratio 0.5
OTHER = WhyCon(outer_diameter_mm=150, inner_diameter_mm=105)
MODELS = {1: SPEC.model_3d(), 2: OTHER.model_3d()}
LIN = ((np.arange(256) / 255.0) ** 2.2).astype(np.float32)


@pytest.fixture(scope="module")
def sc() -> SyntheticCamera:
    return SyntheticCamera(CAM, SCREEN, ground_texture_seed=77)


@pytest.fixture(scope="module")
def fb() -> np.ndarray:
    return render(SPEC, SCREEN)


def capture(sc, fb, T, rng, deg="clean"):
    return sc.capture(fb, T, rng=rng, **capture_kwargs(DEGRADATIONS[deg], CAM, T, 0.15, rng))


def rel_err(d, T) -> float:
    return float(np.linalg.norm(d.t_cam_marker_m - T[:3, 3]) / np.linalg.norm(T[:3, 3]))


def projected_diameter_px(T) -> float:
    """The outer circle's image, from 72 projected points: mean of its two extents."""
    t = np.linspace(0, 2 * math.pi, 72, endpoint=False)
    pts = np.column_stack([0.075 * np.cos(t), 0.075 * np.sin(t), np.zeros_like(t), np.ones_like(t)])
    px = CAM.project_points((pts @ T.T)[:, :3])
    return float(np.sqrt(np.ptp(px[:, 0]) * np.ptp(px[:, 1])))


def test_fit_ring_recovers_a_10px_ring_from_a_poor_seed(sc, fb):
    rng = np.random.default_rng(4101)
    errs, rhos = [], []
    for _ in range(8):
        T = sample_view(rng, CAM, 0.15, 10.0, float(rng.uniform(0, 15)))
        img = capture(sc, fb, T, rng)
        c = CAM.project_points((T @ np.array([0, 0, 0, 1.0]))[None, :3])[0]
        x0, y0 = int(c[0]) - 10, int(c[1]) - 10
        L = LIN[img[y0 : y0 + 21, x0 : x0 + 21]]
        # Seed: 0.8 px off, 10 % too large, the wrong ratio.
        fit = whycon_fit.fit_ring(
            L, (c[0] - x0 + 0.8, c[1] - y0 - 0.5), (5.5, 5.5), 0.0, 0.4, reach=1.3
        )
        assert fit is not None
        d_fit = 2.0 * math.sqrt(fit.semi_axes_px[0] * fit.semi_axes_px[1])
        errs.append(d_fit / projected_diameter_px(T) - 1.0)
        rhos.append(fit.inner_scale)
        assert math.hypot(fit.center_px[0] + x0 - c[0], fit.center_px[1] + y0 - c[1]) < 0.25
        assert fit.rms_rel < 0.2
    assert max(abs(e) for e in errs) < 0.02
    assert all(abs(r - 0.5) < 0.05 for r in rhos), rhos


def test_fit_ring_rejects_bad_input():
    with pytest.raises(ValueError):
        whycon_fit.fit_ring(np.zeros(10), (1, 1), (2, 2), 0.0, 0.5)
    assert whycon_fit.fit_ring(np.zeros((5, 5)), (2, 2), (0.3, 0.3), 0.0, 0.5) is None


def test_model_fit_makes_10px_rings_accurate(sc, fb):
    rng = np.random.default_rng(4102)
    with_fit, without = [], []
    for _ in range(12):
        T = sample_view(rng, CAM, 0.15, 10.0, float(rng.uniform(0, 20)))
        img = capture(sc, fb, T, rng)
        d1 = WhyConDetector(CAM, fit_refine=True).detect(img, MODELS, 0.0)
        d0 = WhyConDetector(CAM, fit_below_px=0).detect(img, MODELS, 0.0)
        assert d1 is not None and d1.extra["fitted"] and d1.config_id == 1
        with_fit.append(rel_err(d1, T))
        if d0 is not None:
            assert not d0.extra["fitted"]
            without.append(rel_err(d0, T))
    assert max(with_fit) < 0.03
    assert float(np.mean(with_fit)) < 0.6 * float(np.mean(without))


def test_tracking_window_keeps_a_10px_ring_through_the_model_fit(sc, fb):
    """Acquired at 20 px, the camera backs away to 10 px (realistic degradation): where
    no threshold keeps the ring whole, the model fitted from the last ring keeps it,
    and those poses are accurate."""
    rng = np.random.default_rng(4103)
    fitted_errs = []
    n_ok = {True: 0, False: 0}
    for _ in range(5):
        T0 = sample_view(rng, CAM, 0.15, 10.0, float(rng.uniform(0, 15)))
        seed = int(rng.integers(1 << 30))
        for use_fit in (True, False):
            r = np.random.default_rng(seed)
            det = WhyConDetector(CAM, fit_below_px=16.0 if use_fit else 0.0)
            for k in range(4):
                T = T0.copy()
                T[:3, 3] *= 0.5 * 2.0 ** (k / 4.0)
                det.detect(capture(sc, fb, T, r, "realistic"), MODELS, 0.033 * k)
            for k in range(6):
                T = T0.copy()
                T[0, 3] += 0.002 * k * T0[2, 3]
                d = det.detect(capture(sc, fb, T, r, "realistic"), MODELS, 0.033 * (k + 4))
                if d is None:
                    continue
                n_ok[use_fit] += d.config_id == 1 and rel_err(d, T) < 0.05
                if d.extra["fitted"]:
                    assert use_fit
                    fitted_errs.append(rel_err(d, T))
    assert len(fitted_errs) >= 3
    assert float(np.median(fitted_errs)) < 0.03
    assert n_ok[True] > n_ok[False]


def _drawn_ring(diameter_px: float, ring_grey: int, bg_grey: int, seed: int) -> np.ndarray:
    """A ring drawn at 16x and area-averaged (so its edges are sub-pixel), plus noise."""
    s = 16
    big = np.full((CAM.height_px * s // 4, CAM.width_px * s // 4), bg_grey, np.float32)
    c = (big.shape[1] // 2, big.shape[0] // 2)
    r_out = int(round(diameter_px * s / 2))
    cv2.circle(big, c, r_out, ring_grey, -1)
    cv2.circle(big, c, r_out // 2, bg_grey, -1)
    small = cv2.resize(big, (CAM.width_px // 4, CAM.height_px // 4), interpolation=cv2.INTER_AREA)
    img = np.full((CAM.height_px, CAM.width_px), bg_grey, np.float32)
    img[180 : 180 + small.shape[0], 240 : 240 + small.shape[1]] = small
    img += np.random.default_rng(seed).normal(0, 1.5, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_small_low_contrast_ring_is_rejected_large_one_kept():
    """Ground texture's ring-like blobs stand out by 20-25 grey levels (a screen's small
    ring by >= 44): a 12 px ring of 30 levels is rejected, the same at 48 px kept."""
    for diameter, kept in ((12.0, False), (48.0, True)):
        img = _drawn_ring(diameter, 100, 130, seed=int(diameter))
        det = WhyConDetector(CAM)
        got = [det.detect(img, MODELS, 0.1 * k) for k in range(8)]  # 3 thresholds a frame
        if kept:
            d = next(g for g in got if g is not None)
            assert d.outer_diameter_px == pytest.approx(diameter, rel=0.03)
            assert det.rejections["small_contrast"] == 0
        else:
            assert got == [None] * 8
            assert det.rejections["small_contrast"] >= 1


def _streaked_ring(
    diameter_px: float, aspect: float, streak_px: float, seed: int, noise_grey: float = 1.5
) -> np.ndarray:
    """A ring of ratio 0.5 (grey 30 on 220) at the image centre, with known size.

    Drawn at 16x in linear light and area-averaged (sub-pixel edges, the blur of
    a real lens: 0.7 px), plus noise. Its axes are diameter / sqrt(aspect) and
    diameter * sqrt(aspect) (the same area at every aspect); ``streak_px``: a
    bright horizontal streak that wide (a glare line) across its right band, which
    breaks the band so that no threshold keeps the ring whole; ``noise_grey``: the
    sensor noise's sd, grey levels.
    """
    s = 16
    big = np.full((64 * s, 64 * s), LIN[220], np.float32)
    c = (32 * s, 32 * s)
    r = diameter_px * s / 2
    axes = (int(round(r / math.sqrt(aspect))), int(round(r * math.sqrt(aspect))))
    cv2.ellipse(big, c, axes, 0, 0, 360, float(LIN[30]), -1)
    cv2.ellipse(big, c, (axes[0] // 2, axes[1] // 2), 0, 0, 360, float(LIN[220]), -1)
    if streak_px > 0:
        x_from, x_to = c[0] + axes[0] * 2 // 5, c[0] + axes[0] * 13 // 10
        cv2.line(big, (x_from, c[1]), (x_to, c[1]), float(LIN[220]), int(round(streak_px * s)))
    small = cv2.GaussianBlur(cv2.resize(big, (64, 64), interpolation=cv2.INTER_AREA), (0, 0), 0.7)
    lin = np.full((CAM.height_px, CAM.width_px), LIN[220], np.float32)
    lin[208:272, 288:352] = small
    noise = np.random.default_rng(seed).normal(0, noise_grey, lin.shape)
    grey = 255.0 * lin ** (1 / 2.2) + noise
    return np.clip(np.rint(grey), 0, 255).astype(np.uint8)


def _track_then(
    diameter_px: float, aspect: float, streak_px: float, noise_grey: float = 1.5, **options
):
    """Track a whole round ring of ``diameter_px``, then look at the streaked one
    (``options``: the detector's keyword options)."""
    det = WhyConDetector(CAM, **options)
    first = det.detect(_streaked_ring(diameter_px, 1.0, 0.0, seed=1), MODELS, 0.0)
    assert first is not None and not first.extra["fitted"] and first.config_id == 1
    assert first.outer_diameter_px == pytest.approx(diameter_px, rel=0.03)
    later = _streaked_ring(diameter_px, aspect, streak_px, seed=2, noise_grey=noise_grey)
    return det, det.detect(later, MODELS, 0.033)


def test_tracked_model_fit_keeps_a_broken_small_ring():
    """The same 12 px ring with a 3 px glare streak across its band: segmentation finds
    nothing, the model fitted from the tracked ring keeps it, named, its size right."""
    det, d = _track_then(12.0, 1.0, 3.0)
    assert d is not None and d.extra["fitted"] and d.config_id == 1
    assert d.outer_diameter_px == pytest.approx(12.0, rel=0.05)
    assert not any(k.startswith("fit_small") for k in det.rejections)
    # Without the model fit the broken ring is lost: the fit is what kept it.
    det0 = WhyConDetector(CAM, fit_below_px=0.0)
    det0.detect(_streaked_ring(12.0, 1.0, 0.0, seed=1), MODELS, 0.0)
    assert det0.detect(_streaked_ring(12.0, 1.0, 3.0, seed=2), MODELS, 0.033) is None


def test_fit_small_shape_fires_when_the_ring_changes_shape():
    """Tracked round, the next frame holds a broken ring of the same area but aspect 0.6:
    the fit finds that ellipse (log aspect change ~0.37 > 0.25), which is not the
    tracked ring seen one frame later, so it is dropped."""
    det, d = _track_then(12.0, 0.6, 3.0)
    assert d is None
    assert det.rejections["fit_small_shape"] == 1
    assert det.rejections["fit_small_rms"] == 0


def test_fit_small_rms_fires_when_the_model_cannot_explain_the_pixels():
    """A tracked 10 px ring, then an elongated one with a 3.5 px streak: the ring-only
    model's residual exceeds a quarter of the contrast (the streak and the shape it
    cannot follow), so the fit is not trusted."""
    det, d = _track_then(10.0, 0.6, 3.5)
    assert d is None
    assert det.rejections["fit_small_rms"] == 1
    assert det.rejections["fit_small_shape"] == 0


FIXED_AND_GLARE = {
    "fit_fixed_ratio": True,
    "fit_glare": True,
    "fit_sigma_px": 1.0,
    "fit_sigma_sd_px": 0.6,
}


def test_fit_small_rms_fires_with_the_glare_model_on_a_noisy_frame():
    """With the glare spot in the model a streak is explained (kept, right size); sensor
    noise of 40 grey levels (a dark frame at full gain) is not: the residual exceeds a
    quarter of the contrast. At 25 grey levels the same broken ring is kept."""
    det, d = _track_then(10.0, 1.0, 3.0, noise_grey=40.0, **FIXED_AND_GLARE)
    assert d is None
    assert det.rejections["fit_small_rms"] == 1
    det, d = _track_then(10.0, 1.0, 3.0, noise_grey=25.0, **FIXED_AND_GLARE)
    assert d is not None and d.extra["fitted"] and d.config_id == 1
    assert d.outer_diameter_px == pytest.approx(10.0, rel=0.05)
    assert det.rejections["fit_small_rms"] == 0


def _ring_window(sc, fb, T, rng, deg):
    """The linear-light window around the ring's centre and that centre (window px)."""
    img = capture(sc, fb, T, rng, deg)
    c = CAM.project_points((T @ np.array([0, 0, 0, 1.0]))[None, :3])[0]
    x0, y0 = int(c[0]) - 10, int(c[1]) - 10
    return LIN[img[y0 : y0 + 21, x0 : x0 + 21]], (c[0] - x0, c[1] - y0)


def _size_err(fit, T) -> float:
    return 2.0 * math.sqrt(fit.semi_axes_px[0] * fit.semi_axes_px[1]) / projected_diameter_px(T) - 1


def test_fixed_ratio_removes_the_black_width_trade_under_jpeg(sc, fb):
    """8 px rings over the paper's link (blur 0.9 px, JPEG 50): with rho free the band's
    width trades against its black and the size comes out biased; with the model's
    ratio held, the size is within a few per cent."""
    rng = np.random.default_rng(4104)
    free, fixed = [], []
    for _ in range(8):
        T = sample_view(rng, CAM, 0.15, 8.0, float(rng.uniform(0, 15)))
        L, c = _ring_window(sc, fb, T, rng, "paper_link")
        kw = {"sigma_prior": (1.0, 0.6)}
        f0 = whycon_fit.fit_ring(L, (c[0] + 0.3, c[1] - 0.3), (4.2, 4.2), 0.0, 0.45, **kw)
        f1 = whycon_fit.fit_ring(
            L, (c[0] + 0.3, c[1] - 0.3), (4.2, 4.2), 0.0, 0.5, inner_scale_fixed=0.5, **kw
        )
        assert f0 is not None and f1 is not None
        assert f1.inner_scale == pytest.approx(0.5, abs=1e-9)
        free.append(abs(_size_err(f0, T)))
        fixed.append(abs(_size_err(f1, T)))
    assert float(np.mean(fixed)) < 0.04
    assert float(np.mean(fixed)) < 0.7 * float(np.mean(free))


def test_glare_spot_term_keeps_the_size_of_a_glared_ring(sc, fb):
    """A glare spot on 10 % of a 9 px marker (on the band): the ring-only model moves the
    outline; with the spot in the model the size error is smaller, and the spot is found."""
    rng = np.random.default_rng(4105)
    plain, glared, amps = [], [], []
    for _ in range(8):
        T = sample_view(rng, CAM, 0.15, 9.0, float(rng.uniform(0, 15)))
        L, c = _ring_window(sc, fb, T, rng, "glare")
        kw = {"sigma_prior": (1.0, 0.6), "inner_scale_fixed": 0.5}
        f0 = whycon_fit.fit_ring(L, c, (4.7, 4.7), 0.0, 0.5, **kw)
        f1 = whycon_fit.fit_ring(L, c, (4.7, 4.7), 0.0, 0.5, glare=True, **kw)
        assert f0 is not None and f1 is not None
        assert f0.glare_amp == 0.0
        plain.append(abs(_size_err(f0, T)))
        glared.append(abs(_size_err(f1, T)))
        amps.append(f1.glare_amp)
    assert float(np.mean(glared)) < 0.7 * float(np.mean(plain))
    assert float(np.mean(glared)) < 0.04
    assert sum(a > 0.1 for a in amps) >= 6, amps


def test_fit_ring_rejects_an_impossible_fixed_ratio():
    with pytest.raises(ValueError, match="inner_scale_fixed"):
        whycon_fit.fit_ring(np.zeros((12, 12)), (6, 6), (4, 4), 0.0, 0.5, inner_scale_fixed=1.2)
