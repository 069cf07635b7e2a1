"""A pymavlink peer on 127.0.0.1 posing as an autopilot, for tests of the station's link.

It listens (udpin, port 0), learns the station's address from the station's first
message, and from then on streams what the chosen autopilot would: HEARTBEAT, and
optionally ATTITUDE + LOCAL_POSITION_NED. It records everything it receives. Set
``heartbeat = False`` mid-run to play an autopilot that went silent."""

from __future__ import annotations

import threading
import time

from dynmarker.vehicles.mavlink import mavutil


class AutopilotPeer:
    def __init__(
        self,
        dialect: str = "ardupilotmega",
        *,
        heartbeat: bool = True,
        telemetry: bool = False,
        rate_hz: float = 20.0,
    ) -> None:
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", dialect=dialect, source_system=1, source_component=1
        )
        self.port = self.conn.port.getsockname()[1]
        self.autopilot = (
            mavutil.mavlink.MAV_AUTOPILOT_PX4
            if dialect == "common"
            else mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        )
        self.heartbeat = heartbeat
        self.telemetry = telemetry
        self.period_s = 1.0 / rate_hz
        self.received: list = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"mavlink:udpout:127.0.0.1:{self.port}"

    def of(self, kind: str) -> list:
        with self._lock:
            return [m for m in self.received if m.get_type() == kind]

    def _loop(self) -> None:
        heard = False
        next_send = 0.0
        boot = time.monotonic()
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.005)
            if msg is not None and msg.get_type() != "BAD_DATA":
                heard = True
                with self._lock:
                    self.received.append(msg)
            now = time.monotonic()
            if heard and now >= next_send:
                next_send = now + self.period_s
                mav = self.conn.mav
                if self.heartbeat:
                    mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, self.autopilot, 0, 0, 4)
                if self.telemetry:
                    t_ms = int((now - boot) * 1000)
                    mav.attitude_send(t_ms, 0.0, 0.0, 0.0, 0, 0, 0)
                    mav.local_position_ned_send(t_ms, 0.0, 0.0, -2.0, 0, 0, 0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()
