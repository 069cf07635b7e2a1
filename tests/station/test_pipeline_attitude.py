"""The pipeline levels each pose with the autopilot's attitude at capture time, on frames
rendered from a tilted camera, and falls back (named, tested) when the attitude is missing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.control.attitude import AttitudeSample
from dynmarker.geometry.camera import preset
from dynmarker.geometry.transforms import inv_T, make_T, rot_z
from dynmarker.markers.render import render
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.protocol.events import ShowDisplayed
from dynmarker.sim.multirotor import R_world_body
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.sim.telemetry import mavlink_angles
from dynmarker.sim.vehicle import VehicleParams, screen_pose
from dynmarker.station.pipeline import PipelineConfig, StationPipeline, StepResult
from dynmarker.vision.results import Detection

CAMERA = preset("640x480")
SCREEN = screen_preset("laptop").geometry()
T_BODY_CAM = VehicleParams().T_body_cam
SYNTH = SyntheticCamera(CAMERA, SCREEN, seed=1)
OFFSET_S = 777.0  # autopilot clock minus station clock


def tilted(p_body, roll_flu=0.0, pitch_flu=0.0, yaw=0.0):
    """T_cam_marker of a tilted body, and of the same body levelled (the truth to recover)."""
    T_wb = make_T(R_world_body(roll_flu, pitch_flu, yaw), np.asarray(p_body, dtype=float))
    T_wl = make_T(rot_z(yaw), np.asarray(p_body, dtype=float))
    return inv_T(T_wb @ T_BODY_CAM) @ screen_pose(), inv_T(T_wl @ T_BODY_CAM) @ screen_pose()


def started(attitude: str):
    p = StationPipeline(CAMERA, SCREEN, T_BODY_CAM, PipelineConfig(attitude=attitude))
    (cmd,) = p.start(0.0)
    p.on_show_sent(cmd, 0, 0.0)
    p.on_display_event(
        ShowDisplayed(0, cmd.config_id, 0.0, 0.002, 0.05, 0.053, 0.05, 0.053, 0.0, 0.001, 0)
    )
    return p, cmd


def feed(p: StationPipeline, roll_flu: float, pitch_flu: float, t0: float, t1: float) -> None:
    """The autopilot's stream: TIMESYNC, then ATTITUDE at 50 Hz over [t0, t1] station time."""
    clock = p.attitude.clock
    if clock.source != "timesync":
        assert clock.timesync_due(t0)
        assert clock.on_timesync(t0, t0 + 0.002 + OFFSET_S, t0 + 0.004)
    r, pt, y = mavlink_angles(R_world_body(roll_flu, pitch_flu, 0.0))
    n = round((t1 - t0) / 0.02)
    for k in range(n + 1):
        t = t0 + 0.02 * k
        p.attitude.on_sample(AttitudeSample(t + OFFSET_S, r, pt, y), t + 0.01)


def test_tilted_whycon_frame_is_levelled_with_telemetry_and_not_without():
    roll = math.radians(6.0)
    T_true, T_level_true = tilted((0.15, -0.05, 2.0), roll_flu=roll)
    estimates = {}
    for mode in ("telemetry", "none"):
        p, cmd = started(mode)
        img = SYNTH.capture(render(cmd.displayed_spec, SCREEN), T_true, rng=3)
        if mode == "telemetry":
            feed(p, roll, 0.0, 0.0, 0.5)
        res = p.process_frame(img, t_capture_s=0.31, now_s=0.43)
        assert res.config_id == cmd.config_id and res.family == "whycon"
        estimates[mode] = res
    good, bad = estimates["telemetry"], estimates["none"]
    assert good.attitude_status == "ok" and good.levelled_by == "telemetry"
    assert good.tilt_est_deg == pytest.approx(6.0, abs=1e-6)
    assert bad.attitude_status == "off" and bad.levelled_by == "assumed"
    t_true = T_level_true[:3, 3]
    err_good = np.linalg.norm(good.T_levelled_cam_marker[:2, 3] - t_true[:2])
    err_bad = np.linalg.norm(bad.T_levelled_cam_marker[:2, 3] - t_true[:2])
    # 6 deg at 2 m is 21 cm when taken as level; levelled, only the detector's error is left.
    assert err_bad > 0.17
    assert err_good < 0.03
    # Flown on: the levelled pose says "the marker is behind, a little to the left" (the body
    # is at +x, -y of it); the unlevelled one sees a sideways offset that is not there.
    assert good.v_body_mps[0] < -0.05
    assert abs(good.v_body_mps[1]) < abs(bad.v_body_mps[1])


def test_missing_attitude_holds_the_descent_of_a_whycon_pose_until_telemetry_is_back():
    T_true, _ = tilted((0.0, 0.0, 2.5))
    p, cmd = started("telemetry")
    img = SYNTH.capture(render(cmd.displayed_spec, SCREEN), T_true, rng=3)
    p.landing.request_landing()
    t = 0.3
    for _ in range(10):
        res = p.process_frame(img, t_capture_s=t, now_s=t + 0.12)
        t += 1 / 30
    assert res.attitude_status == "missing" and res.levelled_by == "assumed"
    assert res.attitude_hold and not res.descending
    assert res.control_reason == "descent held: attitude missing"
    assert p.n_attitude_fallbacks == 10
    # Telemetry arrives: levelled again, and the descent goes on.
    feed(p, 0.0, 0.0, t - 0.2, t + 0.3)
    res = p.process_frame(img, t_capture_s=t, now_s=t + 0.12)
    assert res.attitude_status == "ok" and res.levelled_by == "telemetry"
    assert not res.attitude_hold and res.descending
    # It stops again: the newest sample is older than max_hold_s at the next capture: stale.
    res = p.process_frame(img, t_capture_s=t + 0.5, now_s=t + 0.62)
    assert res.attitude_status == "stale" and res.attitude_hold
    assert p.n_attitude_fallbacks == 11


def test_missing_attitude_levels_an_aruco_pose_with_the_boards_own_normal():
    T_true, T_level_true = tilted((0.2, 0.1, 1.2), math.radians(-5.0), math.radians(7.0), 0.4)
    p, _ = started("telemetry")
    det = Detection(t_capture_s=1.0, family="aruco_board", T_cam_marker=T_true)
    res = StepResult(t_capture_s=1.0, t_s=1.1)
    T_level, hold = p.pilot.level(res, det)
    assert hold  # centred on, never come down on
    assert res.attitude_status == "missing" and res.levelled_by == "marker"
    tilt = math.degrees(math.acos(math.cos(math.radians(5)) * math.cos(math.radians(7))))
    assert res.tilt_est_deg == pytest.approx(tilt, abs=1e-6)
    # The board's own normal (exact here) recovers the level camera: translation and yaw.
    np.testing.assert_allclose(T_level[:3, 3], T_level_true[:3, 3], atol=1e-9)
    np.testing.assert_allclose(T_level[:3, :3], T_level_true[:3, :3], atol=1e-9)
