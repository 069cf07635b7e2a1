"""``--vehicle mavlink:<connection>``: the station as a MAVLink onboard controller.

What it sends (and nothing else — it never arms, never changes the mode):

- HEARTBEAT at 1 Hz as ``MAV_TYPE_ONBOARD_CONTROLLER``; ``MAV_STATE_CRITICAL``
  once in the safe state, with a STATUSTEXT saying why.
- ``--control landing-target``: LANDING_TARGET for every frame with a pose
  (the camera rate), MAVLink 2 so x, y, z, q, type and position_valid go out;
  ArduPilot in MAV_FRAME_BODY_FRD, PX4 in MAV_FRAME_LOCAL_NED converted with
  the attitude and local position from telemetry (see ``landing_target.py``).
- ``--control velocity``: SET_POSITION_TARGET_LOCAL_NED body velocity
  setpoints from the PBVS, streamed at ``setpoint_rate_hz`` (default 20 Hz,
  well above PX4's 2 Hz offboard timeout); zero-velocity (hover) setpoints
  when the marker is lost, when commands go stale, and in the safe state.
- TIMESYNC answers, so PX4 can map our ``time_usec`` onto its clock, and
  (PX4 + landing-target) a SET_MESSAGE_INTERVAL request for ATTITUDE and
  LOCAL_POSITION_NED, which the LOCAL_NED conversion needs.
- TIMESYNC requests of its own (``feed_attitude``), so the station can map
  the autopilot's ``time_boot_ms`` onto station time.

What it takes for the station's pipeline: every ATTITUDE (stamped in the
autopilot's clock) and every answer to our TIMESYNC, each with the station
time it arrived; ``feed_attitude(tracker, now_s)``, called by the run loop,
hands them to the pipeline's ``AttitudeTracker`` (``dynmarker.control.attitude``)
and sends a TIMESYNC request when the tracker's clock asks for one. The
autopilot streams ATTITUDE on its own (ArduPilot's SR*_EXTRA1, PX4's
default MAVLink streams); with ``request_attitude_hz`` it is also asked for
it at that rate, and for DISTANCE_SENSOR at 20 Hz: a downward rangefinder's
reading (orientation ``MAV_SENSOR_ROTATION_PITCH_270``; others are ignored)
goes to the pipeline's ``HeightTracker`` (``feed_attitude(tracker, now_s,
height)``), the height that places a beacon fix.

One background thread reads telemetry and keeps the heartbeat and setpoint
streams going, so a slow perception step never starves the autopilot.
"""

from __future__ import annotations

import bisect
import logging
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

# MAVLink 2 is required for LANDING_TARGET's extension fields; pymavlink picks
# the wire version from this variable when the dialect is loaded.
os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from dynmarker.control.altitude import HeightTracker, RangeSample  # noqa: E402
from dynmarker.control.attitude import AttitudeSample, AttitudeTracker  # noqa: E402
from dynmarker.vehicles import landing_target as lt  # noqa: E402
from dynmarker.vehicles.base import (  # noqa: E402
    CONTROL_MODES,
    TargetObservation,
    VehicleStats,
    VelocityCommand,
)

log = logging.getLogger(__name__)

DIALECTS = {"ardupilot": "ardupilotmega", "px4": "common"}


class MavlinkLinkError(RuntimeError):
    """The MAVLink connection could not be opened or used."""


def _check_enums(mav_module) -> None:
    # landing_target.py repeats these numbers to stay free of pymavlink; make
    # sure they agree with the dialect actually loaded.
    pairs = {
        "MAV_FRAME_LOCAL_NED": lt.MAV_FRAME_LOCAL_NED,
        "MAV_FRAME_BODY_NED": lt.MAV_FRAME_BODY_NED,
        "MAV_FRAME_BODY_OFFSET_NED": lt.MAV_FRAME_BODY_OFFSET_NED,
        "MAV_FRAME_BODY_FRD": lt.MAV_FRAME_BODY_FRD,
        "LANDING_TARGET_TYPE_VISION_FIDUCIAL": lt.LANDING_TARGET_TYPE_VISION_FIDUCIAL,
    }
    for name, value in pairs.items():
        if getattr(mav_module, name) != value:
            raise MavlinkLinkError(
                f"pymavlink's {name} is {getattr(mav_module, name)}, not {value}"
            )


def _check_address(connection: str) -> None:
    """Resolve a network connection's host now: pymavlink would fail silently later."""
    kind, _, rest = connection.partition(":")
    if kind not in ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin"):
        return
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit():
        raise MavlinkLinkError(
            f"MAVLink connection {connection!r}: expected {kind}:HOST:PORT,"
            f" e.g. {kind}:127.0.0.1:14550"
        )
    try:
        socket.getaddrinfo(host, int(port))
    except (socket.gaierror, UnicodeError) as exc:
        raise MavlinkLinkError(
            f"MAVLink connection {connection!r}: cannot resolve {host!r}: {exc}"
        ) from None


class _AttitudeHistory:
    """Recent (station time, attitude) samples, to pick the one nearest a capture time."""

    def __init__(self, maxlen: int = 200) -> None:
        self._t: deque[float] = deque(maxlen=maxlen)
        self._att: deque[lt.VehicleAttitude] = deque(maxlen=maxlen)

    def add(self, t_s: float, att: lt.VehicleAttitude) -> None:
        self._t.append(t_s)
        self._att.append(att)

    def nearest(self, t_s: float, max_age_s: float) -> lt.VehicleAttitude | None:
        if not self._t:
            return None
        ts = list(self._t)
        i = bisect.bisect_left(ts, t_s)
        best = min((j for j in (i - 1, i) if 0 <= j < len(ts)), key=lambda j: abs(ts[j] - t_s))
        if abs(ts[best] - t_s) > max_age_s:
            return None
        return self._att[best]


class _Liveness:
    """When the autopilot was last heard: its heartbeat, and PX4's attitude + position pair."""

    def __init__(self) -> None:
        self.heartbeat_t_s: float | None = None
        self.heartbeats = 0
        self._attitude_t_s: float | None = None
        self._position_t_s: float | None = None
        self.telemetry_t_s: float | None = None

    def note(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            m = mavutil.mavlink
            if msg.type not in (m.MAV_TYPE_GCS, m.MAV_TYPE_ONBOARD_CONTROLLER):
                self.heartbeat_t_s = now_s
                self.heartbeats += 1
        elif kind == "ATTITUDE":
            self._attitude_t_s = now_s
        elif kind == "LOCAL_POSITION_NED":
            self._position_t_s = now_s
        if self._attitude_t_s is not None and self._position_t_s is not None:
            self.telemetry_t_s = min(self._attitude_t_s, self._position_t_s)


class MavlinkVehicle:
    """A MAVLink link to PX4 or ArduPilot. Times are station time (monotonic seconds)."""

    #: Messages really leave the station (the run loop holds the safe state on exit).
    is_real_link = True

    def __init__(
        self,
        connection: str,
        *,
        autopilot: str = "ardupilot",
        control: str = "none",
        mount: lt.CameraMount | None = None,
        source_system: int = 1,
        source_component: int = 191,  # MAV_COMP_ID_ONBOARD_COMPUTER
        target_system: int = 1,
        target_component: int = 1,
        setpoint_rate_hz: float = 20.0,
        heartbeat_rate_hz: float = 1.0,
        command_timeout_s: float = 0.5,
        max_speed_mps: float | None = 1.0,
        telemetry_max_age_s: float = 0.5,
        request_attitude_hz: float | None = 50.0,
        autopilot_timeout_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if autopilot not in lt.AUTOPILOTS:
            raise ValueError(f"unknown autopilot {autopilot!r}; known: {', '.join(lt.AUTOPILOTS)}")
        if control not in CONTROL_MODES:
            raise ValueError(f"unknown control {control!r}; known: {', '.join(CONTROL_MODES)}")
        if not setpoint_rate_hz > 2.0:
            raise ValueError(
                f"setpoint_rate_hz must exceed 2 Hz (PX4 offboard timeout), got {setpoint_rate_hz}"
            )
        if not connection:
            raise ValueError("empty MAVLink connection string, e.g. mavlink:udpout:127.0.0.1:14550")
        self.name = f"mavlink:{connection}"
        self.connection = connection
        self.autopilot = autopilot
        self.control = control
        self.mount = mount or lt.CameraMount()
        self.source_system = source_system
        self.source_component = source_component
        self.target_system = target_system
        self.target_component = target_component
        self.setpoint_period_s = 1.0 / setpoint_rate_hz
        self.heartbeat_period_s = 1.0 / heartbeat_rate_hz
        self.command_timeout_s = command_timeout_s
        self.max_speed_mps = max_speed_mps
        self.telemetry_max_age_s = telemetry_max_age_s
        if not autopilot_timeout_s > 0:
            raise ValueError(f"autopilot_timeout_s must be positive, got {autopilot_timeout_s}")
        self.autopilot_timeout_s = autopilot_timeout_s
        self.stats = VehicleStats()
        self._clock = clock
        self._liveness = _Liveness()
        self._lock = threading.Lock()  # guards the connection's send path and the state below
        self._conn = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._setpoint: lt.VelocitySetpoint | None = None
        self._setpoint_t_s = -np.inf
        self._last_setpoint_sent_s = -np.inf
        self._last_heartbeat_s = -np.inf
        self._attitudes = _AttitudeHistory()
        self._last_attitude: tuple[float, float, float] | None = None  # roll, pitch, yaw
        self._roll_pitch = (0.0, 0.0)
        self._autopilot_heartbeat: dict | None = None
        self._warned_no_telemetry = False
        self._telemetry_requested = False
        self.request_attitude_hz = request_attitude_hz
        self._attitude_requested = request_attitude_hz is None
        #: ATTITUDE samples and TIMESYNC answers for the station, with arrival times.
        self._for_station: deque[tuple[str, object, float]] = deque(maxlen=2000)
        self.n_attitude_received = 0
        self.n_range_received = 0
        self.n_timesync_requests = 0
        self._safe_state_critical = True
        #: What was sent for the last frame (for the run log and replay), and the
        #: telemetry attitude its conversion used.
        self.last_message: lt.LandingTargetFields | lt.VelocitySetpoint | None = None
        self.last_attitude: lt.VehicleAttitude | None = None

    # ----------------------------------------------------------------- life cycle
    def start(self, now_s: float | None = None) -> None:
        _check_address(self.connection)
        try:
            self._conn = mavutil.mavlink_connection(
                self.connection,
                source_system=self.source_system,
                source_component=self.source_component,
                dialect=DIALECTS[self.autopilot],
                autoreconnect=True,
            )
        except Exception as exc:  # pymavlink raises bare OSError/SerialException/...
            raise MavlinkLinkError(
                f"cannot open MAVLink connection {self.connection!r}: {exc}"
            ) from exc
        if self._conn.WIRE_PROTOCOL_VERSION != "2.0":
            raise MavlinkLinkError("pymavlink loaded MAVLink 1; LANDING_TARGET needs MAVLink 2")
        _check_enums(mavutil.mavlink)
        self._event(
            f"MAVLink link open: {self.connection} ({self.autopilot}, control={self.control})"
        )
        if self.control == "velocity":
            # Stream hover from the start: PX4 only enters offboard after >1 s
            # of setpoints, and then holds until the PBVS has something to say.
            self._setpoint = lt.hover_setpoint(self.autopilot)
            self._setpoint_t_s = self._clock()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mavlink-link", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._conn is not None:
            try:
                self._conn.close()
            except Exception:  # closing a dead serial port may raise; nothing to do
                pass
            self._conn = None

    # ------------------------------------------------------------------- commands
    def on_frame(
        self, obs: TargetObservation, command: VelocityCommand | None, now_s: float
    ) -> None:
        self.last_message = None
        self.last_attitude = None
        if self.stats.safe_state_reason is not None or self._conn is None:
            return
        self.stats.frames += 1
        if self.control == "landing-target" and obs.T_cam_marker is not None:
            self._send_landing_target(obs)
        elif self.control == "velocity":
            if command is None or obs.T_cam_marker is None:
                sp = lt.hover_setpoint(self.autopilot)
            else:
                roll, pitch = self._roll_pitch
                sp = lt.velocity_setpoint(
                    command.v_cam_mps,
                    self.mount,
                    self.autopilot,
                    omega_cam_radps=command.omega_cam_radps if obs.yaw_observable else None,
                    roll_rad=roll,
                    pitch_rad=pitch,
                    max_speed_mps=self.max_speed_mps,
                )
                self.last_attitude = lt.VehicleAttitude(roll, pitch, 0.0)
            self.last_message = sp
            with self._lock:
                self._setpoint = sp
                self._setpoint_t_s = self._clock()
                self._send_setpoint_locked(sp)

    def enter_safe_state(self, reason: str, now_s: float, *, critical: bool = True) -> None:
        with self._lock:
            if self.stats.safe_state_reason is not None:
                return
            self.stats.safe_state_reason = reason
            self._safe_state_critical = critical
            # From here on only hover setpoints (velocity control) and heartbeats
            # go out; LANDING_TARGET stops, so the autopilot's own timeout ends
            # precision landing (ArduPilot: 1 s without a target).
            self._setpoint = (
                lt.hover_setpoint(self.autopilot) if self.control == "velocity" else None
            )
            self._setpoint_t_s = self._clock()
        self._event(f"safe state: {reason}")
        log.log(logging.ERROR if critical else logging.INFO, "vehicle safe state: %s", reason)
        if self._conn is not None:
            with self._lock:
                self._send_statustext_locked(f"dynmarker: {reason}"[:50], critical=critical)
                if self._setpoint is not None:
                    self._send_setpoint_locked(self._setpoint)
                self._send_heartbeat_locked()

    # ------------------------------------------------------------ link liveness
    def wait_until_ready(self, timeout_s: float | None = None) -> float:
        """Block until the autopilot is heard (and, for PX4 landing-target, its
        ATTITUDE + LOCAL_POSITION_NED stream); returns the seconds waited.

        Raises MavlinkLinkError naming what is missing: nothing but our own
        heartbeats has been sent then, so the caller can stop before the first command.
        """
        timeout_s = self.autopilot_timeout_s if timeout_s is None else timeout_s
        t0 = self._clock()
        while True:
            now = self._clock()
            missing = self._missing()
            if missing is None:
                return now - t0
            if now - t0 >= timeout_s:
                raise MavlinkLinkError(f"{missing} within {timeout_s:g} s on {self.connection}")
            self._stop.wait(0.01)

    def link_problem(self, now_s: float) -> str | None:
        """Why the link is no longer usable (heartbeat or PX4 telemetry silent for
        ``autopilot_timeout_s``), or None while it is."""
        lv = self._liveness
        if lv.heartbeat_t_s is None:
            return None  # wait_until_ready reports a link that never came up
        if now_s - lv.heartbeat_t_s > self.autopilot_timeout_s:
            return f"autopilot heartbeat lost for {now_s - lv.heartbeat_t_s:.1f} s"
        if self._needs_telemetry() and lv.telemetry_t_s is not None:
            age = now_s - lv.telemetry_t_s
            if age > self.autopilot_timeout_s:
                return f"PX4 ATTITUDE + LOCAL_POSITION_NED silent for {age:.1f} s"
        return None

    @property
    def autopilot_heartbeats_heard(self) -> int:
        return self._liveness.heartbeats

    def _needs_telemetry(self) -> bool:
        return self.autopilot == "px4" and self.control == "landing-target"

    def _missing(self) -> str | None:
        lv = self._liveness
        if lv.heartbeat_t_s is None:
            return (
                f"no {self.autopilot} heartbeat (no autopilot heard: check the connection"
                " string, the port, and that the autopilot streams to this address)"
            )
        if self._needs_telemetry() and lv.telemetry_t_s is None:
            return (
                "PX4 sent no ATTITUDE + LOCAL_POSITION_NED (needed to convert LANDING_TARGET"
                " into MAV_FRAME_LOCAL_NED; requested with SET_MESSAGE_INTERVAL)"
            )
        return None

    # ------------------------------------------------------------------ telemetry
    @property
    def autopilot_heartbeat(self) -> dict | None:
        return self._autopilot_heartbeat

    def latest_attitude(self) -> lt.VehicleAttitude | None:
        return self._attitudes.nearest(self._clock(), self.telemetry_max_age_s)

    def feed_attitude(
        self, tracker: AttitudeTracker, now_s: float, height: HeightTracker | None = None
    ) -> int:
        """Hand the ATTITUDE samples and TIMESYNC answers received since the last call
        to ``tracker``, and the downward rangefinder's DISTANCE_SENSOR readings to
        ``height`` (dropped without one); send a TIMESYNC request if its clock wants
        one. Returns how many messages were handed over."""
        n = 0
        while True:
            try:
                kind, payload, t_arrival = self._for_station.popleft()
            except IndexError:
                break
            n += 1
            if kind == "attitude":
                tracker.on_sample(payload, t_arrival)
            elif kind == "range":
                if height is not None:
                    height.on_sample(payload, t_arrival)
            else:
                ts1_s, tc1_s = payload
                tracker.clock.on_timesync(ts1_s, tc1_s, t_arrival)
        if self._conn is not None and tracker.clock.timesync_due(now_s):
            with self._lock:
                # tc1 = 0 marks a request; ts1 is our time, echoed back in the answer.
                self._conn.mav.timesync_send(0, int(round(now_s * 1e9)))
            self.n_timesync_requests += 1
        return n

    # ------------------------------------------------------------------ internals
    def _event(self, text: str) -> None:
        self.stats.events.append(text)
        log.info("%s", text)

    def _send_landing_target(self, obs: TargetObservation) -> None:
        t_usec = int(round(obs.t_capture_s * 1e6))
        if self.autopilot == "ardupilot":
            f = lt.ardupilot_landing_target(
                obs.T_cam_marker,
                t_usec,
                self.mount,
                yaw_observable=obs.yaw_observable,
                target_size_m=obs.target_size_m,
            )
        else:
            att = self._attitudes.nearest(obs.t_capture_s, self.telemetry_max_age_s)
            if att is None:
                if not self._warned_no_telemetry:
                    self._warned_no_telemetry = True
                    self._event(
                        "PX4 LANDING_TARGET held back: no recent ATTITUDE + LOCAL_POSITION_NED "
                        "telemetry to convert into MAV_FRAME_LOCAL_NED"
                    )
                return
            self.last_attitude = att
            f = lt.px4_landing_target(
                obs.T_cam_marker,
                t_usec,
                self.mount,
                att,
                yaw_observable=obs.yaw_observable,
                target_size_m=obs.target_size_m,
            )
        with self._lock:
            if self.stats.safe_state_reason is not None:
                return
            self._conn.mav.landing_target_send(
                f.time_usec,
                f.target_num,
                f.frame,
                f.angle_x_rad,
                f.angle_y_rad,
                f.distance_m,
                f.size_x_rad,
                f.size_y_rad,
                x=f.x_m,
                y=f.y_m,
                z=f.z_m,
                q=list(f.q_wxyz),
                type=f.type,
                position_valid=f.position_valid,
            )
            self.stats.landing_targets_sent += 1
            self.last_message = f

    def _send_setpoint_locked(self, sp: lt.VelocitySetpoint) -> None:
        now = self._clock()
        self._conn.mav.set_position_target_local_ned_send(
            int(now * 1000) & 0xFFFFFFFF,
            self.target_system,
            self.target_component,
            sp.coordinate_frame,
            sp.type_mask,
            0.0,
            0.0,
            0.0,
            sp.vx_mps,
            sp.vy_mps,
            sp.vz_mps,
            0.0,
            0.0,
            0.0,
            0.0,
            sp.yaw_rate_radps,
        )
        self._last_setpoint_sent_s = now
        self.stats.setpoints_sent += 1
        if sp.is_hover:
            self.stats.hover_setpoints_sent += 1

    def _send_heartbeat_locked(self) -> None:
        m = mavutil.mavlink
        if self.stats.safe_state_reason is None:
            state = m.MAV_STATE_ACTIVE
        else:
            state = m.MAV_STATE_CRITICAL if self._safe_state_critical else m.MAV_STATE_STANDBY
        self._conn.mav.heartbeat_send(
            m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, state
        )
        self._last_heartbeat_s = self._clock()
        self.stats.heartbeats_sent += 1

    def _send_statustext_locked(self, text: str, *, critical: bool) -> None:
        m = mavutil.mavlink
        severity = m.MAV_SEVERITY_CRITICAL if critical else m.MAV_SEVERITY_INFO
        self._conn.mav.statustext_send(severity, text.encode("ascii", "replace"))

    def _request_telemetry_locked(self) -> None:
        # SET_MESSAGE_INTERVAL changes only what the autopilot streams to us.
        m = mavutil.mavlink
        ids = [m.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
        if self.request_attitude_hz is None:  # else already asked for, at its own rate
            ids.insert(0, m.MAVLINK_MSG_ID_ATTITUDE)
        for msg_id in ids:
            self._conn.mav.command_long_send(
                self.target_system,
                self.target_component,
                m.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                msg_id,
                50_000,  # µs: 20 Hz
                0,
                0,
                0,
                0,
                0,
            )
        self._telemetry_requested = True

    def _request_attitude_locked(self) -> None:
        m = mavutil.mavlink
        self._conn.mav.command_long_send(
            self.target_system,
            self.target_component,
            m.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            m.MAVLINK_MSG_ID_ATTITUDE,
            int(1e6 / self.request_attitude_hz),  # µs
            0,
            0,
            0,
            0,
            0,
        )
        # The height report (a downward rangefinder): what places a beacon fix.
        self._conn.mav.command_long_send(
            self.target_system,
            self.target_component,
            m.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            m.MAVLINK_MSG_ID_DISTANCE_SENSOR,
            50_000,  # µs: 20 Hz
            0,
            0,
            0,
            0,
            0,
        )
        self._attitude_requested = True

    def _handle(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type not in (
                mavutil.mavlink.MAV_TYPE_GCS,
                mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            ):
                first = self._autopilot_heartbeat is None
                self._autopilot_heartbeat = {
                    "system": msg.get_srcSystem(),
                    "autopilot": msg.autopilot,
                    "base_mode": msg.base_mode,
                    "custom_mode": msg.custom_mode,
                }
                if first:
                    self._event(f"autopilot heartbeat from system {msg.get_srcSystem()}")
        elif kind == "ATTITUDE":
            self._last_attitude = (msg.roll, msg.pitch, msg.yaw)
            self._roll_pitch = (msg.roll, msg.pitch)
            try:
                sample = AttitudeSample(msg.time_boot_ms / 1000.0, msg.roll, msg.pitch, msg.yaw)
            except ValueError:
                return  # NaN or out of range: an autopilot without an attitude estimate yet
            self.n_attitude_received += 1
            self._for_station.append(("attitude", sample, now_s))
        elif kind == "LOCAL_POSITION_NED" and self._last_attitude is not None:
            roll, pitch, yaw = self._last_attitude
            self._attitudes.add(
                now_s, lt.VehicleAttitude(roll, pitch, yaw, np.array([msg.x, msg.y, msg.z]))
            )
        elif kind == "DISTANCE_SENSOR":
            if msg.orientation != mavutil.mavlink.MAV_SENSOR_ROTATION_PITCH_270:
                return  # not looking down: not a height
            self.n_range_received += 1
            sample = RangeSample(
                msg.time_boot_ms / 1000.0,
                msg.current_distance / 100.0,
                msg.min_distance / 100.0,
                msg.max_distance / 100.0,
            )
            self._for_station.append(("range", sample, now_s))
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            with self._lock:
                self._conn.mav.timesync_send(int(now_s * 1e9), msg.ts1)
        elif kind == "TIMESYNC":
            # An answer (to ours, if ts1 is one of our stamps: the tracker checks).
            self._for_station.append(("timesync", (msg.ts1 / 1e9, msg.tc1 / 1e9), now_s))

    def _run(self) -> None:
        while not self._stop.is_set():
            now = self._clock()
            try:
                while True:
                    msg = self._conn.recv_match(blocking=False)
                    if msg is None:
                        break
                    if msg.get_type() != "BAD_DATA":
                        self._liveness.note(msg, now)
                        self._handle(msg, now)
                with self._lock:
                    if now - self._last_heartbeat_s >= self.heartbeat_period_s:
                        self._send_heartbeat_locked()
                    if not self._attitude_requested and self._autopilot_heartbeat is not None:
                        self._request_attitude_locked()
                    if (
                        self.autopilot == "px4"
                        and self.control == "landing-target"
                        and not self._telemetry_requested
                        and self._autopilot_heartbeat is not None
                    ):
                        self._request_telemetry_locked()
                    if self._setpoint is not None:
                        if now - self._setpoint_t_s > self.command_timeout_s and not (
                            self._setpoint.is_hover
                        ):
                            # Perception went quiet: never keep flying an old command.
                            self._setpoint = lt.hover_setpoint(self.autopilot)
                            self.stats.events.append(
                                f"no command for {self.command_timeout_s:.2f} s: hover"
                            )
                        if now - self._last_setpoint_sent_s >= self.setpoint_period_s:
                            self._send_setpoint_locked(self._setpoint)
            except OSError as exc:
                # udpout to a closed port gives ECONNREFUSED on some systems: keep going.
                log.debug("MAVLink I/O error: %s", exc)
            self._stop.wait(0.005)
