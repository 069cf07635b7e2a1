"""Attitude at a capture time and levelling, against known poses (pure: explicit times)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.control.attitude import (
    AttitudeConfig,
    AttitudeSample,
    AttitudeTracker,
    AutopilotClock,
    R_level_body_flu,
    R_level_body_from_marker,
    interpolate,
    level_T_cam_marker,
)
from dynmarker.geometry.transforms import inv_T, make_T, rot_z
from dynmarker.sim.multirotor import R_world_body
from dynmarker.sim.telemetry import mavlink_angles
from dynmarker.sim.vehicle import VehicleParams, screen_pose

T_BODY_CAM = VehicleParams().T_body_cam
OFFSET_S = 1234.5  # autopilot clock minus station clock


def _synced_tracker(latency_s: float = 0.003, **cfg) -> AttitudeTracker:
    tr = AttitudeTracker(AttitudeConfig(**cfg))
    assert tr.clock.timesync_due(10.0)
    # The request left at 10.0; the autopilot stamped it latency later; back after 2 latencies.
    assert tr.clock.on_timesync(10.0, 10.0 + latency_s + OFFSET_S, 10.0 + 2 * latency_s)
    return tr


def test_interpolation_is_linear_in_roll_pitch_and_takes_yaw_the_short_way():
    a = AttitudeSample(100.00, 0.10, -0.05, math.radians(179.0))
    b = AttitudeSample(100.02, 0.12, -0.01, math.radians(-179.0))
    m = interpolate(a, b, 100.005)
    assert m.status == "ok"
    assert m.roll_rad == pytest.approx(0.105)
    assert m.pitch_rad == pytest.approx(-0.04)
    # 179 deg -> -179 deg is 2 deg through 180, not 358 deg back through 0.
    assert math.degrees(m.yaw_rad) == pytest.approx(179.5)
    with pytest.raises(ValueError, match="time order"):
        interpolate(b, a, 100.01)


def test_tracker_maps_the_autopilot_clock_and_interpolates_at_capture_time():
    tr = _synced_tracker()
    assert tr.clock.source == "timesync"
    assert tr.clock.offset_s == pytest.approx(OFFSET_S, abs=1e-9)
    # A known trajectory: roll = 0.2 sin(t), pitch = 0.1 t (autopilot time), at 50 Hz.
    for k in range(100):
        t_ap = OFFSET_S + 10.0 + k * 0.02
        tau = t_ap - OFFSET_S
        s = AttitudeSample(t_ap, 0.2 * math.sin(tau), 0.01 * tau, 0.3)
        tr.on_sample(s, t_ap - OFFSET_S + 0.015)  # arrives 15 ms later
    for t_capture in (10.5, 11.013, 11.7771):
        got = tr.lookup(t_capture)
        assert got.status == "ok"
        assert got.age_s == 0.0
        # Linear between 20 ms samples: sin's curvature error is below 0.2 * 0.02^2 / 8.
        assert got.roll_rad == pytest.approx(0.2 * math.sin(t_capture), abs=1e-5)
        assert got.pitch_rad == pytest.approx(0.01 * t_capture, abs=1e-12)
        assert got.clock_source == "timesync"


def test_stale_missing_and_held_attitude_are_named():
    tr = AttitudeTracker()
    assert tr.lookup(5.0).status == "missing"  # no clock, no samples
    tr = _synced_tracker(max_hold_s=0.05, max_gap_s=0.1)
    assert tr.lookup(10.0).status == "missing"  # clock, but no samples
    for k in range(5):
        tr.on_sample(AttitudeSample(OFFSET_S + 10.0 + 0.02 * k, 0.05, 0.0, 0.0), 10.0 + 0.02 * k)
    assert tr.lookup(9.9).status == "missing"  # before the first sample
    last = 10.08
    held = tr.lookup(last + 0.03)
    assert held.status == "held" and held.usable
    assert held.age_s == pytest.approx(0.03)
    stale = tr.lookup(last + 0.2)
    assert stale.status == "stale" and not stale.usable
    # A gap in the stream (lost packets): between samples 0.3 s apart is stale too.
    tr.on_sample(AttitudeSample(OFFSET_S + last + 0.3, 0.05, 0.0, 0.0), last + 0.3)
    assert tr.lookup(last + 0.15).status == "stale"
    # A reordered (older) sample is counted and dropped.
    tr.on_sample(AttitudeSample(OFFSET_S + 10.01, 0.9, 0.0, 0.0), last + 0.31)
    assert tr.n_out_of_order == 1
    assert tr.lookup(10.01).roll_rad == pytest.approx(0.05)


def test_clock_from_arrivals_when_timesync_never_answers():
    clock = AutopilotClock()
    lat = [0.012, 0.004, 0.020, 0.007]
    for k, d in enumerate(lat):
        clock.on_arrival(OFFSET_S + k * 0.02, k * 0.02 + d)
    assert clock.source == "arrival"
    # Late by the smallest latency seen.
    assert clock.to_station_s(OFFSET_S + 1.0) == pytest.approx(1.0 + 0.004)
    # A TIMESYNC answer that is not ours (never requested) is ignored.
    assert not clock.on_timesync(55.0, OFFSET_S + 55.0, 55.01)
    assert clock.source == "arrival"


def test_timesync_keeps_the_smallest_round_trip():
    clock = AutopilotClock(request_period_s=1.0, fast_requests=0)
    t = 0.0
    for rtt_up, rtt_down in [(0.030, 0.002), (0.002, 0.002), (0.001, 0.040)]:
        assert clock.timesync_due(t)
        assert not clock.timesync_due(t + 0.5)  # once per period
        clock.on_timesync(t, t + rtt_up + OFFSET_S, t + rtt_up + rtt_down)
        t += 1.0
    # The symmetric 4 ms exchange wins: exact offset.
    assert clock.offset_s == pytest.approx(OFFSET_S, abs=1e-9)


def _world(roll_flu: float, pitch_flu: float, yaw: float, p=(0.3, -0.2, 2.4)):
    """True T_cam_marker of a tilted body over a level screen, and of its levelled camera."""
    T_world_body = make_T(R_world_body(roll_flu, pitch_flu, yaw), np.array(p))
    T_world_level = make_T(rot_z(yaw), np.array(p))
    T_wm = screen_pose()
    T_cam_marker = inv_T(T_world_body @ T_BODY_CAM) @ T_wm
    T_lcam_marker = inv_T(T_world_level @ T_BODY_CAM) @ T_wm
    return T_cam_marker, T_lcam_marker


@pytest.mark.parametrize(
    "roll_deg,pitch_deg,yaw_deg", [(5.0, 0.0, 0.0), (0.0, -7.0, 30.0), (4.0, 6.0, -120.0)]
)
def test_levelling_with_the_mavlink_attitude_recovers_the_level_camera(
    roll_deg, pitch_deg, yaw_deg
):
    roll, pitch, yaw = (math.radians(x) for x in (roll_deg, pitch_deg, yaw_deg))
    T_cam_marker, T_lcam_true = _world(roll, pitch, yaw)
    # What the autopilot would send (FRD in NED): the angles the station gets.
    r_frd, p_frd, _ = mavlink_angles(R_world_body(roll, pitch, yaw))
    assert r_frd == pytest.approx(roll) and p_frd == pytest.approx(-pitch)
    T_lev = level_T_cam_marker(T_cam_marker, R_level_body_flu(r_frd, p_frd), T_BODY_CAM)
    np.testing.assert_allclose(T_lev, T_lcam_true, atol=1e-12)
    # The levelled rotation is a pure yaw, and the unlevelled translation is far off:
    # this is the error the old level-camera assumption made.
    assert abs(T_lev[2, 0]) < 1e-12 and abs(T_lev[2, 1]) < 1e-12
    err_unlevelled = np.linalg.norm(T_cam_marker[:2, 3] - T_lcam_true[:2, 3])
    assert err_unlevelled > 2.4 * math.tan(math.radians(max(abs(roll_deg), abs(pitch_deg)))) * 0.9


def test_levelling_with_the_markers_own_normal():
    roll, pitch, yaw = math.radians(-6.0), math.radians(4.0), math.radians(70.0)
    T_cam_marker, T_lcam_true = _world(roll, pitch, yaw)
    R = R_level_body_from_marker(T_cam_marker[:3, :3], T_BODY_CAM[:3, :3])
    T_lev = level_T_cam_marker(T_cam_marker, R, T_BODY_CAM)
    # Exact for a perfect normal; a tilt only (the yaw is the marker's).
    np.testing.assert_allclose(T_lev, T_lcam_true, atol=1e-9)
    tilt = math.degrees(math.acos(R[2, 2]))
    assert tilt == pytest.approx(math.degrees(math.acos(math.cos(roll) * math.cos(pitch))))


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="finite"):
        AttitudeSample(0.0, math.nan, 0.0, 0.0)
    with pytest.raises(ValueError, match="range"):
        AttitudeSample(0.0, 0.0, 2.0, 0.0)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        level_T_cam_marker(np.eye(3), np.eye(3), T_BODY_CAM)
    with pytest.raises(ValueError, match="points up"):
        R_level_body_from_marker(np.diag([1.0, -1.0, -1.0]), np.diag([1.0, -1.0, -1.0]))
    with pytest.raises(ValueError, match="max_hold_s"):
        AttitudeConfig(max_hold_s=-1.0)
