"""The simulated vehicle: velocity loop, tilt, limits, wind, ground contact, land-mode
drift, camera mount (fixed and gimbal), frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.geometry.transforms import inv_T
from dynmarker.markers.screen_presets import SCREEN_PRESETS, screen_preset
from dynmarker.sim.multirotor import AirframeParams, RigidBody, tilt_setpoint
from dynmarker.sim.vehicle import (
    Vehicle,
    VehicleParams,
    VelocityCommand,
    WindParams,
    screen_pose,
)

#: These tests command once and fly on: no setpoint timeout.
NO_TIMEOUT = {"command_timeout_s": 1e9}


def fly(v: Vehicle, seconds: float, dt: float = 0.005) -> None:
    for _ in range(int(round(seconds / dt))):
        v.step(dt)


def test_velocity_step_is_tracked_through_the_tilt():
    v = Vehicle(np.array([0.0, 0.0, 2.0]), 0.0, VehicleParams(tau_s=0.3, **NO_TIMEOUT))
    v.command(VelocityCommand((0.5, 0.0, 0.0)))
    fly(v, 0.1)
    # It must tilt before it can accelerate: nose down (FLU pitch > 0), still slow.
    assert v.state.pitch_rad > math.radians(3)
    assert v.state.v_world_mps[0] < 0.1
    fly(v, 0.5)
    assert 0.3 < v.state.v_world_mps[0] < 0.6
    fly(v, 4.0)
    assert v.state.v_world_mps[0] == pytest.approx(0.5, abs=0.01)
    # Flying at 0.5 m/s it holds the tilt that balances the drag: a = 0.35*0.5 + 0.02*0.25.
    drag = 0.35 * 0.5 + 0.02 * 0.25
    assert v.state.pitch_rad == pytest.approx(math.atan(drag / 9.81), abs=math.radians(0.3))
    assert abs(v.state.p_world_m[2] - 2.0) < 0.01  # altitude held while tilting
    assert v.max_tilt_deg > 5.0


def test_tilt_follows_commanded_acceleration():
    # What a PX4/ArduPilot velocity controller does: 1 m/s^2 gives atan(1/g) = 5.8 deg.
    roll, pitch, thrust = tilt_setpoint(1.0, 0.0, 0.0, 0.0)
    assert math.degrees(pitch) == pytest.approx(5.8204, abs=1e-3)
    assert roll == pytest.approx(0.0, abs=1e-12)
    assert thrust == pytest.approx(math.hypot(1.0, 9.81), rel=1e-12)
    # At yaw 90 deg body forward is world +y: +x acceleration is to the body's right,
    # i.e. a right-side-down roll (FLU roll > 0, thrust towards body -y).
    roll, pitch, _ = tilt_setpoint(1.0, 0.0, 0.0, math.pi / 2)
    assert math.degrees(roll) == pytest.approx(5.8204, abs=1e-3)
    assert pitch == pytest.approx(0.0, abs=1e-12)
    # The body reaches the setpoint through its attitude loop and accelerates at 1 m/s^2.
    body = RigidBody(
        (0.0, 0.0, 5.0),
        math.pi / 2,
        AirframeParams(drag_linear_per_s=0.0, drag_quadratic_per_m=0.0),
    )
    r_sp, p_sp, t_sp = tilt_setpoint(0.0, 1.0, 0.0, body.yaw)
    for _ in range(200):  # 1 s
        body.step(0.005, r_sp, p_sp, 0.0, t_sp, (0.0, 0.0, 0.0))
    assert math.degrees(body.pitch) == pytest.approx(5.8204, abs=0.01)
    assert body.roll == pytest.approx(0.0, abs=1e-9)
    vy0 = body.vy
    for _ in range(200):
        body.step(0.005, r_sp, p_sp, 0.0, t_sp, (0.0, 0.0, 0.0))
    assert (body.vy - vy0) / 1.0 == pytest.approx(1.0, abs=0.01)
    assert abs(body.vx) < 1e-6 and abs(body.vz) < 0.01


def test_body_command_is_rotated_by_yaw():
    # Yaw 90°: body forward is world +y.
    v = Vehicle(np.array([0.0, 0.0, 2.0]), math.pi / 2, VehicleParams(**NO_TIMEOUT))
    v.command(VelocityCommand((0.4, 0.0, 0.0)))
    fly(v, 5.0)
    assert v.state.v_world_mps[:2] == pytest.approx([0.0, 0.4], abs=0.01)
    # Forward flight is a pitch, not a roll.
    assert v.state.pitch_rad > 0.005 and abs(v.state.roll_rad) < 1e-6


def test_limits_saturate_speed_and_yaw_rate():
    p = VehicleParams(
        max_speed_xy_mps=1.0, max_speed_z_mps=0.5, max_yaw_rate_radps=1.0, **NO_TIMEOUT
    )
    v = Vehicle(np.array([0.0, 0.0, 5.0]), 0.0, p)
    v.command(VelocityCommand((3.0, 4.0, -2.0), 0.0))
    fly(v, 0.6)
    # The acceleration limit (3 m/s^2) bounds the tilt: atan(3 / 9.81) = 17 deg (+ overshoot).
    assert v.max_tilt_deg < 19.0
    fly(v, 6.0)
    vx, vy, vz = v.state.v_world_mps
    assert math.hypot(vx, vy) == pytest.approx(1.0, abs=0.01)
    assert vy / vx == pytest.approx(4.0 / 3.0, rel=0.01)  # direction kept
    assert vz == pytest.approx(-0.5, abs=0.01)
    spin = Vehicle(np.array([0.0, 0.0, 5.0]), 0.0, p)
    spin.command(VelocityCommand((0.0, 0.0, 0.0), -5.0))
    fly(spin, 2.0)
    assert spin.state.yaw_rate_radps == pytest.approx(-1.0, rel=1e-3)


def test_ground_contact_and_touchdown_time():
    v = Vehicle(np.array([0.2, 0.0, 0.5]), 0.0, VehicleParams(**NO_TIMEOUT))
    v.command(VelocityCommand((0.0, 0.0, -0.5)))
    fly(v, 3.0)
    assert v.state.p_world_m[2] == 0.0
    assert v.state.on_ground
    # 0.5 m at up to 0.5 m/s with a 0.3 s lag: touchdown between 1.0 and 1.6 s.
    assert 1.0 < v.touchdown_t_s < 1.6
    x_before = v.state.p_world_m[0]
    fly(v, 1.0)
    assert v.state.p_world_m[0] == x_before  # standing on the ground, not sliding


def test_steady_wind_is_rejected_and_gusts_move_the_vehicle():
    steady = Vehicle(
        np.array([0.0, 0.0, 2.0]), 0.0, wind=WindParams(mean_mps=(0.5, 0.0, 0.0)), seed=1
    )
    fly(steady, 1.0)
    blown = steady.state.p_world_m[0]
    assert blown > 0.005  # the first push of a wind it had not met yet
    fly(steady, 20.0)
    # The integrator takes it out: stopped, leaning into the wind (nose towards -x).
    assert abs(steady.state.v_world_mps[0]) < 0.005
    drag = 0.35 * 0.5 + 0.02 * 0.25
    assert steady.state.pitch_rad == pytest.approx(-math.atan(drag / 9.81), abs=math.radians(0.2))
    assert abs(steady.state.p_world_m[0]) < 0.25
    gusty = Vehicle(np.array([0.0, 0.0, 2.0]), 0.0, wind=WindParams(gust_std_mps=0.3), seed=1)
    fly(gusty, 10.0)
    assert np.linalg.norm(gusty.state.p_world_m[:2]) > 0.005
    assert gusty.max_tilt_deg > 0.1


def test_wind_is_deterministic_for_a_seed():
    a = Vehicle(np.array([0.0, 0.0, 2.0]), 0.0, wind=WindParams(gust_std_mps=0.2), seed=5)
    b = Vehicle(np.array([0.0, 0.0, 2.0]), 0.0, wind=WindParams(gust_std_mps=0.2), seed=5)
    c = Vehicle(np.array([0.0, 0.0, 2.0]), 0.0, wind=WindParams(gust_std_mps=0.2), seed=6)
    for v in (a, b, c):
        fly(v, 3.0)
    assert np.array_equal(a.state.p_world_m, b.state.p_world_m)
    assert not np.array_equal(a.state.p_world_m, c.state.p_world_m)


def test_without_new_commands_the_autopilot_holds():
    v = Vehicle(np.array([0.0, 0.0, 2.0]), 0.0, VehicleParams(command_timeout_s=0.5))
    v.command(VelocityCommand((0.0, 0.0, -0.4)))
    fly(v, 0.4)
    assert v.state.v_world_mps[2] < -0.2  # still descending within the timeout
    fly(v, 3.0)
    assert abs(v.state.v_world_mps[2]) < 1e-3  # then it holds
    assert v.n_command_timeouts == 1
    assert v.state.p_world_m[2] > 1.5


def test_landing_mode_goes_down_and_ignores_commands():
    # Without an estimate error the landing mode holds exactly where it began.
    v = Vehicle(np.array([0.1, -0.2, 0.3]), 0.0, VehicleParams(land_hold_noise_m=0.0))
    v.land()
    v.command(VelocityCommand((1.0, 0.0, 0.5)))
    fly(v, 3.0)
    assert v.touchdown_t_s is not None
    assert v.state.p_world_m[:2] == pytest.approx([0.1, -0.2], abs=1e-9)


def test_landing_mode_drifts_with_its_position_estimate():
    drift = []
    for seed in range(12):
        v = Vehicle(
            np.array([0.0, 0.0, 0.6]), 0.0, VehicleParams(land_hold_noise_m=0.05), seed=seed
        )
        v.land()
        fly(v, 4.0)
        assert v.touchdown_t_s is not None
        drift.append(float(np.linalg.norm(v.state.p_world_m[:2])))
    # 0.6 m at 0.3 m/s: about 2 s of an estimate error with std 5 cm, correlation 2 s.
    assert 0.005 < float(np.mean(drift)) < 0.08
    again = Vehicle(np.array([0.0, 0.0, 0.6]), 0.0, VehicleParams(land_hold_noise_m=0.05), seed=11)
    again.land()
    fly(again, 4.0)
    assert float(np.linalg.norm(again.state.p_world_m[:2])) == drift[-1]  # deterministic


def test_camera_tilts_with_the_body_unless_on_a_gimbal():
    for gimbal in (False, True):
        v = Vehicle(np.array([0.0, 0.0, 2.0]), 0.4, VehicleParams(gimbal=gimbal, **NO_TIMEOUT))
        v.command(VelocityCommand((0.0, 0.8, 0.0)))
        fly(v, 0.15)
        assert v.max_tilt_deg > 5.0
        R_world_cam = v.T_world_cam[:3, :3]
        optical_axis_world = R_world_cam[:, 2]
        tilt_cam = math.degrees(math.acos(-optical_axis_world[2]))
        if gimbal:
            assert tilt_cam == pytest.approx(0.0, abs=1e-9)
        else:
            body_tilt = math.degrees(math.acos(v.R_world_body[2, 2]))
            assert tilt_cam == pytest.approx(body_tilt, abs=1e-9)
            assert R_world_cam == pytest.approx(v.R_world_body @ v.params.R_body_cam)
        # The camera's position is on the body either way.
        p_cam = v.T_world_body @ np.r_[v.params.t_body_cam_m, 1.0]
        assert v.T_world_cam[:3, 3] == pytest.approx(p_cam[:3])


def test_camera_looks_down_and_sees_the_screen_aligned_at_yaw_zero():
    v = Vehicle(np.array([0.0, 0.0, 1.5]), 0.0)
    T_cam_marker = inv_T(v.T_world_cam) @ screen_pose()
    # Marker frame axes = camera axes at yaw 0 (image x along screen x).
    assert T_cam_marker[:3, :3] == pytest.approx(np.eye(3), abs=1e-12)
    # The screen centre lies in front of the camera, 1.5 m minus the mount height.
    t_body_cam = v.params.t_body_cam_m
    assert T_cam_marker[2, 3] == pytest.approx(1.5 + t_body_cam[2], abs=1e-12)


def test_screen_pose_marker_frame_relation():
    T = screen_pose(0.3, -0.1, 0.0)
    # marker x = world x, marker y = world -y, marker z = world -z (into the ground)
    assert T[:3, :3] == pytest.approx(np.diag([1.0, -1.0, -1.0]))
    assert T[:3, 3] == pytest.approx([0.3, -0.1, 0.0])


def test_bad_input_is_refused_with_a_clear_error():
    with pytest.raises(ValueError, match="start height"):
        Vehicle(np.array([0.0, 0.0, -1.0]), 0.0)
    v = Vehicle(np.array([0.0, 0.0, 1.0]), 0.0)
    with pytest.raises(ValueError, match="finite"):
        v.command(VelocityCommand((math.nan, 0.0, 0.0)))
    with pytest.raises(ValueError, match="tau_s"):
        VehicleParams(tau_s=0.0)


def test_screen_presets_have_their_physical_sizes():
    laptop = screen_preset("laptop").geometry()
    assert laptop.width_mm == pytest.approx(294.4, abs=0.5)  # 13.3" 16:9
    assert laptop.height_mm == pytest.approx(165.6, abs=0.5)
    tablet = screen_preset("tablet").geometry()
    assert math.hypot(*tablet.size_mm) / 25.4 == pytest.approx(9.7, abs=1e-6)
    assert tablet.width_mm == pytest.approx(197.1, abs=0.5)
    phone = screen_preset("phone").geometry()
    assert math.hypot(*phone.size_mm) / 25.4 == pytest.approx(6.0, abs=1e-6)
    assert set(SCREEN_PRESETS) >= {"laptop", "tablet", "phone"}
    with pytest.raises(ValueError, match="known"):
        screen_preset("tv")
