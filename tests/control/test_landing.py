import numpy as np
import pytest

from dynmarker.control.landing import LandingConfig, LandingController, LandingState, PoseInput
from dynmarker.control.pbvs import PbvsGains, camera_position_marker_m
from dynmarker.geometry.transforms import inv_T, make_T, rot_z, rotvec_to_R

DT = 0.05


def _camera(p, yaw=0.0):
    return make_T(rot_z(yaw), np.asarray(p, float))  # T_marker_cam, looking down


def _fly(ctrl, T_marker_cam, t, steps, pose_ok=lambda t: True, latency=0.0):
    """Integrate the commanded camera twist; feed fresh poses when pose_ok(t)."""
    log = []
    for _ in range(steps):
        pose = None
        if pose_ok(t):
            pose = PoseInput(inv_T(T_marker_cam), t_capture_s=t - latency)
        out = ctrl.step(t, pose)
        log.append((t, out, T_marker_cam))
        tw = out.twist
        T_marker_cam = T_marker_cam @ make_T(rotvec_to_R(tw.w_cam_radps * DT), tw.v_cam_mps * DT)
        t += DT
    return T_marker_cam, t, log


def _cfg(**kw):
    base = dict(
        hover_height_m=2.0,
        descent_speed_mps=0.3,
        touchdown_height_m=0.15,
        gains=PbvsGains(lambda_v=1.0, lambda_w=1.0, v_max_mps=1.0, w_max_radps=1.0),
    )
    base.update(kw)
    return LandingConfig(**base)


def test_acquire_track_descend_touchdown():
    ctrl = LandingController(_cfg())
    assert ctrl.step(0.0, None).state == LandingState.ACQUIRE
    T, t, log = _fly(ctrl, _camera((0.6, -0.4, -2.6), yaw=0.5), 0.05, 200)  # 10 s tracking
    assert ctrl.state == LandingState.TRACK
    p = camera_position_marker_m(inv_T(T))
    assert p == pytest.approx([0, 0, -2.0], abs=0.01)
    ctrl.request_landing()
    T, t, log = _fly(ctrl, T, t, 400)
    states = [o.state for _, o, _ in log]
    assert LandingState.DESCEND in states and states[-1] == LandingState.TOUCHDOWN
    assert log[-1][1].land is True
    p = camera_position_marker_m(inv_T(T))
    assert np.hypot(p[0], p[1]) < 0.03 and -p[2] <= 0.15 + 0.3 * DT
    # constant descent speed while descending (camera z is the marker normal here)
    vz = [o.twist.v_cam_mps[2] for _, o, _ in log if o.state == LandingState.DESCEND]
    assert max(vz) == pytest.approx(0.3, abs=1e-6)
    # touchdown time matches 1.85 m / 0.3 m/s
    t_desc = [tt for tt, o, _ in log if o.state == LandingState.DESCEND]
    assert t_desc[-1] - t_desc[0] == pytest.approx(1.85 / 0.3, abs=0.2)


def test_off_centre_stops_the_descent():
    ctrl = LandingController(_cfg(auto_land=True))
    ctrl.step(0.0, PoseInput(inv_T(_camera((0.0, 0.0, -2.0))), 0.0))
    assert ctrl.state == LandingState.DESCEND
    out = ctrl.step(0.05, PoseInput(inv_T(_camera((0.6, 0.0, -1.5))), 0.05))
    assert out.state == LandingState.DESCEND and out.reason.startswith("off-centre")
    assert out.twist.v_cam_mps[2] == pytest.approx(0.0, abs=1e-12)
    assert out.twist.v_cam_mps[0] < 0  # re-centring


def test_never_descends_on_stale_or_ambiguous_poses():
    ctrl = LandingController(_cfg(auto_land=True, stale_after_s=0.3))
    T_cam_marker = inv_T(_camera((0.0, 0.0, -1.5)))
    assert ctrl.step(0.0, PoseInput(T_cam_marker, 0.0)).twist.v_cam_mps[2] > 0
    stale = ctrl.step(0.6, PoseInput(T_cam_marker, 0.2))
    assert stale.reason == "holding: stale pose"
    assert np.allclose(stale.twist.v_cam_mps, 0)
    amb = ctrl.step(0.65, PoseInput(T_cam_marker, 0.6, ambiguous=True))
    assert amb.reason == "holding: ambiguous frame" and np.allclose(amb.twist.v_cam_mps, 0)
    assert ctrl.state == LandingState.DESCEND  # short gap: not lost yet


def test_lost_marker_holds_then_climbs_then_reacquires():
    ctrl = LandingController(_cfg(auto_land=True, lost_timeout_s=1.0, hold_s=2.0, climb_max_s=3.0))
    T = _camera((0.0, 0.0, -1.0))
    T, t, _ = _fly(ctrl, T, 0.0, 10)
    assert ctrl.state == LandingState.DESCEND
    T, t, log = _fly(ctrl, T, t, 200, pose_ok=lambda tt: False)
    by_reason = {}
    for tt, o, _ in log:
        by_reason.setdefault(o.reason, []).append(tt)
    t_last_pose = 0.45
    assert min(by_reason["lost: holding"]) == pytest.approx(t_last_pose + 1.0, abs=DT + 1e-9)
    climbs = by_reason["lost: climbing to re-acquire"]
    assert min(climbs) == pytest.approx(min(by_reason["lost: holding"]) + 2.0, abs=DT + 1e-9)
    assert max(climbs) - min(climbs) == pytest.approx(3.0, abs=DT + 1e-9)
    assert "lost: climb limit reached, holding" in by_reason
    # climbed 0.3 m/s for 3 s
    assert (
        -camera_position_marker_m(inv_T(T))[2]
        > -camera_position_marker_m(inv_T(log[0][2]))[2] + 0.8
    )
    out = ctrl.step(t, PoseInput(inv_T(T), t))
    assert out.state == LandingState.DESCEND  # re-acquired, landing still requested


def test_config_is_validated():
    with pytest.raises(ValueError, match="touchdown_height_m"):
        LandingConfig(hover_height_m=0.1, touchdown_height_m=0.2)
    with pytest.raises(ValueError, match="descent_speed_mps"):
        LandingConfig(descent_speed_mps=0.0)


def test_descent_held_while_not_allowed_then_resumes():
    # The display link is down: keep centring but do not come closer; resume after.
    _Pose = PoseInput
    ctl = LandingController(LandingConfig())
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.0]  # camera 1 m above the marker centre, looking down
    ctl.step(0.0, _Pose(T, 0.0))
    ctl.request_landing()
    out = ctl.step(0.1, _Pose(T, 0.1))
    assert ctl.state == LandingState.DESCEND and out.reason == "descending"
    n_cam = T[:3, 2]
    assert float(out.twist.v_cam_mps @ n_cam) > 0.05  # moving towards the marker
    held = ctl.step(0.2, _Pose(T, 0.2), descent_allowed=False)
    assert held.reason == "descent held: display link down"
    assert abs(float(held.twist.v_cam_mps @ n_cam)) < 1e-9
    low = np.eye(4)
    low[:3, 3] = [0.0, 0.0, 0.05]  # even below the touchdown height, no touchdown while held
    ctl.step(0.3, _Pose(low, 0.3), descent_allowed=False)
    assert ctl.state == LandingState.DESCEND
    again = ctl.step(0.4, _Pose(T, 0.4))
    assert again.reason == "descending"


def test_the_descent_centres_at_full_gain_far_below_the_hover_height():
    # Hover height 10 m, now at 2 m, 0.1 m off: PBVS's way back up (8 m along the
    # normal) is dropped in DESCEND, and must not shrink the lateral correction
    # through the speed cap (it did: 1/8 of it).
    ctrl = LandingController(_cfg(hover_height_m=10.0, auto_land=True, descent_speed_mps=0.3))
    out = ctrl.step(0.0, PoseInput(inv_T(_camera((0.0, 0.0, -10.0))), 0.0))
    assert ctrl.state == LandingState.DESCEND
    out = ctrl.step(0.05, PoseInput(inv_T(_camera((0.1, 0.0, -2.0))), 0.05))
    assert out.reason == "descending"
    v = out.twist.v_cam_mps
    assert v[0] == pytest.approx(-0.1, abs=1e-9) and v[1] == pytest.approx(0.0, abs=1e-9)
    assert v[2] == pytest.approx(0.3, abs=1e-9)
    # a lateral error beyond the cap is capped on its own: 1 m/s sideways
    out = ctrl.step(0.1, PoseInput(inv_T(_camera((1.5, 0.0, -2.0))), 0.1))
    assert out.reason.startswith("off-centre")
    assert np.linalg.norm(out.twist.v_cam_mps) == pytest.approx(1.0, abs=1e-9)
