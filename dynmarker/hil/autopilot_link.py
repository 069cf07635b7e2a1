"""The simulated vehicle's MAVLink side: it talks like ArduPilot or PX4.

Sends HEARTBEAT (1 Hz, a quadrotor in its precision-land mode, armed),
ATTITUDE and LOCAL_POSITION_NED (``telemetry_hz``, or the rate the station
asks for with SET_MESSAGE_INTERVAL, acknowledged), and TIMESYNC requests
(1 Hz; it counts the answers and their round trip). It answers the station's
TIMESYNC requests with its boot clock, the clock ATTITUDE's ``time_boot_ms``
is on (the station maps attitude samples onto its own clock with them).
LANDING_TARGET goes to the precision lander. It never reads
the station's state any other way: what it knows of the station is what
came over this link. Single-threaded: the world loop calls ``poll`` and
``send_due``; ``now_s`` is the process's monotonic clock.
"""

from __future__ import annotations

import os
from collections import Counter

os.environ["MAVLINK20"] = "1"  # LANDING_TARGET's x, y, z, position_valid are MAVLink 2 fields

from pymavlink import mavutil  # noqa: E402

DIALECTS = {"ardupilot": "ardupilotmega", "px4": "common"}


class AutopilotLink:
    def __init__(
        self, connection: str, autopilot: str, *, t_boot_s: float, telemetry_hz: float = 30.0
    ) -> None:
        if autopilot not in DIALECTS:
            raise ValueError(f"autopilot must be ardupilot or px4, got {autopilot!r}")
        self.autopilot = autopilot
        self.conn = mavutil.mavlink_connection(
            connection, source_system=1, source_component=1, dialect=DIALECTS[autopilot]
        )
        self.t_boot_s = t_boot_s
        m = mavutil.mavlink
        self.period_s = {
            m.MAVLINK_MSG_ID_ATTITUDE: 1.0 / telemetry_hz,
            m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0 / telemetry_hz,
            m.MAVLINK_MSG_ID_DISTANCE_SENSOR: 1.0 / 20.0,  # a lidar's usual rate
        }
        self.received: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()
        self.timesync_rtt_ms: list[float] = []
        self._next = {"HEARTBEAT": 0.0, "ATTITUDE": 0.0, "LOCAL_POSITION_NED": 0.0}
        self._next["DISTANCE_SENSOR"] = 0.0
        self._next["TIMESYNC"] = 0.5
        self._mav_autopilot = (
            m.MAV_AUTOPILOT_ARDUPILOTMEGA if autopilot == "ardupilot" else m.MAV_AUTOPILOT_PX4
        )

    def _boot_ms(self, now_s: float) -> int:
        return int((now_s - self.t_boot_s) * 1000) & 0xFFFFFFFF

    def _send(self, kind: str, fn, *a, **kw) -> None:
        try:
            fn(*a, **kw)
            self.sent[kind] += 1
        except OSError:
            # pymavlink's UDP write swallows socket errors itself; a TCP or serial link
            # to a station not there yet raises: an autopilot keeps talking regardless.
            pass

    def poll(self, now_s: float) -> list:
        """Messages from the station since the last call (also counted, and answered)."""
        out = []
        while True:
            try:
                msg = self.conn.recv_match(blocking=False)
            except OSError:  # as above: a link whose peer is not there yet
                break
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            self.received[kind] += 1
            m = mavutil.mavlink
            if kind == "TIMESYNC" and msg.tc1 == 0:
                # The station's request: answer with our boot clock, ns.
                tc1 = int((now_s - self.t_boot_s) * 1e9)
                self._send("TIMESYNC answer", self.conn.mav.timesync_send, tc1, msg.ts1)
            elif kind == "TIMESYNC":
                # The station's answer to our request: ts1 is our request time, ns.
                self.timesync_rtt_ms.append((now_s * 1e9 - msg.ts1) / 1e6)
            elif kind == "COMMAND_LONG":
                result = m.MAV_RESULT_UNSUPPORTED
                if msg.command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
                    msg_id, interval_us = int(msg.param1), float(msg.param2)
                    if msg_id in self.period_s and interval_us > 0:
                        self.period_s[msg_id] = interval_us / 1e6
                        result = m.MAV_RESULT_ACCEPTED
                self._send("COMMAND_ACK", self.conn.mav.command_ack_send, msg.command, result)
            out.append(msg)
        return out

    def send_due(
        self,
        now_s: float,
        *,
        roll_pitch_yaw_ned,
        p_ned_m,
        v_ned_mps,
        armed: bool,
        range_reading=None,
    ) -> None:
        """Send what is due. ``range_reading``: a callable giving the downward
        rangefinder's (current, min, max) distance in cm, read when DISTANCE_SENSOR is
        due (None: no rangefinder)."""
        m = mavutil.mavlink
        mav = self.conn.mav
        if now_s >= self._next["HEARTBEAT"]:
            self._next["HEARTBEAT"] = now_s + 1.0
            base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                m.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
            )
            state = m.MAV_STATE_ACTIVE if armed else m.MAV_STATE_STANDBY
            self._send(
                "HEARTBEAT",
                mav.heartbeat_send,
                m.MAV_TYPE_QUADROTOR,
                self._mav_autopilot,
                base,
                0,
                state,
            )
        t_ms = self._boot_ms(now_s)
        if now_s >= self._next["ATTITUDE"]:
            self._next["ATTITUDE"] = now_s + self.period_s[m.MAVLINK_MSG_ID_ATTITUDE]
            r, p, y = roll_pitch_yaw_ned
            self._send("ATTITUDE", mav.attitude_send, t_ms, r, p, y, 0.0, 0.0, 0.0)
        if now_s >= self._next["LOCAL_POSITION_NED"]:
            period = self.period_s[m.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
            self._next["LOCAL_POSITION_NED"] = now_s + period
            self._send(
                "LOCAL_POSITION_NED",
                mav.local_position_ned_send,
                t_ms,
                float(p_ned_m[0]),
                float(p_ned_m[1]),
                float(p_ned_m[2]),
                float(v_ned_mps[0]),
                float(v_ned_mps[1]),
                float(v_ned_mps[2]),
            )
        if range_reading is not None and now_s >= self._next["DISTANCE_SENSOR"]:
            self._next["DISTANCE_SENSOR"] = now_s + self.period_s[m.MAVLINK_MSG_ID_DISTANCE_SENSOR]
            cm, lo_cm, hi_cm = range_reading()
            self._send(
                "DISTANCE_SENSOR",
                mav.distance_sensor_send,
                t_ms,
                lo_cm,
                hi_cm,
                cm,
                m.MAV_DISTANCE_SENSOR_LASER,
                0,
                m.MAV_SENSOR_ROTATION_PITCH_270,
                0,
            )
        if now_s >= self._next["TIMESYNC"]:
            self._next["TIMESYNC"] = now_s + 1.0
            self._send("TIMESYNC", mav.timesync_send, 0, int(now_s * 1e9))

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass
