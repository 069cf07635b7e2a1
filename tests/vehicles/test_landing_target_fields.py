"""The pure pose → LANDING_TARGET / velocity setpoint conversions, against hand-worked cases
and against ground truth built forwards from a known vehicle attitude and target position."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.geometry.transforms import inv_T, make_T, rot_x, rot_y, rot_z
from dynmarker.vehicles import landing_target as lt


def T_cam_marker_at(t_cam_m, R_cam_marker=None) -> np.ndarray:
    return make_T(np.eye(3) if R_cam_marker is None else R_cam_marker, np.asarray(t_cam_m, float))


def test_downward_mount_axes_by_hand():
    mount = lt.CameraMount()
    # Image right is body right; image down is body backwards; optical axis is body down.
    np.testing.assert_allclose(mount.R_body_cam @ [1, 0, 0], [0, 1, 0])
    np.testing.assert_allclose(mount.R_body_cam @ [0, 1, 0], [-1, 0, 0])
    np.testing.assert_allclose(mount.R_body_cam @ [0, 0, 1], [0, 0, 1])
    # Image top towards the right side of the vehicle: image up (-y) is body right.
    side = lt.CameraMount.downward(image_top_yaw_deg=90.0)
    np.testing.assert_allclose(side.R_body_cam @ [0, -1, 0], [0, 1, 0], atol=1e-12)


def test_ardupilot_fields_by_hand():
    # Marker 0.5 m to the image right and 0.3 m towards the image bottom, 2 m below.
    f = lt.ardupilot_landing_target(
        T_cam_marker_at([0.5, 0.3, 2.0]), 123_456, lt.CameraMount(), yaw_observable=True
    )
    assert f.frame == lt.MAV_FRAME_BODY_FRD == 12
    assert f.position_valid == 1
    assert f.type == lt.LANDING_TARGET_TYPE_VISION_FIDUCIAL
    assert f.time_usec == 123_456
    assert (f.x_m, f.y_m, f.z_m) == pytest.approx((-0.3, 0.5, 2.0))
    assert f.distance_m == pytest.approx(math.sqrt(0.25 + 0.09 + 4.0))
    assert f.angle_x_rad == pytest.approx(math.atan2(0.5, 2.0))
    assert f.angle_y_rad == pytest.approx(math.atan2(0.3, 2.0))


def test_ardupilot_angles_rebuild_its_line_of_sight():
    rng = np.random.default_rng(7)
    mount = lt.CameraMount.downward(image_top_yaw_deg=30.0)
    for _ in range(50):
        t = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.3, 5)])
        f = lt.ardupilot_landing_target(T_cam_marker_at(t), 0, mount)
        p = np.array([f.x_m, f.y_m, f.z_m])
        np.testing.assert_allclose(p, mount.R_body_cam @ t, atol=1e-12)
        # ArduPilot's own reconstruction from the angles (AC_PrecLand_MAVLink).
        los = np.array([-math.tan(f.angle_y_rad), math.tan(f.angle_x_rad), 1.0])
        np.testing.assert_allclose(los / np.linalg.norm(los), p / np.linalg.norm(p), atol=1e-12)
        # ... and from x, y, z / distance when position_valid = 1.
        np.testing.assert_allclose(np.linalg.norm(p / f.distance_m), 1.0)


def test_quaternion_round_trip_and_orientation():
    rng = np.random.default_rng(3)
    for _ in range(100):
        R = rot_z(rng.uniform(-3, 3)) @ rot_y(rng.uniform(-1.5, 1.5)) @ rot_x(rng.uniform(-3, 3))
        q = lt.quaternion_wxyz_from_R(R)
        assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(lt.R_from_quaternion_wxyz(q), R, atol=1e-9)
    # Screen flat on the ground, its x axis (screen right) along the vehicle's nose.
    mount = lt.CameraMount()
    R_cam_marker = mount.R_body_cam.T @ np.eye(3)  # marker axes = body axes
    f = lt.ardupilot_landing_target(T_cam_marker_at([0, 0, 2], R_cam_marker), 0, mount)
    np.testing.assert_allclose(f.q_wxyz, [1, 0, 0, 0], atol=1e-12)
    # WhyCon: no orientation is claimed.
    g = lt.ardupilot_landing_target(T_cam_marker_at([0, 0, 2]), 0, mount, yaw_observable=False)
    assert g.q_wxyz == lt.Q_UNKNOWN


@pytest.mark.parametrize(
    "roll_deg,pitch_deg,yaw_deg",
    [(0, 0, 0), (0, 0, 90), (5, -8, 200), (-12, 10, -45), (3, 15, 123)],
)
def test_px4_local_ned_matches_forward_ground_truth(roll_deg, pitch_deg, yaw_deg):
    # Ground truth: vehicle at a local position with an attitude, screen on the
    # ground at a known NED point. Build the camera's view forwards, convert back.
    att = lt.VehicleAttitude(
        math.radians(roll_deg),
        math.radians(pitch_deg),
        math.radians(yaw_deg),
        np.array([10.0, -5.0, -3.0]),
    )
    mount = lt.CameraMount.downward(t_body_cam_m=(0.10, 0.0, 0.05))
    p_target_ned = np.array([10.4, -5.3, 0.0])
    R_ned_marker = rot_z(0.3)  # screen lying flat, yawed
    T_ned_body = make_T(att.R_ned_body, att.position_ned_m)
    T_body_cam = make_T(mount.R_body_cam, mount.t_body_cam_m)
    T_ned_marker = make_T(R_ned_marker, p_target_ned)
    T_cam_marker = inv_T(T_ned_body @ T_body_cam) @ T_ned_marker

    f = lt.px4_landing_target(T_cam_marker, 42, mount, att)
    assert f.frame == lt.MAV_FRAME_LOCAL_NED == 1
    assert f.position_valid == 1
    np.testing.assert_allclose([f.x_m, f.y_m, f.z_m], p_target_ned, atol=1e-9)
    np.testing.assert_allclose(lt.R_from_quaternion_wxyz(f.q_wxyz), R_ned_marker, atol=1e-9)
    assert f.distance_m == pytest.approx(np.linalg.norm(T_cam_marker[:3, 3]))


def test_px4_yaw_by_hand():
    # Facing east, level, 3 m up; the marker 1 m ahead of the nose (towards the image top).
    att = lt.VehicleAttitude(0.0, 0.0, math.pi / 2, np.array([10.0, -5.0, -3.0]))
    f = lt.px4_landing_target(T_cam_marker_at([0.0, -1.0, 3.0]), 0, lt.CameraMount(), att)
    np.testing.assert_allclose([f.x_m, f.y_m, f.z_m], [10.0, -4.0, 0.0], atol=1e-12)


def test_velocity_setpoints_by_hand():
    mount = lt.CameraMount()
    ap = lt.velocity_setpoint(np.array([1.0, 0.0, 0.5]), mount, "ardupilot")
    assert ap.coordinate_frame == lt.MAV_FRAME_BODY_OFFSET_NED == 9
    assert ap.type_mask == lt.TYPE_MASK_VELOCITY == 3527
    # image right = body right; towards the ground = down
    assert (ap.vx_mps, ap.vy_mps, ap.vz_mps) == pytest.approx((0.0, 1.0, 0.5))
    px4 = lt.velocity_setpoint(
        np.array([0.0, 0.4, 0.0]), mount, "px4", omega_cam_radps=np.array([0.0, 0.0, 0.3])
    )
    assert px4.coordinate_frame == lt.MAV_FRAME_BODY_NED == 8
    assert px4.type_mask == lt.TYPE_MASK_VELOCITY_YAW_RATE == 1479
    # image down = body backwards; rotation about the optical axis = yaw (down axis)
    assert (px4.vx_mps, px4.vy_mps, px4.vz_mps) == pytest.approx((-0.4, 0.0, 0.0))
    assert px4.yaw_rate_radps == pytest.approx(0.3)
    hover = lt.hover_setpoint("px4")
    assert hover.is_hover and hover.yaw_rate_radps == 0.0
    assert not px4.is_hover


def test_velocity_levelled_by_roll_pitch_and_clamped():
    mount = lt.CameraMount()
    pitch = math.radians(20)
    # Straight down along the tilted optical axis: levelled, it has a forward part.
    sp = lt.velocity_setpoint(np.array([0, 0, 1.0]), mount, "ardupilot", pitch_rad=pitch)
    assert (sp.vx_mps, sp.vz_mps) == pytest.approx((math.sin(pitch), math.cos(pitch)))
    fast = lt.velocity_setpoint(np.array([3.0, 4.0, 0.0]), mount, "px4", max_speed_mps=1.0)
    assert math.hypot(fast.vx_mps, fast.vy_mps) == pytest.approx(1.0)


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match=r"T_cam_marker: expected shape \(4, 4\)"):
        lt.ardupilot_landing_target(np.eye(3), 0, lt.CameraMount())
    with pytest.raises(ValueError, match="not below the camera"):
        lt.ardupilot_landing_target(T_cam_marker_at([0, 0, -1.0]), 0, lt.CameraMount())
    with pytest.raises(ValueError, match="unknown autopilot 'inav'"):
        lt.velocity_setpoint(np.zeros(3), lt.CameraMount(), "inav")
    with pytest.raises(ValueError, match="not finite"):
        lt.velocity_setpoint(np.array([np.nan, 0, 0]), lt.CameraMount(), "px4")
    with pytest.raises(ValueError, match="not a rotation"):
        lt.CameraMount(R_body_cam=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="roll_rad is not finite"):
        lt.VehicleAttitude(float("nan"), 0.0, 0.0)


def test_pure_module_does_not_import_pymavlink():
    import subprocess
    import sys

    code = (
        "import sys, dynmarker.vehicles.landing_target\n"
        "bad = [m for m in sys.modules if m.startswith(('pymavlink', 'cv2', 'asyncio'))]\n"
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
