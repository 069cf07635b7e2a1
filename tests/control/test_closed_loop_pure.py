"""The control pieces composed in one pure closed loop (kinematic camera, delayed
video, delayed display): marker controller -> display -> timeline -> predictor ->
landing/PBVS. A pose solved against a model that is not on screen comes out scaled
by model size / displayed size (the virtual-height effect); the loop counts them."""

import numpy as np

from dynmarker.control.id_banks import IdBanks
from dynmarker.control.landing import LandingConfig, LandingController, LandingState, PoseInput
from dynmarker.control.marker_controller import MarkerController, MarkerControllerConfig
from dynmarker.control.pbvs import PbvsGains, camera_position_marker_m
from dynmarker.control.predictor import RelativePosePredictor
from dynmarker.control.timeline import MarkerTimeline
from dynmarker.geometry.camera import preset
from dynmarker.geometry.transforms import inv_T, make_T, rot_z, rotvec_to_R
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard

CAM = preset("640x480")
TABLET = ScreenGeometry(width_px=2048, height_px=1536, px_per_mm=2048 / 197.0)
DT = 1 / 30
VIDEO_S = 0.100
D_MS, D_ACK = 0.025, 0.008


def _size(spec):
    return spec.marker_length_mm if isinstance(spec, ArucoBoard) else spec.outer_diameter_mm


def _run(use_timeline: bool):
    banks = IdBanks()
    ctrl = MarkerController(
        CAM, TABLET, MarkerControllerConfig(switch_distance_m=1.2, min_change_interval_s=0.3), banks
    )
    tl = MarkerTimeline("timeline", frame_period_s=DT, margin_s=0.004, id_banks=True)
    pred = RelativePosePredictor()
    land = LandingController(
        LandingConfig(
            hover_height_m=2.0,
            descent_speed_mps=0.4,
            auto_land=True,
            gains=PbvsGains(lambda_v=1.2, lambda_w=1.0, v_max_mps=1.0),
        )
    )
    T_marker_cam = make_T(rot_z(0.4), np.array([0.3, -0.2, -3.0]))
    shown = []  # (tb, spec)
    pending = []  # (t_ready, t_capture, displayed spec, true T_cam_marker)
    acks = []  # (tc, config_id, tb)
    latest_model = None
    wrong = changes = 0
    t = 0.0
    out = None
    while t < 40.0 and land.state != LandingState.TOUCHDOWN:
        for ack in [a for a in acks if a[0] <= t]:
            tl.displayed(ack[1], tb_s=ack[2], tc_s=ack[0])
            acks.remove(ack)
        # the camera captures what is on screen now; the frame arrives VIDEO_S later
        on_screen = [s for tb, s in shown if tb <= t]
        if on_screen:
            pending.append((t + VIDEO_S, t, on_screen[-1], inv_T(T_marker_cam)))
        pose = None
        for fr in [f for f in pending if f[0] <= t + 1e-9]:
            pending.remove(fr)
            _, t_cap, displayed, T_true = fr
            if use_timeline:
                res = tl.lookup(t_cap, t, detected_bank=banks.key_of_spec(displayed))
                model = None if res.ambiguous else res.model_spec
            else:
                model = latest_model
            if model is None:
                pose = PoseInput(T_true, t_cap, ambiguous=True)
                continue
            scale = _size(model) / _size(displayed)  # pose against model `model`
            if type(model) is not type(displayed) or abs(scale - 1) > 1e-9:
                wrong += 1
            T_meas = T_true.copy()
            T_meas[:3, 3] *= scale
            pred.update(T_meas, t_cap, yaw_observable=isinstance(model, ArucoBoard))
            p = pred.predict(t)
            pose = PoseInput(p.T_cam_marker, t_cap, yaw_observable=isinstance(model, ArucoBoard))
        out = land.step(t, pose)
        dist = (
            None
            if pose is None or pose.ambiguous
            else float(np.linalg.norm(pose.T_cam_marker[:3, 3]))
        )
        cmd = ctrl.update(dist, t)
        if cmd is not None:
            changes += 1
            tl.commanded(cmd.config_id, cmd.model_spec, t, bank=cmd.bank)
            latest_model = cmd.model_spec
            shown.append((t + D_MS, cmd.displayed_spec))
            acks.append((t + D_MS + D_ACK, cmd.config_id, t + D_MS))
        # fly the command for one tick; tell the predictor (marker frame)
        tw = out.twist
        R_marker_cam = T_marker_cam[:3, :3]
        pred.commanded(t, R_marker_cam @ tw.v_cam_mps, float((R_marker_cam @ tw.w_cam_radps)[2]))
        T_marker_cam = T_marker_cam @ make_T(rotvec_to_R(tw.w_cam_radps * DT), tw.v_cam_mps * DT)
        t += DT
    return land, T_marker_cam, wrong, changes, t


def test_closed_loop_lands_on_the_marker_with_no_wrong_model_pose():
    land, T_marker_cam, wrong, changes, t = _run(use_timeline=True)
    assert land.state == LandingState.TOUCHDOWN
    p = camera_position_marker_m(inv_T(T_marker_cam))
    assert np.hypot(p[0], p[1]) < 0.05
    assert changes >= 3  # WhyCon, ArUco, resizes on the way down
    assert wrong == 0


def test_without_the_timeline_the_same_loop_uses_wrong_models():
    _, _, wrong, changes, _ = _run(use_timeline=False)
    assert changes >= 3
    assert wrong > 0
