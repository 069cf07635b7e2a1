"""The station pipeline on synthetic frames: pairing by the a(t) timeline, poses, commands."""

from __future__ import annotations

import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.transforms import inv_T, make_T, rot_z
from dynmarker.markers.render import render
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.protocol.events import ShowDisplayed
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.sim.vehicle import R_BODY_CAM_DOWN, VehicleParams, screen_pose
from dynmarker.station.pipeline import PipelineConfig, StationPipeline, desired_T_cam_marker

CAMERA = preset("640x480")
SCREEN = screen_preset("laptop").geometry()
T_BODY_CAM = VehicleParams().T_body_cam
SYNTH = SyntheticCamera(CAMERA, SCREEN, seed=1)


def frame(spec, x_m: float, y_m: float, h_m: float, yaw_rad: float = 0.0) -> tuple:
    """Image of ``spec`` from a level camera at world (x, y, h), and the true T_cam_marker."""
    T_world_cam = make_T(rot_z(yaw_rad) @ R_BODY_CAM_DOWN, np.array([x_m, y_m, h_m]))
    T_cam_marker = inv_T(T_world_cam) @ screen_pose()
    return SYNTH.capture(render(spec, SCREEN), T_cam_marker, rng=3), T_cam_marker


def displayed(cmd, seq: int, t0: float, tb: float) -> ShowDisplayed:
    return ShowDisplayed(
        seq, cmd.config_id, t0, t0 + 0.002, tb, tb + 0.003, tb - t0, tb + 0.003 - t0, 0.0, 0.001, 0
    )


def started(config: PipelineConfig, t0: float = 0.0):
    p = StationPipeline(CAMERA, SCREEN, T_BODY_CAM, config)
    cmds = p.start(t0)
    assert len(cmds) == 1 and cmds[0].model_spec.kind == "whycon"
    p.on_show_sent(cmds[0], 0, t0)
    assert p.start(t0) == []  # only once
    return p, cmds[0]


def test_no_pose_before_the_display_said_the_marker_is_on_screen():
    p, cmd = started(PipelineConfig(id_banks=False))
    img, _ = frame(cmd.displayed_spec, 0.2, 0.0, 2.0)
    res = p.process_frame(img, t_capture_s=0.20, now_s=0.32)
    assert res.invalidated and res.T_cam_marker is None and res.config_id is None
    assert np.all(res.v_body_mps == 0) and res.yaw_rate_radps == 0.0
    p.on_display_event(displayed(cmd, 0, 0.0, tb=0.05))
    res = p.process_frame(img, t_capture_s=0.25, now_s=0.37)
    assert not res.invalidated and res.config_id == cmd.config_id
    assert res.family == "whycon"


def test_paired_pose_is_measured_and_flown_towards_the_marker():
    p, cmd = started(PipelineConfig(id_banks=False))
    p.on_display_event(displayed(cmd, 0, 0.0, tb=0.05))
    # Camera 0.3 m along world +x of the screen centre, 2 m up, yaw 0.
    img, T_true = frame(cmd.displayed_spec, 0.3, 0.0, 2.0)
    res = p.process_frame(img, t_capture_s=0.3, now_s=0.42)
    assert res.T_cam_marker is not None
    assert res.distance_m == pytest.approx(np.linalg.norm(T_true[:3, 3]), rel=0.02)
    assert res.T_cam_marker[:3, 3] == pytest.approx(T_true[:3, 3], abs=0.03)
    # The marker lies behind (world -x = body -x at yaw 0): fly backwards, towards it.
    assert res.v_body_mps[0] < -0.1
    assert abs(res.v_body_mps[1]) < 0.05
    assert res.phase == "track"
    # WhyCon gives no yaw: no yaw command.
    assert res.yaw_rate_radps == 0.0


def test_id_banks_pair_a_frame_that_names_its_config_without_waiting():
    p, cmd = started(PipelineConfig(id_banks=True))
    img, _ = frame(cmd.displayed_spec, 0.0, 0.1, 2.0)
    # Before the first config is known to be on screen the screen may still be blank,
    # where a detection naming config 0 can only be a false fix: nothing is paired.
    res = p.process_frame(img, t_capture_s=0.1, now_s=0.22)
    assert res.config_id is None and res.T_cam_marker is None
    assert res.detection is not None  # seen (the latency estimate learns from it), not flown
    assert np.all(res.v_body_mps == 0)
    p.on_display_event(displayed(cmd, 0, 0.0, tb=0.05))
    # A frame not surely captured after that presentation is still not paired ...
    margin = p.margin_s
    res = p.process_frame(img, t_capture_s=0.05 + 0.5 * margin, now_s=0.25)
    assert res.config_id is None
    # ... one surely after it is, by the detection's ratio.
    res = p.process_frame(img, t_capture_s=0.05 + margin + 0.01, now_s=0.26)
    assert res.config_id == cmd.config_id and res.by_bank
    assert not res.invalidated
    assert p.pairing.screen_maybe_blank(0.05 + margin + 0.01) is False


def test_stale_pose_is_not_flown():
    p, cmd = started(PipelineConfig(id_banks=False))
    p.on_display_event(displayed(cmd, 0, 0.0, tb=0.05))
    img, _ = frame(cmd.displayed_spec, 0.3, 0.0, 2.0)
    res = p.process_frame(img, t_capture_s=0.3, now_s=3.0)  # 2.7 s old
    assert res.config_id is not None  # measured ...
    assert np.all(res.v_body_mps == 0)  # ... but not flown on


def test_close_marker_makes_the_controller_switch_to_aruco_and_yaw_is_aligned():
    p, cmd = started(PipelineConfig(id_banks=True))
    p.on_display_event(displayed(cmd, 0, 0.0, tb=0.05))
    shows = []
    t = 0.1
    # Hold the camera 1.0 m above the screen: below the switch distance.
    img, _ = frame(cmd.displayed_spec, 0.0, 0.0, 1.0)
    while t < 3.0 and not shows:
        res = p.process_frame(img, t_capture_s=t, now_s=t + 0.12)
        shows = res.shows
        t += 1 / 30
    assert shows and shows[0].model_spec.kind == "aruco_board"
    board = shows[0]
    p.on_show_sent(board, 1, t)
    p.on_display_event(displayed(board, 1, t, tb=t + 0.03))
    t += 0.1
    img, T_true = frame(board.displayed_spec, 0.0, 0.0, 1.0, yaw_rad=0.3)
    res = p.process_frame(img, t_capture_s=t, now_s=t + 0.12)
    assert res.family == "aruco_board" and res.config_id == board.config_id
    # The board gives yaw: the camera turns to align with the marker.
    true_yaw = np.arctan2(T_true[1, 0], T_true[0, 0])
    est_yaw = np.arctan2(res.T_cam_marker[1, 0], res.T_cam_marker[0, 0])
    assert est_yaw == pytest.approx(true_yaw, abs=np.radians(1.0))
    assert res.yaw_rate_radps != 0.0
    assert np.sign(res.yaw_rate_radps) == -np.sign(0.3)


def test_desired_pose_centres_the_body_not_the_lens():
    T_des = desired_T_cam_marker(T_BODY_CAM, 1.0)
    # The camera is mounted 4 cm forward (image x = body x): the marker appears 4 cm to the
    # left of the image centre when the body is centred, and 6 cm further away.
    assert T_des[:3, 3] == pytest.approx([-0.04, 0.0, 1.06])


def test_detectors_loaded_up_front_decide_exactly_what_lazy_ones_do():
    # ``run`` builds the detectors before its camera starts (their imports take a
    # second); the frames must come out as they would with detectors built on first use.
    lazy, cmd = started(PipelineConfig(id_banks=True))
    eager, _ = started(PipelineConfig(id_banks=True))
    eager.load_detectors()
    assert eager.pairing._whycon is not None and eager.pairing._aruco is not None
    assert lazy.pairing._whycon is None and lazy.pairing._aruco is None
    for p in (lazy, eager):
        p.on_display_event(displayed(cmd, 0, 0.0, tb=0.05))
    img, _ = frame(cmd.displayed_spec, 0.1, 0.0, 1.0)
    t, board, n_poses = 0.1, None, 0
    while t < 3.0:
        a = lazy.process_frame(img, t_capture_s=t, now_s=t + 0.12)
        b = eager.process_frame(img, t_capture_s=t, now_s=t + 0.12)
        assert (a.T_cam_marker is None) == (b.T_cam_marker is None)
        if a.T_cam_marker is not None:
            np.testing.assert_array_equal(a.T_cam_marker, b.T_cam_marker)
            n_poses += 1
        np.testing.assert_array_equal(a.v_body_mps, b.v_body_mps)
        assert [c.config_id for c in a.shows] == [c.config_id for c in b.shows]
        assert [c.displayed_spec for c in a.shows] == [c.displayed_spec for c in b.shows]
        t += 1 / 30
        if a.shows and board is None:  # the close marker: both switch to the board
            board = a.shows[0]
            for p in (lazy, eager):
                p.on_show_sent(board, 1, t)
                p.on_display_event(displayed(board, 1, t, tb=t + 0.03))
            img, _ = frame(board.displayed_spec, 0.1, 0.0, 1.0, yaw_rad=0.3)
            t += 0.1
    assert board is not None and board.model_spec.kind == "aruco_board"
    assert n_poses > 30 and a.family == b.family == "aruco_board"
