"""The first sighting of a config: undetected frames just before its first detection,
searched again with the detector state that found it (real renders, real detector)."""

from __future__ import annotations

import numpy as np

from dynmarker.geometry.camera import preset
from dynmarker.geometry.transforms import inv_T, make_T
from dynmarker.markers.render import render
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.protocol.events import ShowDisplayed
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.sim.vehicle import R_BODY_CAM_DOWN, VehicleParams, screen_pose
from dynmarker.station.pipeline import PipelineConfig, StationPipeline

CAMERA = preset("640x480")
SCREEN = screen_preset("laptop").geometry()
SYNTH = SyntheticCamera(CAMERA, SCREEN, seed=1)


def image(fb: np.ndarray, x_m: float, rng: int) -> np.ndarray:
    T_world_cam = make_T(R_BODY_CAM_DOWN, np.array([x_m, 0.05, 2.2]))
    return SYNTH.capture(fb, inv_T(T_world_cam) @ screen_pose(), rng=rng)


def _pipeline(**kw) -> StationPipeline:
    return StationPipeline(CAMERA, SCREEN, VehicleParams().T_body_cam, PipelineConfig(**kw))


def _displayed_first(p: StationPipeline):
    # (A frame processed before start already had the controller issue it.)
    cmd = (p.start(0.0) or [p.current])[0]
    p.on_show_sent(cmd, 0, 0.0)
    p.on_display_event(ShowDisplayed(0, 0, 0.0, 0.002, 0.02, 0.025, 0.02, 0.025, 0.0, 0.001, 0))
    return cmd


def test_frames_the_first_detection_came_after_are_found_again():
    p = _pipeline()
    fb = render(_pipeline().start(0.0)[0].displayed_spec, SCREEN)  # what p will show first
    blank = np.zeros((SCREEN.height_px, SCREEN.width_px), np.uint8)
    # Frames before any config is known are not searched (nothing to search for): they
    # stand for the frames a cold search missed. A blank screen, then three frames that
    # already show the marker.
    early = [(image(blank, 0.20, 1), 0.00)] + [
        (image(fb, 0.20 + 0.004 * i, 2 + i), 0.033 * (i + 1)) for i in range(3)
    ]
    for img, t in early:
        res = p.process_frame(img, t_capture_s=t, now_s=t + 0.1)
        assert res.detection is None
    cmd = _displayed_first(p)
    res = p.process_frame(image(fb, 0.216, 9), t_capture_s=0.132, now_s=0.232)
    assert res.detection is not None and res.detection.config_id == cmd.config_id
    # The three frames showing it are found again, newest first; the blank one stops it.
    assert res.first_sighting_t_capture_s == early[1][1]
    # A config is timed once: the next detection of it gives nothing.
    res = p.process_frame(image(fb, 0.22, 10), t_capture_s=0.165, now_s=0.265)
    assert res.detection is not None and res.first_sighting_t_capture_s is None


def test_a_ring_elsewhere_is_not_a_sighting_and_without_earlier_frames_it_is_this_frame():
    p = _pipeline()
    cmd = _displayed_first(p)
    fb = render(cmd.displayed_spec, SCREEN)
    det = p.pairing._detect(image(fb, 0.2, 3), {0: cmd.model_spec}, 0.3)
    assert det is not None
    # The same marker seen 40 cm away (far outside the place it was found at).
    elsewhere = [(image(fb, -0.2, 4), 0.27)]
    assert p.pairing.resight(elsewhere, det) == []
    same = [(image(fb, 0.199, 5), 0.27), (image(fb, -0.2, 6), 0.24)]
    assert p.pairing.resight(same, det) == [0.27]
    # Through process_frame with no undetected frames before: its own capture time.
    res = p.process_frame(image(fb, 0.2, 7), t_capture_s=0.4, now_s=0.5)
    assert res.detection is not None and res.first_sighting_t_capture_s == 0.4
    # Turned off: its own capture time although the frame before showed the marker.
    q = _pipeline(resight_frames=0)
    assert q.process_frame(image(fb, 0.2, 8), t_capture_s=0.2, now_s=0.3).detection is None
    _displayed_first(q)
    res = q.process_frame(image(fb, 0.2, 9), t_capture_s=0.3, now_s=0.4)
    assert res.detection is not None and res.first_sighting_t_capture_s == 0.3
