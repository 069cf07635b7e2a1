"""A frame whose rolling-shutter window straddles a display refresh shows two configs.

Rendered for real (CameraRig over a DisplayHistory with a WhyCon -> ArUco
change in the middle of the frame's readout) and fed to the real pipeline:
it must never be paired with either model unless the detection names its
config (id banks), and then the pose must be right.
"""

from __future__ import annotations

import numpy as np
import pytest

from dynmarker.bench.perception_eval import judge
from dynmarker.geometry.camera import preset
from dynmarker.geometry.transforms import make_T
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.protocol.events import ShowDisplayed
from dynmarker.sim.camera_settings import SensorSettings
from dynmarker.sim.scenarios import ImageLink
from dynmarker.sim.vehicle import R_BODY_CAM_DOWN, VehicleParams, screen_pose
from dynmarker.sim.world import CameraRig, DisplayHistory
from dynmarker.station.pipeline import PipelineConfig, StationPipeline

TB0_S, TB1_S = 0.030, 2.000  # presented times of config 0 (WhyCon) and 1 (ArUco)
SENSOR = SensorSettings(auto_exposure=False, cloud=False, glare=False)


@pytest.fixture(scope="module")
def world():
    cam = preset("640x480")
    screen = screen_preset("laptop").geometry()
    link = ImageLink(jpeg_quality=None, sensor=SENSOR)
    return cam, screen, link


def _pipeline(cam, screen, *, id_banks: bool, window_s: float):
    cfg = PipelineConfig(id_banks=id_banks, capture_time_error_s=0.001, sensing_window_s=window_s)
    p = StationPipeline(cam, screen, VehicleParams().T_body_cam, cfg)
    c0 = p.start(0.0)[0]
    p.on_show_sent(c0, 1, 0.0)
    p.on_display_event(_displayed(1, c0.config_id, 0.0, TB0_S))
    c1 = None
    for i in range(60):  # close to the screen the controller switches to ArUco
        c1 = p.controller.update(0.6, 0.1 + 0.025 * i)
        if c1 is not None:
            break
    assert c1 is not None and c1.model_spec.kind != c0.model_spec.kind
    p.on_show_sent(c1, 2, TB1_S - 0.02)
    p.on_display_event(_displayed(2, c1.config_id, TB1_S - 0.02, TB1_S))
    return p, c0, c1


def _displayed(seq: int, config_id: int, t0: float, tb: float) -> ShowDisplayed:
    return ShowDisplayed(
        seq=seq,
        config_id=config_id,
        t0_s=t0,
        t_received_s=t0 + 0.004,
        tb_s=tb,
        tc_s=tb + 0.006,
        d_ms_s=tb - t0,
        d_mu_s=tb + 0.006 - t0,
        clock_offset_s=0.0,
        clock_rtt_s=0.002,
        retransmits=0,
    )


def _mixed_frame(cam, screen, link, c0, c1):
    rig = CameraRig(cam, screen, screen_pose(), link, seed=3)
    history = DisplayHistory(screen)
    history.add(TB0_S, c0.config_id, c0.displayed_spec)
    history.add(TB1_S, c1.config_id, c1.displayed_spec)
    T_world_cam = make_T(R_BODY_CAM_DOWN, np.array([0.0, 0.0, 0.6]))
    # The refresh falls in the middle of the frame's window (on the marker's rows).
    t_end = TB1_S + rig.window_s / 2
    frame = rig.expose(T_world_cam, history, t_end)
    pure0 = rig.capture(T_world_cam, history.at(TB1_S - 0.5).framebuffer)
    pure1 = rig.capture(T_world_cam, history.at(TB1_S + 0.5).framebuffer)
    return rig, frame, t_end, pure0, pure1


def test_the_frame_really_mixes_two_configs(world):
    cam, screen, link = world
    _, c0, c1 = _pipeline(cam, screen, id_banks=False, window_s=0.0)
    rig, frame, _, pure0, pure1 = _mixed_frame(cam, screen, link, c0, c1)
    assert frame.config_ids == (c0.config_id, c1.config_id)
    # The sensor integrates linear radiance: undo the encoding gamma before comparing.
    img, p0, p1 = ((x.astype(float) / 255.0) ** 2.2 for x in (frame.image, pure0, pure1))
    h = cam.height_px
    e = link.exposure_s
    for rows in (slice(185, 215), slice(225, 255), slice(265, 295)):
        a, b = img[rows, 250:390], p0[rows, 250:390]
        c = p1[rows, 250:390]
        differs = np.abs(c - b) > 0.3  # pixels where the two markers differ
        # The share of the new config in this band: img = (1 - alpha) p0 + alpha p1.
        alpha = float(((a - b) * (c - b))[differs].sum() / ((c - b) ** 2)[differs].sum())
        # Row r is exposed over tau_r +- e/2 (tau_r: readout ((r + 0.5) / h - 0.5)); the
        # refresh is at 0, so the new config lights the last (tau_r + e/2) / e of it.
        r = (rows.start + rows.stop - 1) / 2
        tau = rig.readout_s * ((r + 0.5) / h - 0.5)
        expected = min(max((tau + e / 2) / e, 0.0), 1.0)
        assert alpha == pytest.approx(expected, abs=0.08), (rows, alpha, expected)
    # A global shutter (readout 0) would give every row the same share: these differ.
    assert rig.readout_s > 0.015


def test_a_mixed_frame_is_not_paired_without_banks(world):
    cam, screen, link = world
    p, c0, c1 = _pipeline(cam, screen, id_banks=False, window_s=SENSOR.window_s)
    _, frame, t_end, _, _ = _mixed_frame(cam, screen, link, c0, c1)
    res = p.process_frame(frame.image, t_end, t_end + 0.1)
    assert res.config_id is None and res.T_cam_marker is None
    assert res.invalidated


def test_without_the_window_in_the_margin_it_would_be_paired(world):
    # The same frame, a station that thinks the capture is instantaneous: the frame's
    # stamp is past tb + margin, so it pairs a frame that is half the other config.
    cam, screen, link = world
    p, c0, c1 = _pipeline(cam, screen, id_banks=False, window_s=0.0)
    _, frame, t_end, _, _ = _mixed_frame(cam, screen, link, c0, c1)
    lookup = p.timeline.lookup(t_end, t_end + 0.1)
    assert not lookup.ambiguous and lookup.config_id == c1.config_id


def test_with_banks_a_mixed_frame_is_paired_only_by_name_and_right(world):
    cam, screen, link = world
    p, c0, c1 = _pipeline(cam, screen, id_banks=True, window_s=SENSOR.window_s)
    _, frame, t_end, _, _ = _mixed_frame(cam, screen, link, c0, c1)
    res = p.process_frame(frame.image, t_end, t_end + 0.1)
    if res.config_id is not None:
        assert res.by_bank  # named by the detection, never by the timeline
        assert res.config_id in frame.config_ids
        T_true = frame.T_cam_marker_mid
        assert judge(res.detection, T_true, res.config_id).correct
    # And the timeline alone would not have paired it.
    assert p.timeline.lookup(t_end, t_end + 0.1).ambiguous


def test_frames_between_lists_what_was_on_screen(world):
    _, screen, _ = world
    h = DisplayHistory(screen)
    from dynmarker.markers.specs import Blank

    h.add(1.0, 5, Blank())
    h.add(2.0, 6, Blank())
    assert [f.config_id for _, _, f in h.frames_between(1.5, 1.9)] == [5]
    spans = h.frames_between(1.5, 2.5)
    assert [(a, b, f.config_id) for a, b, f in spans] == [(1.5, 2.0, 5), (2.0, 2.5, 6)]
    assert [f.config_id for _, _, f in h.frames_between(0.0, 1.0)] == [None]  # 5 from 1.0 on
    assert [f.config_id for _, _, f in h.frames_between(0.0, 1.01)] == [None, 5]
    with pytest.raises(ValueError):
        h.frames_between(2.0, 1.0)


def test_a_negative_sensing_window_is_refused(world):
    cam, screen, _ = world
    with pytest.raises(ValueError, match="sensing_window_s"):
        StationPipeline(
            cam, screen, VehicleParams().T_body_cam, PipelineConfig(sensing_window_s=-0.01)
        )
