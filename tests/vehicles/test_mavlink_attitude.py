"""ATTITUDE and TIMESYNC over real UDP on 127.0.0.1: a pymavlink peer plays an autopilot
whose clock is far from the station's; the station maps it by TIMESYNC and interpolates
the attitude at a capture time, as the run loop does."""

from __future__ import annotations

import math
import time

import pytest

from dynmarker.control.attitude import AttitudeTracker
from dynmarker.vehicles.mavlink import MavlinkVehicle, mavutil

BOOT_AGE_S = 4321.25  # the autopilot booted this long before the test's monotonic zero


class AutopilotPeer:
    """Streams ATTITUDE at 50 Hz stamped in its own clock and answers TIMESYNC."""

    def __init__(self, answer_timesync: bool = True) -> None:
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", dialect="ardupilotmega", source_system=1, source_component=1
        )
        self.port = self.conn.port.getsockname()[1]
        self.t_boot = time.monotonic() - BOOT_AGE_S
        self.answer_timesync = answer_timesync
        self.timesync_requests = 0
        self.interval_requests = []
        self.sending = True
        self._next_s = 0.0

    def t_autopilot_s(self, t_station_s: float) -> float:
        return t_station_s - self.t_boot

    @staticmethod
    def attitude_at(t_ap_s: float) -> tuple[float, float]:
        """The known truth: roll and pitch (FRD, rad) as functions of autopilot time."""
        return 0.10 * math.sin(2.0 * t_ap_s), 0.06 * math.cos(1.3 * t_ap_s)

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = self.conn.recv_match(blocking=True, timeout=0.002)
            now = time.monotonic()
            if msg is not None and msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                self.timesync_requests += 1
                if self.answer_timesync:
                    tc1 = int(self.t_autopilot_s(now) * 1e9)
                    self.conn.mav.timesync_send(tc1, msg.ts1)
            elif msg is not None and msg.get_type() == "COMMAND_LONG":
                self.interval_requests.append((msg.command, msg.param1, msg.param2))
            if self.sending and now >= self._next_s and bool(self.conn.clients):
                self._next_s = now + 0.02
                t_ap = self.t_autopilot_s(now)
                roll, pitch = self.attitude_at(t_ap)
                self.conn.mav.attitude_send(int(t_ap * 1000), roll, pitch, 0.7, 0.0, 0.0, 0.0)

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4
        )

    def close(self) -> None:
        self.conn.close()


def _fly(peer: AutopilotPeer, v: MavlinkVehicle, tracker: AttitudeTracker, seconds: float):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        peer.pump(0.03)  # one camera frame period
        v.feed_attitude(tracker, time.monotonic())


@pytest.fixture
def peer_and_link(request):
    peer = AutopilotPeer(answer_timesync=getattr(request, "param", True))
    v = MavlinkVehicle(f"udpout:127.0.0.1:{peer.port}", autopilot="ardupilot", control="none")
    v.start(time.monotonic())
    # The station speaks first (heartbeat): then the udpin side knows where to send.
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        msg = peer.conn.recv_match(blocking=True, timeout=0.05)
        if msg is not None and msg.get_type() == "HEARTBEAT":
            break
    assert peer.conn.clients  # it knows where the station is
    peer.heartbeat()
    yield peer, v
    v.close()
    peer.close()


def test_attitude_is_mapped_by_timesync_and_interpolated_at_capture_time(peer_and_link):
    peer, v = peer_and_link
    tracker = AttitudeTracker()
    _fly(peer, v, tracker, 1.5)
    assert peer.timesync_requests >= 3 and v.n_timesync_requests == peer.timesync_requests
    assert tracker.clock.source == "timesync"
    assert tracker.clock.n_timesync_answers >= 3
    # Autopilot minus station clock, recovered to a few ms over loopback.
    assert tracker.clock.offset_s == pytest.approx(-peer.t_boot, abs=0.005)
    assert v.n_attitude_received > 40 and tracker.n_samples == v.n_attitude_received
    # The link asked the autopilot for ATTITUDE at 50 Hz (it never arms or sets modes).
    interval = mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (interval, mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000) in peer.interval_requests
    # A frame captured 80 ms ago: the attitude then, from the interpolated samples.
    t_capture = time.monotonic() - 0.08
    got = tracker.lookup(t_capture)
    assert got.status == "ok"
    roll, pitch = peer.attitude_at(peer.t_autopilot_s(t_capture))
    # Clock error (< 5 ms) times the largest rate (0.2 rad/s), plus the ms stamps.
    assert got.roll_rad == pytest.approx(roll, abs=2e-3)
    assert got.pitch_rad == pytest.approx(pitch, abs=2e-3)
    assert got.yaw_rad == pytest.approx(0.7, abs=1e-6)
    # The autopilot goes quiet: a frame after its last sample is stale, not guessed.
    peer.sending = False
    _fly(peer, v, tracker, 0.3)
    late = tracker.lookup(time.monotonic() - 0.05)
    assert late.status == "stale" and not late.usable


@pytest.mark.parametrize("peer_and_link", [False], indirect=True)
def test_without_timesync_answers_the_clock_comes_from_arrivals(peer_and_link):
    peer, v = peer_and_link
    tracker = AttitudeTracker()
    _fly(peer, v, tracker, 1.0)
    assert peer.timesync_requests >= 3
    assert tracker.clock.source == "arrival"
    # Late by the smallest arrival delay: loopback plus the link's 5 ms poll, at most.
    err = tracker.clock.to_station_s(peer.t_autopilot_s(10.0)) - 10.0
    assert 0.0 <= err < 0.010
    assert tracker.lookup(time.monotonic() - 0.08).status == "ok"


def test_downward_distance_sensor_reaches_the_height_tracker(peer_and_link):
    """DISTANCE_SENSOR (cm, autopilot ms) becomes the station's height at a capture time;
    a sensor that does not look down is no height."""
    from dynmarker.control.altitude import HeightTracker

    peer, v = peer_and_link
    tracker = AttitudeTracker()
    height = HeightTracker(tracker.clock)
    down = mavutil.mavlink.MAV_SENSOR_ROTATION_PITCH_270
    end = time.monotonic() + 1.2
    while time.monotonic() < end:
        peer.pump(0.05)
        t_ap = peer.t_autopilot_s(time.monotonic())
        # 8 m falling at 0.5 m/s in autopilot time, and a forward-looking one at 1 m.
        cm = int(round(100 * (8.0 - 0.5 * (t_ap - BOOT_AGE_S))))
        peer.conn.mav.distance_sensor_send(int(t_ap * 1000), 10, 4000, cm, 0, 0, down, 0)
        peer.conn.mav.distance_sensor_send(int(t_ap * 1000), 10, 4000, 100, 0, 1, 0, 0)
        v.feed_attitude(tracker, time.monotonic(), height)
    assert v.n_range_received > 10 and height.n_samples == v.n_range_received
    t = time.monotonic() - 0.1
    look = height.lookup(t)
    assert look.status == "ok"
    assert look.range_m == pytest.approx(8.0 - 0.5 * (peer.t_autopilot_s(t) - BOOT_AGE_S), abs=0.03)
    # It asked for the height report at 20 Hz beside ATTITUDE.
    interval = mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (
        interval,
        mavutil.mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR,
        50_000,
    ) in peer.interval_requests
