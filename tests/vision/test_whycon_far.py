"""WhyCon at its range limit: the largest ring a laptop holds, seen from 9 m (7 px).

Rendered by the simulator's camera rig (rolling shutter, motion blur,
auto-exposure, noise, JPEG 80, glare; the laptop's bezel and textured ground
around the screen), on seeds the acquisition benchmark does not use.
Asserted: the model fit with the screen's surround modelled keeps the range
within a few per cent where the all-white surround reads the ring far too
large; the hole path finds rings that segmentation does not, and gives a fix
only on the second sighting; the surround comes from the station's screen.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.bench import acquisition as acq
from dynmarker.geometry.camera import preset
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.markers.specs import WhyCon
from dynmarker.sim.vehicle import screen_pose
from dynmarker.sim.world import CameraRig, DisplayHistory
from dynmarker.station.pipeline import PipelineConfig, StationPipeline
from dynmarker.station.run import pipeline_T_body_cam
from dynmarker.vehicles.landing_target import CameraMount
from dynmarker.vision import whycon_fit, whycon_holes
from dynmarker.vision.whycon import WhyConDetector

DISTANCE_M = 9.0
LIN = (np.arange(256) / 255.0) ** 2.2


def _frames(seed: int, n: int, distance_m: float = DISTANCE_M, rig: str = "default"):
    """``n`` frames of a hover over the rig's screen showing its largest ring: (image,
    capture time, true T_cam_marker), and the family under test."""
    sc, camera, screen, fut = acq._setup(rig, "whycon")
    rng = np.random.default_rng([seed, 0xFA7])
    world = CameraRig(
        camera, screen, screen_pose(yaw_rad=rng.uniform(-math.pi, math.pi)), sc.image, seed=seed
    )
    history = DisplayHistory(screen)
    history.refresh_hz = sc.display_refresh_hz
    history.add(0.0, 1, fut.spec)
    flight = acq._flight_over_screen(rng, distance_m, camera)
    out = []
    t = 0.02
    for _ in range(n):
        exp = world.expose(flight.T_world_cam(t), history, t, *flight.motion_cam(t))
        out.append((exp.image, exp.t_mid_s, exp.T_cam_marker_mid))
        t += 1.0 / sc.camera_fps
    return out, fut, camera


def _true_centre_and_radius_px(fut, camera, T_cam_marker):
    th = np.linspace(0, 2 * math.pi, 64, endpoint=False)
    r_m = fut.model.outer_diameter_m / 2
    pts = np.column_stack([r_m * np.cos(th), r_m * np.sin(th), 0 * th, 1 + 0 * th])
    pts[:, :3] += fut.model.center_marker_m
    px = camera.project_points((pts @ T_cam_marker.T)[:, :3])
    c = px.mean(axis=0)
    return c, float(np.mean(np.linalg.norm(px - c, axis=1)))


def test_the_surround_model_removes_the_bezel_bias_of_a_7px_ring():
    errs = {"white": [], "surround": []}
    for seed in (501, 502, 503):
        frames, fut, camera = _frames(seed, 16)
        k = fut.model.diameter_ratio
        sur = fut.model.surround_in_radii()
        assert sur is not None and sur[1] == pytest.approx(-165.24 / 137.879, rel=0.01)
        for img, _, T in frames[4:]:
            c, r_px = _true_centre_and_radius_px(fut, camera, T)
            assert 3.0 < r_px < 4.0  # 7 px across
            u0, v0 = int(c[0]) - 10, int(c[1]) - 10
            L = LIN[img[v0 : v0 + 21, u0 : u0 + 21]]
            seed_c = (c[0] - u0 + 0.3, c[1] - v0 - 0.3)
            for name, kw in (("white", {}), ("surround", {"surround": sur})):
                fit = whycon_fit.fit_ring(
                    L, seed_c, (1.1 * r_px,) * 2, 0.0, k, inner_scale_fixed=k, **kw
                )
                assert fit is not None
                errs[name].append(r_px / math.sqrt(fit.semi_axes_px[0] * fit.semi_axes_px[1]) - 1)
    white, sur = np.array(errs["white"]), np.array(errs["surround"])
    # All-white surround: the bezel a pixel beyond the screen's edge reads as band.
    assert np.median(white) < -0.08
    assert abs(np.median(sur)) < 0.03
    assert np.mean(np.abs(sur) < 0.05) >= 0.9


def test_fit_ring_refuses_a_surround_that_does_not_hold_the_ring():
    L = np.full((15, 15), 0.5)
    with pytest.raises(ValueError, match="surround must hold the ring"):
        whycon_fit.fit_ring(L, (7, 7), (3, 3), 0.0, 0.45, surround=(-0.9, -2, 2, 2))


def _acquired(frames, fut, camera, **options) -> tuple[int | None, int]:
    """The index of the first frame with a correct fix (None: none), and wrong fixes."""
    det = WhyConDetector(camera, **options)
    wrong = 0
    for i, (img, t, T) in enumerate(frames):
        d = det.detect(img, {1: fut.model}, t)
        if d is None:
            continue
        if acq._correct(("position", d.t_cam_marker_m), T, fut, camera):
            return i, wrong
        wrong += 1
    return None, wrong


def test_far_rings_are_acquired_through_their_hole_and_not_without():
    with_holes, without, wrong_total = 0, 0, 0
    for seed in (511, 512, 513, 514, 515, 516):
        frames, fut, camera = _frames(seed, 20)
        i, wrong = _acquired(frames, fut, camera)
        wrong_total += wrong
        with_holes += i is not None
        i0, _ = _acquired(frames, fut, camera, hole_seeds_per_frame=0)
        without += i0 is not None
    assert with_holes >= 5
    assert without <= with_holes - 2
    # Wrong fixes before the first correct one: a 7 px ring's range is still noisy
    # (measured: 1 in 300 frames off by more than 5 %).
    assert wrong_total <= 2


def test_a_hole_seeded_ring_gives_a_fix_only_on_its_second_sighting():
    frames, fut, camera = _frames(521, 12)
    det = WhyConDetector(camera)
    models = {1: fut.model}
    # Find a frame pair the hole path sees, with a fresh detector each time.
    for (a, ta, _), (b, tb, Tb) in zip(frames[:-1], frames[1:], strict=True):
        det.reset()
        n0 = det.rejections["hole_seed"]
        first = det.detect(a, models, ta)
        if first is not None or det.rejections["hole_seed"] == n0:
            continue
        assert det._hole_pending is not None  # seen once, held back
        second = det.detect(b, models, tb)
        if second is None:
            continue
        assert second.extra["fitted"]
        assert acq._correct(("position", second.t_cam_marker_m), Tb, fut, camera)
        # The same frame twice with a reset between: one look again, no fix.
        det.reset()
        assert det.detect(b, models, tb) is None
        # The frame before, seen after it (the station's resight searches backwards
        # with this state): the earlier sighting confirms too, so the change's first
        # frame is found and the latency is not measured a frame late.
        back = det.detect(a, models, ta)
        assert back is not None and back.extra["fitted"]
        return
    pytest.fail("no frame pair in which the hole path saw the ring")


def test_the_stations_whycon_models_carry_its_screen():
    camera = preset("640x480")
    screen = screen_preset("laptop").geometry()
    pipe = StationPipeline(camera, screen, pipeline_T_body_cam(CameraMount()), PipelineConfig())
    spec = WhyCon(outer_diameter_mm=100.0, inner_diameter_mm=50.0, center_offset_mm=(20.0, 0.0))
    model = pipe.pairing._model_3d(7, spec)
    w, h = screen.size_mm
    assert model.surround_marker_m == pytest.approx((-w / 2000, -h / 2000, w / 2000, h / 2000))
    # From the ring's centre, in outer radii: the offset moves the ring right.
    x0, y0, x1, y1 = model.surround_in_radii()
    assert x0 == pytest.approx((-w / 2 - 20) / 50) and x1 == pytest.approx((w / 2 - 20) / 50)
    assert y0 == pytest.approx(-h / 100) and y1 == pytest.approx(h / 100)
    # A model without a screen has none, and one whose screen does not hold it none either.
    assert spec.model_3d().surround_in_radii() is None
    assert spec.model_3d((110.0, 300.0)).surround_in_radii() is None


def test_detector_refuses_a_negative_hole_budget():
    with pytest.raises(ValueError, match="hole_seeds_per_frame"):
        WhyConDetector(preset("640x480"), hole_seeds_per_frame=-1)


def test_with_two_ratios_in_play_a_small_ring_never_names_the_other_model():
    """The id banks' two ratios (0.45, 0.60) on an 8 px ring: the held-ratio fits name
    the model only by a margin, and never a ratio that needs a black below zero; the
    first fit takes no blur prior. Named right or not at all."""
    named = {1: 0, 2: 0, None: 0}
    for seed in (551, 552, 553):
        frames, fut, camera = _frames(seed, 16, distance_m=8.0)
        spec = fut.spec
        other = WhyCon(
            outer_diameter_mm=spec.outer_diameter_mm,
            inner_diameter_mm=round(0.6 * spec.outer_diameter_mm, 3),
        )
        models = {1: fut.model, 2: other.model_3d(acq._setup("default", "whycon")[2].size_mm)}
        det = WhyConDetector(camera)
        for img, t, _ in frames:
            d = det.detect(img, models, t)
            if d is not None and d.extra.get("fitted"):
                named[d.config_id] += 1
    assert named[2] == 0
    assert named[1] >= 20


def test_a_straight_edge_where_a_tracked_tiny_ring_was_is_not_kept():
    """A beacon's dark-to-bright boundary (rolling shutter) over a tracked 7 px ring's
    place gives no ring; the ray test that guards the tracked fit below 8 px passes the
    ring and refuses the edge. (This drawn edge is already refused before the ray
    test; the one the landing met, in seed 13 from 10 m, was not.)"""
    frames, fut, camera = _frames(561, 12)
    det = WhyConDetector(camera)
    models = {1: fut.model}
    tracked = seen_in = None
    for img, t, _ in frames[:-1]:
        d = det.detect(img, models, t)
        if d is not None:
            tracked, seen_in = d, img
            break
    assert tracked is not None and tracked.outer_diameter_px < 8.0
    img, t, _ = frames[-1]
    u, v = (int(round(c)) for c in tracked.extra["center_px"])
    edge = img.copy()
    patch = edge[v - 12 : v + 13, u - 20 : u + 21]
    white, black = int(np.percentile(patch, 95)), int(np.percentile(patch, 5))
    patch[:] = white
    patch[: 12 + 1, :] = black  # the upper half dark: a straight edge through the centre
    assert det.detect(edge, models, t) is None
    # The ray test itself: the ring at its centre passes, the edge there does not.
    kw = {"max_outer_px": 12.0, "min_outer_px": 4.0, "min_contrast": 20.0}
    ratios = [fut.model.diameter_ratio]
    c = tracked.extra["center_px"]
    assert whycon_holes.ring_at(seen_in, c, ratios, **kw) is not None
    assert whycon_holes.ring_at(edge, c, ratios, **kw) is None


def _open_band(img: np.ndarray, centre_px, outer_px: float, share: float) -> np.ndarray:
    """``img`` with the ring's band painted over with the screen's white across
    ``share`` of its circle (a glare patch or a leg over a third of a tiny ring)."""
    cx, cy = centre_px
    r = outer_px / 2
    white = int(np.percentile(img[int(cy) - 8 : int(cy) + 9, int(cx) - 8 : int(cx) + 9], 97))
    yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    rr = np.hypot(yy - cy, xx - cx)
    sector = np.abs(np.arctan2(yy - cy, xx - cx)) < math.pi * share
    out = img.copy()
    out[(rr > 0.3 * r) & (rr < r + 1.5) & sector] = white
    return out


@pytest.mark.parametrize("seed", [562, 563])
def test_the_ray_test_refuses_a_tracked_tiny_ring_the_fit_alone_keeps(seed, monkeypatch):
    """The counter ``fit_tracked_rays`` fires: a tracked 7 px ring, its band open over a
    third of its circle in the next frame, is explained by the model fit from the prior
    (kept with the ray test off) and refused by the rays (not 9 of 12 closed)."""
    from dynmarker.vision import whycon as whycon_mod

    def tracked_then_opened():
        frames, fut, camera = _frames(seed, 12)
        det = WhyConDetector(camera)
        models = {1: fut.model}
        k = 0
        while (d := det.detect(frames[k][0], models, frames[k][1])) is None and k < 10:
            k += 1
        assert d is not None and d.outer_diameter_px < 8.0
        img, t, _ = frames[k + 1]
        opened = _open_band(img, d.extra["center_px"], d.outer_diameter_px, 0.34)
        return det, det.detect(opened, models, t)

    det, out = tracked_then_opened()
    assert out is None and det.rejections["fit_tracked_rays"] == 1
    monkeypatch.setattr(whycon_mod, "TRACKED_RAYS_BELOW_PX", 0.0)
    det, out = tracked_then_opened()
    assert out is not None and out.extra.get("fitted") and det.rejections["fit_tracked_rays"] == 0
