"""The MAVLink link over real UDP on 127.0.0.1: a pymavlink receiver (playing the
autopilot) decodes what the station sends and checks it against the pose that produced it."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from dynmarker.geometry.transforms import inv_T, make_T
from dynmarker.vehicles import landing_target as lt
from dynmarker.vehicles.base import TargetObservation, VelocityCommand
from dynmarker.vehicles.mavlink import MavlinkVehicle, mavutil

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176


class Autopilot:
    """A pymavlink endpoint on an ephemeral UDP port that records every message it gets."""

    def __init__(self, dialect: str) -> None:
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", dialect=dialect, source_system=1, source_component=1
        )
        self.port = self.conn.port.getsockname()[1]
        self.received: list[tuple[float, object]] = []

    def pump(self, duration_s: float, until=None) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is not None and msg.get_type() != "BAD_DATA":
                self.received.append((time.monotonic(), msg))
                if until is not None and until(msg):
                    return

    def of(self, kind: str) -> list:
        return [m for _, m in self.received if m.get_type() == kind]

    def times(self, kind: str) -> list[float]:
        return [t for t, m in self.received if m.get_type() == kind]

    def close(self) -> None:
        self.conn.close()

    def assert_never_armed_or_mode_changed(self) -> None:
        for m in self.of("COMMAND_LONG") + self.of("COMMAND_INT"):
            assert m.command not in (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE)
        assert not self.of("SET_MODE")


@pytest.fixture
def ardupilot():
    ap = Autopilot("ardupilotmega")
    yield ap
    ap.close()


@pytest.fixture
def px4():
    ap = Autopilot("common")
    yield ap
    ap.close()


def link(ap: Autopilot, **kw) -> MavlinkVehicle:
    v = MavlinkVehicle(f"udpout:127.0.0.1:{ap.port}", **kw)
    v.start(time.monotonic())
    return v


def test_ardupilot_landing_target_decoded_matches_pose(ardupilot):
    mount = lt.CameraMount.downward(image_top_yaw_deg=15.0)
    v = link(ardupilot, autopilot="ardupilot", control="landing-target", mount=mount)
    try:
        ardupilot.pump(1.5, until=lambda m: m.get_type() == "HEARTBEAT")
        hb = ardupilot.of("HEARTBEAT")[0]
        assert hb.type == mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.get_srcComponent() == 191
        assert hb.system_status == mavutil.mavlink.MAV_STATE_ACTIVE

        poses = [np.array([0.3, -0.2, 2.5]), np.array([-0.1, 0.05, 1.2])]
        for i, t in enumerate(poses):
            v.on_frame(
                TargetObservation(100.0 + i * 0.033, make_T(np.eye(3), t), yaw_observable=True),
                None,
                time.monotonic(),
            )
        ardupilot.pump(1.0, until=lambda m: len(ardupilot.of("LANDING_TARGET")) == 2)
        got = ardupilot.of("LANDING_TARGET")
        assert len(got) == 2
        for i, (msg, t) in enumerate(zip(got, poses, strict=True)):
            assert msg.get_msgbuf()[0] == 0xFD  # MAVLink 2 frame: extensions present
            p_body = mount.R_body_cam @ t
            assert msg.frame == mavutil.mavlink.MAV_FRAME_BODY_FRD
            assert msg.position_valid == 1
            assert msg.type == mavutil.mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL
            assert msg.time_usec == round((100.0 + i * 0.033) * 1e6)
            np.testing.assert_allclose([msg.x, msg.y, msg.z], p_body, atol=1e-6)
            assert msg.distance == pytest.approx(np.linalg.norm(t), abs=1e-6)
            los = np.array([-math.tan(msg.angle_y), math.tan(msg.angle_x), 1.0])
            np.testing.assert_allclose(
                los / np.linalg.norm(los), p_body / np.linalg.norm(p_body), atol=1e-6
            )
            np.testing.assert_allclose(
                lt.R_from_quaternion_wxyz(msg.q), mount.R_body_cam, atol=1e-6
            )
        # No velocity setpoints in landing-target mode, no arming, no mode change.
        assert not ardupilot.of("SET_POSITION_TARGET_LOCAL_NED")
        ardupilot.assert_never_armed_or_mode_changed()
        assert v.stats.landing_targets_sent == 2
    finally:
        v.close()


def test_px4_landing_target_in_local_ned_from_telemetry(px4):
    v = link(px4, autopilot="px4", control="landing-target")
    try:
        # The link speaks first (heartbeat), so the udpin side learns where to reply.
        px4.pump(1.5, until=lambda m: m.get_type() == "HEARTBEAT")
        roll, pitch, yaw = math.radians(4), math.radians(-6), math.radians(75)
        pos = np.array([3.0, 1.5, -2.5])
        mav = px4.conn.mav
        mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4
        )
        # Before any telemetry the link must hold LANDING_TARGET back, not guess.
        T_cam_marker_dummy = make_T(np.eye(3), [0, 0, 2.0])
        v.on_frame(TargetObservation(time.monotonic(), T_cam_marker_dummy), None, 0.0)
        for _ in range(5):
            mav.attitude_send(0, roll, pitch, yaw, 0, 0, 0)
            mav.local_position_ned_send(0, *pos, 0, 0, 0)
            time.sleep(0.02)
        deadline = time.monotonic() + 2.0
        while v.latest_attitude() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert v.latest_attitude() is not None

        att = lt.VehicleAttitude(roll, pitch, yaw, pos)
        p_target_ned = np.array([3.6, 1.1, 0.0])
        T_ned_cam = make_T(att.R_ned_body, pos) @ make_T(v.mount.R_body_cam, np.zeros(3))
        T_cam_marker = inv_T(T_ned_cam) @ make_T(np.eye(3), p_target_ned)
        v.on_frame(
            TargetObservation(time.monotonic(), T_cam_marker, yaw_observable=False), None, 0.0
        )
        px4.pump(1.0, until=lambda m: m.get_type() == "LANDING_TARGET")
        got = px4.of("LANDING_TARGET")
        assert len(got) == 1, "the frame before telemetry must not have been sent"
        msg = got[0]
        assert msg.frame == mavutil.mavlink.MAV_FRAME_LOCAL_NED
        assert msg.position_valid == 1
        np.testing.assert_allclose([msg.x, msg.y, msg.z], p_target_ned, atol=1e-5)
        assert list(msg.q) == [0.0, 0.0, 0.0, 0.0]  # WhyCon: orientation not claimed
        # It asked PX4 to stream the telemetry the conversion needs.
        px4.pump(0.3)
        intervals = [
            m.param1
            for m in px4.of("COMMAND_LONG")
            if m.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        ]
        assert sorted(intervals) == [30, 32, 132]  # ATTITUDE, LOCAL_POSITION_NED, DISTANCE_SENSOR
        px4.assert_never_armed_or_mode_changed()
    finally:
        v.close()


@pytest.mark.parametrize("autopilot,frame", [("ardupilot", 9), ("px4", 8)])
def test_velocity_stream_hover_and_safe_state(autopilot, frame, request):
    ap = Autopilot("ardupilotmega" if autopilot == "ardupilot" else "common")
    request.addfinalizer(ap.close)
    v = link(ap, autopilot=autopilot, control="velocity", setpoint_rate_hz=20.0)
    try:
        T = make_T(np.eye(3), [0.2, 0.0, 2.0])
        cmd = VelocityCommand(np.array([-0.2, 0.1, 0.3]), np.array([0.0, 0.0, 0.1]))
        v.on_frame(TargetObservation(0.0, T, yaw_observable=True), cmd, 0.0)
        ap.pump(0.25)  # shorter than the 0.5 s command timeout
        moving = [m for m in ap.of("SET_POSITION_TARGET_LOCAL_NED") if m.vz != 0]
        assert moving, "the PBVS command was streamed"
        m = moving[-1]
        assert m.coordinate_frame == frame
        assert m.type_mask == lt.TYPE_MASK_VELOCITY_YAW_RATE
        np.testing.assert_allclose([m.vx, m.vy, m.vz], [-0.1, -0.2, 0.3], atol=1e-6)
        assert m.yaw_rate == pytest.approx(0.1, abs=1e-6)
        assert m.target_system == 1

        # Marker lost: hover.
        v.on_frame(TargetObservation(0.1, None), None, 0.0)
        n0 = len(ap.of("SET_POSITION_TARGET_LOCAL_NED"))
        t0 = time.monotonic()
        ap.pump(0.5)
        after = ap.of("SET_POSITION_TARGET_LOCAL_NED")[n0:]
        rate_hz = len(after) / (time.monotonic() - t0)
        assert rate_hz >= 10.0, f"setpoints at {rate_hz:.1f} Hz"
        assert all((s.vx, s.vy, s.vz, s.yaw_rate) == (0, 0, 0, 0) for s in after)

        # Camera died: safe state is reported and only hover goes out from now on.
        v.enter_safe_state("camera stopped", 0.0)
        v.on_frame(TargetObservation(0.2, T, yaw_observable=True), cmd, 0.0)
        n1 = len(ap.of("SET_POSITION_TARGET_LOCAL_NED"))
        ap.pump(1.2)
        texts = [s.text for s in ap.of("STATUSTEXT")]
        assert any("camera stopped" in t for t in texts)
        assert ap.of("STATUSTEXT")[-1].severity == mavutil.mavlink.MAV_SEVERITY_CRITICAL
        assert ap.of("HEARTBEAT")[-1].system_status == mavutil.mavlink.MAV_STATE_CRITICAL
        later = ap.of("SET_POSITION_TARGET_LOCAL_NED")[n1:]
        assert len(later) >= 10
        assert all((s.vx, s.vy, s.vz) == (0, 0, 0) for s in later)
        assert not ap.of("LANDING_TARGET")
        ap.assert_never_armed_or_mode_changed()
        assert v.stats.safe_state_reason == "camera stopped"
    finally:
        v.close()


def test_stale_command_falls_back_to_hover(ardupilot):
    v = link(ardupilot, autopilot="ardupilot", control="velocity", command_timeout_s=0.2)
    try:
        cmd = VelocityCommand(np.array([0.0, 0.0, 0.4]))
        v.on_frame(TargetObservation(0.0, make_T(np.eye(3), [0, 0, 2.0])), cmd, 0.0)
        ardupilot.pump(0.8)
        sps = ardupilot.of("SET_POSITION_TARGET_LOCAL_NED")
        assert any(s.vz == pytest.approx(0.4) for s in sps)
        assert sps[-1].vz == 0.0, "an old command must not be flown forever"
    finally:
        v.close()


def test_perception_only_sends_heartbeat_alone(ardupilot):
    v = link(ardupilot, autopilot="ardupilot", control="none")
    try:
        v.on_frame(TargetObservation(0.0, make_T(np.eye(3), [0, 0, 2.0])), None, 0.0)
        ardupilot.pump(1.2)
        kinds = {m.get_type() for _, m in ardupilot.received}
        assert kinds == {"HEARTBEAT"}
    finally:
        v.close()


def test_bad_arguments_are_clear():
    with pytest.raises(ValueError, match="unknown autopilot"):
        MavlinkVehicle("udpout:127.0.0.1:1", autopilot="betaflight")
    with pytest.raises(ValueError, match="must exceed 2 Hz"):
        MavlinkVehicle("udpout:127.0.0.1:1", setpoint_rate_hz=1.0)
    with pytest.raises(ValueError, match="unknown control"):
        MavlinkVehicle("udpout:127.0.0.1:1", control="arm")


def test_unopenable_links_are_clear_errors():
    from dynmarker.vehicles.mavlink import MavlinkLinkError

    with pytest.raises(MavlinkLinkError, match="cannot resolve 'no-such-host.invalid'"):
        MavlinkVehicle("udpout:no-such-host.invalid:14550").start()
    with pytest.raises(MavlinkLinkError, match="expected udpout:HOST:PORT"):
        MavlinkVehicle("udpout:14550").start()
    with pytest.raises(MavlinkLinkError, match="could not open port /dev/ttyNOPE"):
        MavlinkVehicle("/dev/ttyNOPE,57600").start()
