"""No ArUco marker is ever reported on 500 marker-free images of textured ground."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ARUCO_DICTIONARIES, ArucoBoard, Blank
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.vision.aruco import ArucoBoardDetector

CAM = preset("640x480")
SCREEN = ScreenGeometry(width_px=1920, height_px=1080, px_per_mm=5.0)
N_IMAGES = 500


def marker_free_images():
    """500 frames: five ground textures, heights 0.3-6 m, tilts up to 50 degrees,
    the blank screen in view or not, some with motion blur or JPEG."""
    rng = np.random.default_rng(2024)
    blank = render(Blank(), SCREEN)
    cams = [SyntheticCamera(CAM, SCREEN, ground_texture_seed=s, seed=s) for s in range(5)]
    for k in range(N_IMAGES):
        sc = cams[k % len(cams)]
        d = float(rng.uniform(0.3, 6.0))
        T = viewing_T_cam_marker(
            d,
            tilt_rad=math.radians(rng.uniform(0, 50)),
            tilt_azimuth_rad=rng.uniform(0, 2 * math.pi),
            yaw_rad=rng.uniform(-math.pi, math.pi),
            target_marker_m=np.array([*rng.uniform(-1.5, 1.5, 2) * d, 0.0]),
        )
        kw = {}
        if k % 4 == 1:
            kw["velocity_cam_mps"] = rng.uniform(-2, 2, 3)
        if k % 5 == 2:
            kw["jpeg_quality"] = int(rng.integers(40, 90))
        yield sc.capture(blank, T, rng=rng, exposure=float(rng.uniform(0.6, 1.4)), **kw)


@pytest.fixture(scope="module")
def images() -> list[np.ndarray]:
    return list(marker_free_images())


def test_no_aruco_marker_on_textured_ground(images):
    assert len(images) == N_IMAGES
    # Every id of the dictionary, as one model: any decoded marker would count.
    n_ids = ARUCO_DICTIONARIES["DICT_4X4_50"][1]
    everything = ArucoBoard(
        ids=tuple(range(n_ids)), cols=10, rows=5, marker_length_mm=10, separation_mm=2
    ).model_3d()
    det = ArucoBoardDetector(CAM)
    raw_hits = []
    poses = []
    for k, img in enumerate(images):
        raw = det.detect_markers(img)
        if raw:
            raw_hits.append((k, [m.marker_id for m in raw]))
        d = det.detect(img, {0: everything}, t_capture_s=0.033 * k)
        if d is not None:
            poses.append(k)
    assert raw_hits == []
    assert poses == []


def test_the_images_are_varied_ground_not_flat(images):
    # The harness itself: textured (not uniform) and different from frame to frame.
    stds = [float(img.std()) for img in images[:50]]
    assert min(stds) > 4.0
    assert len({img[::8, ::8].tobytes() for img in images}) == N_IMAGES
