import math

import numpy as np
import pytest

from dynmarker.control.pbvs import (
    T_BODY_CAM_DOWN_FRD,
    CameraTwist,
    PbvsGains,
    body_to_camera_twist,
    body_velocity,
    camera_position_marker_m,
    camera_twist_to_body,
    desired_T_cstar_marker,
    pbvs_twist,
)
from dynmarker.control.predictor import yaw_of_T_cam_marker
from dynmarker.geometry.transforms import inv_T, make_T, rot_x, rot_y, rot_z, rotvec_to_R


def _camera(p_marker_cam, yaw=0.0, tilt_x=0.0, tilt_y=0.0):
    """T_marker_cam of a camera at p (marker frame) looking down (camera z = marker z)."""
    return make_T(rot_z(yaw) @ rot_x(tilt_x) @ rot_y(tilt_y), np.asarray(p_marker_cam, float))


def _integrate(T_marker_cam, twist, dt):
    return T_marker_cam @ make_T(rotvec_to_R(twist.w_cam_radps * dt), twist.v_cam_mps * dt)


def _servo(T_marker_cam, T_cstar_marker, gains, steps, dt=0.02, yaw_observable=True):
    speeds = []
    for _ in range(steps):
        tw = pbvs_twist(inv_T(T_marker_cam), T_cstar_marker, gains, yaw_observable=yaw_observable)
        speeds.append((np.linalg.norm(tw.v_cam_mps), np.linalg.norm(tw.w_cam_radps)))
        T_marker_cam = _integrate(T_marker_cam, tw, dt)
    return T_marker_cam, speeds


def test_desired_pose_is_above_the_marker_looking_down():
    T = desired_T_cstar_marker(2.5, yaw_rad=0.3)
    p = camera_position_marker_m(T)
    assert p == pytest.approx([0.0, 0.0, -2.5])
    assert yaw_of_T_cam_marker(T) == pytest.approx(0.3)
    tw = pbvs_twist(T, T)
    assert np.allclose(tw.v_cam_mps, 0) and np.allclose(tw.w_cam_radps, 0)


@pytest.mark.parametrize(
    "start",
    [
        ((0.4, -0.3, -2.0), 0.8, 0.1, -0.05),
        ((-0.6, 0.5, -3.2), -2.5, -0.1, 0.08),
        ((0.05, 0.02, -1.1), 3.0, 0.0, 0.0),
    ],
)
def test_pbvs_converges_from_perturbed_poses(start):
    p, yaw, tx, ty = start
    goal = desired_T_cstar_marker(1.5, yaw_rad=0.2)
    gains = PbvsGains(lambda_v=1.0, lambda_w=1.0, v_max_mps=2.0, w_max_radps=2.0)
    T_end, _ = _servo(_camera(p, yaw, tx, ty), goal, gains, steps=750)  # 15 s
    assert camera_position_marker_m(inv_T(T_end)) == pytest.approx([0, 0, -1.5], abs=1e-3)
    assert np.allclose(inv_T(T_end)[:3, :3], goal[:3, :3], atol=1e-3)


def test_pbvs_saturates_speed_and_rate():
    gains = PbvsGains(lambda_v=1.0, lambda_w=1.0, v_max_mps=0.5, w_max_radps=0.3)
    start = _camera((4.0, -3.0, -6.0), yaw=2.0)
    _, speeds = _servo(start, desired_T_cstar_marker(1.5), gains, steps=100)
    v, w = np.array(speeds).T
    assert v.max() <= 0.5 + 1e-9 and w.max() <= 0.3 + 1e-9
    assert v[0] == pytest.approx(0.5) and w[0] == pytest.approx(0.3)


def test_without_yaw_the_position_converges_and_yaw_is_left_alone():
    gains = PbvsGains(lambda_v=1.0, lambda_w=1.0, v_max_mps=2.0, w_max_radps=2.0)
    start = _camera((0.5, 0.5, -2.5), yaw=0.7)
    T_end, _ = _servo(start, desired_T_cstar_marker(1.5), gains, steps=750, yaw_observable=False)
    T_cam_marker = inv_T(T_end)
    assert camera_position_marker_m(T_cam_marker) == pytest.approx([0, 0, -1.5], abs=1e-3)
    assert yaw_of_T_cam_marker(T_cam_marker) == pytest.approx(0.7, abs=1e-9)


def test_velocity_sign_moves_the_camera_towards_the_goal():
    # camera 1 m too high and 0.5 m to the marker's +x: must go down (+z cam) and -x
    tw = pbvs_twist(inv_T(_camera((0.5, 0.0, -2.5))), desired_T_cstar_marker(1.5))
    assert tw.v_cam_mps[2] > 0 and tw.v_cam_mps[0] < 0


def test_body_conversion_frd_camera_looking_down():
    # image right is body right, image down is body backward, optical axis is body down
    v_b, w_b = camera_twist_to_body(CameraTwist(np.array([1.0, 2.0, 3.0]), np.zeros(3)))
    assert v_b == pytest.approx([-2.0, 1.0, 3.0])
    out = body_velocity(CameraTwist(np.zeros(3), np.array([0.0, 0.0, 0.4])))
    assert out.yaw_rate_radps == pytest.approx(0.4)


def test_lever_arm_and_round_trip():
    T_body_cam = make_T(T_BODY_CAM_DOWN_FRD[:3, :3], np.array([0.10, 0.0, 0.05]))
    # body turning in place at 1 rad/s about z: the camera 10 cm forward moves right at 0.1 m/s
    tw = body_to_camera_twist(np.zeros(3), np.array([0.0, 0.0, 1.0]), T_body_cam)
    v_cam_in_body = T_body_cam[:3, :3] @ tw.v_cam_mps
    assert v_cam_in_body == pytest.approx([0.0, 0.1, 0.0])
    v_b, w_b = camera_twist_to_body(tw, T_body_cam)
    assert v_b == pytest.approx([0, 0, 0], abs=1e-12) and w_b == pytest.approx([0, 0, 1])


def test_bad_inputs():
    with pytest.raises(ValueError, match="lambda_v"):
        PbvsGains(lambda_v=0.0)
    with pytest.raises(ValueError, match="T_cam_marker"):
        pbvs_twist(np.eye(3), desired_T_cstar_marker(1.0))
    with pytest.raises(ValueError, match="hover_height_m"):
        desired_T_cstar_marker(-1.0)
    assert math.isfinite(pbvs_twist(np.eye(4) + 0, desired_T_cstar_marker(1.0)).v_cam_mps.sum())
