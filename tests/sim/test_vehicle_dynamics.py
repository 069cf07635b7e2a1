"""The simulated vehicle: inner loop, limits, wind, ground contact, camera mount, frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.geometry.transforms import inv_T
from dynmarker.markers.screen_presets import SCREEN_PRESETS, screen_preset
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


def test_first_order_tracking_reaches_63_percent_after_tau():
    v = Vehicle(np.array([0.0, 0.0, 2.0]), 0.0, VehicleParams(tau_s=0.3, **NO_TIMEOUT))
    v.command(VelocityCommand((0.5, 0.0, 0.0)))
    fly(v, 0.3)
    assert v.state.v_world_mps[0] == pytest.approx(0.5 * (1 - math.exp(-1)), rel=1e-3)
    fly(v, 3.0)
    assert v.state.v_world_mps[0] == pytest.approx(0.5, rel=1e-3)


def test_body_command_is_rotated_by_yaw():
    # Yaw 90°: body forward is world +y.
    v = Vehicle(np.array([0.0, 0.0, 2.0]), math.pi / 2, VehicleParams(**NO_TIMEOUT))
    v.command(VelocityCommand((0.4, 0.0, 0.0)))
    fly(v, 3.0)
    assert v.state.v_world_mps[:2] == pytest.approx([0.0, 0.4], abs=1e-4)


def test_limits_saturate_speed_and_yaw_rate():
    p = VehicleParams(
        max_speed_xy_mps=1.0, max_speed_z_mps=0.5, max_yaw_rate_radps=1.0, **NO_TIMEOUT
    )
    v = Vehicle(np.array([0.0, 0.0, 5.0]), 0.0, p)
    v.command(VelocityCommand((3.0, 4.0, -2.0), 0.0))
    fly(v, 4.0)
    vx, vy, vz = v.state.v_world_mps
    assert math.hypot(vx, vy) == pytest.approx(1.0, rel=1e-3)
    assert vy / vx == pytest.approx(4.0 / 3.0, rel=1e-3)  # direction kept
    assert vz == pytest.approx(-0.5, rel=1e-3)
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
    fly(steady, 5.0)
    # The velocity loop cancels a steady wind: it started caught up.
    assert abs(steady.state.p_world_m[0]) < 1e-6
    gusty = Vehicle(np.array([0.0, 0.0, 2.0]), 0.0, wind=WindParams(gust_std_mps=0.3), seed=1)
    fly(gusty, 10.0)
    assert np.linalg.norm(gusty.state.p_world_m[:2]) > 0.01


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


def test_landing_mode_goes_straight_down_and_ignores_commands():
    v = Vehicle(np.array([0.1, -0.2, 0.3]), 0.0)
    v.land()
    v.command(VelocityCommand((1.0, 0.0, 0.5)))
    fly(v, 3.0)
    assert v.touchdown_t_s is not None
    assert v.state.p_world_m[:2] == pytest.approx([0.1, -0.2], abs=1e-9)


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
