"""The simulated autopilot's telemetry: MAVLink-like ATTITUDE and TIMESYNC, world side.

What a flight controller sends a companion computer, as the station gets it:

* ``AttitudeMessage`` at ``rate_hz`` (MAVLink ATTITUDE): roll, pitch, yaw of
  body FRD in NED (rad), with the estimator's error (a constant bias per
  flight plus white noise), stamped ``time_boot_ms`` in the **autopilot's**
  clock (its boot time: an offset from station time, and a drift);
* ``TimesyncMessage`` (MAVLink TIMESYNC): the answer to the station's
  request, ``tc1_ns`` = the autopilot's time when it got the request,
  ``ts1_ns`` = the station's own stamp echoed back;
* ``DistanceSensorMessage`` (MAVLink DISTANCE_SENSOR) from a downward
  rangefinder (``dynmarker.sim.rangefinder``): the height report, with its
  own rate, lag, noise and scale error, on the same link.

Every message carries ``t_arrival_s`` (station time): sent time plus the
link's latency and jitter, in order. The driver delivers each at its arrival;
the station then sees only the message fields and its own arrival time (never
the offset, drift, bias or latency here). ``true_R_world_body`` is the
scorer's truth; it never reaches the station.

Frames: world ENU / body FLU in the simulator (``dynmarker.sim.vehicle``);
MAVLink's NED / FRD on the wire: roll keeps its sign, pitch flips, yaw is
measured from north (world y) clockwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dynmarker.sim.rangefinder import (
    ORIENTATION_DOWN,
    DistanceSensorMessage,
    Rangefinder,
    RangefinderParams,
)


@dataclass(frozen=True)
class TelemetryParams:
    """The autopilot's telemetry link; angles in degrees, times in seconds."""

    rate_hz: float = 50.0
    latency_s: float = 0.010
    jitter_s: float = 0.004  # half-normal extra latency
    noise_deg: float = 0.05  # white noise on roll and pitch (an EKF's short-term error)
    bias_std_deg: float = 0.2  # per-flight constant error (estimator + mount misalignment)
    #: Autopilot clock = station time * (1 + drift) + offset; None: drawn per seed.
    clock_offset_s: float | None = None
    drift_ppm: float | None = None
    #: No telemetry from this station time on (a dead link, for the fallback tests).
    stop_after_s: float | None = None
    #: The autopilot does not answer TIMESYNC (the station maps clocks by arrival).
    answer_timesync: bool = True
    #: The downward rangefinder's DISTANCE_SENSOR on the same link (None: no height report).
    rangefinder: RangefinderParams | None = field(default_factory=RangefinderParams)

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        for name in ("latency_s", "jitter_s", "noise_deg", "bias_std_deg"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class AttitudeMessage:
    """MAVLink ATTITUDE as received: autopilot ms, FRD-in-NED angles (rad), station arrival."""

    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    t_arrival_s: float


@dataclass(frozen=True)
class TimesyncMessage:
    """MAVLink TIMESYNC answer: tc1 = autopilot ns, ts1 = the station's stamp echoed."""

    tc1_ns: int
    ts1_ns: int
    t_arrival_s: float


def mavlink_angles(R_world_body: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) of body FRD in NED from the simulator's R_world_body (ENU/FLU)."""
    R = np.asarray(R_world_body, dtype=np.float64)
    R_ned_enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    R_ned_frd = R_ned_enu @ R @ np.diag([1.0, -1.0, -1.0])
    roll = math.atan2(R_ned_frd[2, 1], R_ned_frd[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, R_ned_frd[2, 0])))
    yaw = math.atan2(R_ned_frd[1, 0], R_ned_frd[0, 0])
    return roll, pitch, yaw


class AutopilotTelemetry:
    """Samples the vehicle's attitude at ``rate_hz`` and answers TIMESYNC, with a link between.

    ``on_physics(t_s, vehicle)`` (station time, after each physics step)
    returns the messages sent at that step; ``timesync_request(ts1_s, t_s)``
    returns the answer. The driver delivers each at ``t_arrival_s``.
    """

    def __init__(self, params: TelemetryParams | None = None, seed: int = 0) -> None:
        self.params = p = params or TelemetryParams()
        rng = np.random.default_rng([seed, 0x7E1E])
        self._rng = rng
        self.clock_offset_s = (
            p.clock_offset_s if p.clock_offset_s is not None else float(rng.uniform(5.0, 900.0))
        )
        drift = p.drift_ppm if p.drift_ppm is not None else float(rng.normal(0.0, 30.0))
        self.drift = drift * 1e-6
        b = math.radians(p.bias_std_deg)
        self.bias_roll_rad, self.bias_pitch_rad = (float(x) * b for x in rng.standard_normal(2))
        self._noise_rad = math.radians(p.noise_deg)
        self._period_s = 1.0 / p.rate_hz
        self._next_s: float | None = None
        self._last_arrival_s = -math.inf
        self.n_sent = 0
        self.n_timesync_answers = 0
        # Its own random stream: adding it never changes the attitude a seed gives.
        self.rangefinder = Rangefinder(p.rangefinder, seed) if p.rangefinder else None
        self._t_prev_s: float | None = None

    def autopilot_time_s(self, t_station_s: float) -> float:
        """Truth: the autopilot's clock at a station time."""
        return t_station_s * (1.0 + self.drift) + self.clock_offset_s

    def _arrival(self, t_sent_s: float, rng=None) -> float:
        p = self.params
        rng = self._rng if rng is None else rng
        extra = abs(float(rng.normal(0.0, p.jitter_s))) if p.jitter_s > 0 else 0.0
        t = max(t_sent_s + p.latency_s + extra, self._last_arrival_s)  # one ordered link
        self._last_arrival_s = t
        return t

    def _alive(self, t_s: float) -> bool:
        stop = self.params.stop_after_s
        return stop is None or t_s < stop

    def on_physics(self, t_s: float, vehicle) -> list[AttitudeMessage | DistanceSensorMessage]:
        out: list = []
        rf = self.rangefinder
        if rf is not None:
            rf.step(0.0 if self._t_prev_s is None else t_s - self._t_prev_s, vehicle)
            self._t_prev_s = t_s
            if rf.due(t_s) and self._alive(t_s) and not getattr(vehicle, "landed", False):
                cm, lo_cm, hi_cm = rf.reading_cm(vehicle)
                out.append(
                    DistanceSensorMessage(
                        time_boot_ms=int(math.floor(self.autopilot_time_s(t_s) * 1000.0)),
                        current_distance_cm=cm,
                        min_distance_cm=lo_cm,
                        max_distance_cm=hi_cm,
                        orientation=ORIENTATION_DOWN,
                        t_arrival_s=self._arrival(t_s, rf.rng),
                    )
                )
        return out + self._attitude(t_s, vehicle)

    def _attitude(self, t_s: float, vehicle) -> list[AttitudeMessage]:
        if self._next_s is None:
            self._next_s = t_s
        if t_s + 1e-12 < self._next_s:
            return []
        self._next_s += self._period_s
        if self._next_s <= t_s:  # a late tick (real time): no burst of stale samples
            self._next_s = t_s + self._period_s
        if not self._alive(t_s) or getattr(vehicle, "landed", False):
            return []
        b = vehicle.body
        # = mavlink_angles(vehicle.R_world_body), without building the matrix (50 Hz).
        roll, pitch, yaw = b.roll, -b.pitch, math.remainder(math.pi / 2 - b.yaw, 2 * math.pi)
        n = self._rng.standard_normal(2).tolist() if self._noise_rad > 0 else (0.0, 0.0)
        self.n_sent += 1
        return [
            AttitudeMessage(
                time_boot_ms=int(math.floor(self.autopilot_time_s(t_s) * 1000.0)),
                roll_rad=roll + self.bias_roll_rad + self._noise_rad * n[0],
                pitch_rad=pitch + self.bias_pitch_rad + self._noise_rad * n[1],
                yaw_rad=yaw,
                t_arrival_s=self._arrival(t_s),
            )
        ]

    def timesync_request(self, ts1_s: float, t_s: float) -> list[TimesyncMessage]:
        """The station sent TIMESYNC(tc1=0, ts1) at station time ``t_s``: the answer, if any."""
        if not (self.params.answer_timesync and self._alive(t_s)):
            return []
        p = self.params
        up = p.latency_s + (abs(float(self._rng.normal(0.0, p.jitter_s))) if p.jitter_s else 0.0)
        t_at_autopilot = t_s + up
        self.n_timesync_answers += 1
        return [
            TimesyncMessage(
                tc1_ns=int(round(self.autopilot_time_s(t_at_autopilot) * 1e9)),
                ts1_ns=int(round(ts1_s * 1e9)),
                t_arrival_s=self._arrival(t_at_autopilot),
            )
        ]
