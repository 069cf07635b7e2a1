"""The frame-cost bench instrumentation: it times, keeps the floor calls, changes nothing."""

from __future__ import annotations

import cv2
import numpy as np

import dynmarker.sim.synthetic_camera as cam_mod
from dynmarker.bench import frame_cost
from dynmarker.geometry.camera import preset as camera_preset
from dynmarker.markers.screen_presets import screen_preset


def _capture(cam, fb, T):
    return cam.capture(
        fb,
        T,
        rng=3,
        velocity_cam_mps=np.array([0.3, 0.1, -0.2]),
        angular_velocity_cam_radps=np.array([0.05, -0.02, 0.1]),
        exposure_time_s=0.008,
        readout_s=0.018,
        jpeg_quality=80,
    )


def test_recorder_times_the_camera_and_keeps_the_floor_calls_without_changing_the_image(
    monkeypatch,
):
    cam = cam_mod.SyntheticCamera(
        camera_preset("640x480"), screen_preset("laptop").geometry(), seed=2
    )
    fb = np.full((cam.screen.height_px, cam.screen.width_px), 255, np.uint8)
    fb[200:800, 600:1300] = 0
    T = np.eye(4)
    T[:3, 3] = [0.04, -0.02, 1.2]
    plain = _capture(cam, fb, T)
    timer = frame_cost._Timer()
    rec = frame_cost._Cv2Recorder(cv2, timer, every=1)
    monkeypatch.setattr(cam_mod, "cv2", rec)
    rec.new_frame()
    timed = _capture(cam, fb, T)
    np.testing.assert_array_equal(timed, plain)
    assert set(rec.kept) == {
        "ground_warp",
        "screen_warp",
        "canvas_to_sensor_remap",
        "optical_blur",
        "jpeg_encode",
        "jpeg_decode",
    }
    assert timer.calls["warpPerspective"] == 2 and timer.calls["imencode"] == 1
    assert timer.cpu_s["warpPerspective"] > 0
    # A kept call re-runs to the same result (its arguments were copied, not aliased).
    f, args, kwargs = rec.kept["jpeg_encode"][0]
    ok, buf = f(*args, **kwargs)
    assert ok and cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE).shape == plain.shape
    assert frame_cost._min_cpu_ms(f, args, kwargs, 2) >= 0.0


def test_recorder_skips_frames_between_the_kept_ones(monkeypatch):
    timer = frame_cost._Timer()
    rec = frame_cost._Cv2Recorder(cv2, timer, every=3)
    img = np.zeros((8, 8), np.uint8)
    for _ in range(6):
        rec.new_frame()
        rec.imencode(".jpg", img)
    assert len(rec.kept["jpeg_encode"]) == 2  # frames 3 and 6
    assert timer.calls["imencode"] == 6
    assert rec.IMREAD_GRAYSCALE == cv2.IMREAD_GRAYSCALE  # constants pass through
