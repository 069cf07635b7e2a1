"""No WhyCon in 500 marker-free frames of textured ground (with and without a blank screen)."""

from __future__ import annotations

import math

import numpy as np

from dynmarker.geometry.camera import preset
from dynmarker.geometry.transforms import make_T, rot_x, rot_y, rot_z
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Blank, WhyCon
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.vision.whycon import WhyConDetector

CAM = preset("640x480")
# A 13.3" full-HD laptop panel, 294 x 166 mm.
SCREEN = ScreenGeometry(
    width_px=1920, height_px=1080, px_per_mm=math.hypot(1920, 1080) / (13.3 * 25.4)
)
# Several ratios, so that the area-ratio test is as permissive as a real station's.
MODELS = {
    i: WhyCon(outer_diameter_mm=100, inner_diameter_mm=r).model_3d()
    for i, r in enumerate((30, 45, 60, 75), start=1)
}


def _random_pose(rng: np.random.Generator, see_screen: bool) -> np.ndarray:
    """T_cam_marker: a camera 0.4..8 m above the ground plane, tilted up to 40 degrees."""
    h = rng.uniform(0.4, 8.0)
    R = rot_z(rng.uniform(-math.pi, math.pi))
    R = rot_x(math.radians(rng.uniform(-40, 40))) @ rot_y(math.radians(rng.uniform(-40, 40))) @ R
    look = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), 1.0])
    c_view = look / np.linalg.norm(look) * h  # the plane point on this ray
    # Ground only: the screen's origin lies 3..6 m along the plane from there.
    p_m = np.zeros(3) if see_screen else np.append(rng.uniform(3.0, 6.0) * _unit2(rng), 0.0)
    return make_T(R, c_view - R @ p_m)


def _unit2(rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(-math.pi, math.pi)
    return np.array([math.cos(a), math.sin(a)])


def test_no_detection_in_500_marker_free_frames():
    blank = render(Blank(), SCREEN)
    rng = np.random.default_rng(2024)
    n_images = 0
    detections = []
    for seed in range(5):
        sc = SyntheticCamera(CAM, SCREEN, ground_texture_seed=seed, seed=seed)
        det = WhyConDetector(CAM)  # one detector per sequence: tracking state carries over
        for k in range(100):
            T = _random_pose(rng, see_screen=k % 2 == 0)
            img = sc.capture(
                blank,
                T,
                rng=rng,
                exposure=float(rng.uniform(0.5, 2.0)),
                blur_sigma_px=float(rng.uniform(0.3, 1.5)),
            )
            n_images += 1
            d = det.detect(img, MODELS, t_capture_s=0.05 * k)
            if d is not None:
                detections.append((seed, k, d.extra["bbox_px"]))
    assert n_images == 500
    assert detections == []
