"""The vehicle's attitude at a frame's capture time, and the frame's pose levelled with it.

Pure (no clock, no I/O): ``now`` and every time is an argument.

An autopilot streams its attitude (MAVLink ATTITUDE: roll, pitch, yaw of body
FRD in NED, stamped ``time_boot_ms`` in the *autopilot's* clock) at some rate
with some latency. To use it for a camera frame the station must

1. map the autopilot's clock to station time (``AutopilotClock``): from
   TIMESYNC exchanges (station sends ``ts1`` = its time, the autopilot answers
   ``tc1`` = its time; the minimum-round-trip filter of
   ``dynmarker.protocol.clock``), or, with no TIMESYNC answer, from arrival
   times (autopilot time + the smallest arrival delay seen: late by the
   link's minimum latency, a few ms);
2. keep recent samples (``AttitudeTracker``) and interpolate them at the
   frame's capture time (linear in roll and pitch, shortest way in yaw: at
   50 Hz and tilts under 30 deg this is within 1e-4 rad of a slerp);
3. level the pose (``level_T_cam_marker``): the marker seen from the camera
   the vehicle would have if its body were level, ``T_lcam_marker =
   T_body_cam^-1 @ T_level_body @ T_body_cam @ T_cam_marker`` (rotated about
   the body origin). The landing logic then keeps only its yaw and
   translation, as for a level camera.

When no sample brackets the capture time (none yet, telemetry stopped, the
clock not mapped) the lookup says so: ``AttitudeLookup.status`` is
``missing`` or ``stale`` and the caller falls back (see
``dynmarker.station.pipeline``: the descent is held; an ArUco board levels
with its own normal meanwhile, WhyCon is taken as level).

Frames: NED / body FRD for the MAVLink angles; body FLU, camera (OpenCV),
marker as in ``dynmarker.station.pipeline``. ``R_FLU_FRD = diag(1, -1, -1)``
turns one into the other (roll keeps its sign, pitch changes it).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from dynmarker.protocol.clock import ClockOffsetEstimator

AttitudeStatus = Literal["ok", "held", "stale", "missing"]

#: Body FRD <-> FLU (and NED-heading <-> level FLU): a half turn about x.
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class AttitudeSample:
    """One ATTITUDE message: autopilot time (s) and body FRD in NED, ZYX Euler, rad."""

    t_autopilot_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float

    def __post_init__(self) -> None:
        vals = (self.t_autopilot_s, self.roll_rad, self.pitch_rad, self.yaw_rad)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"attitude sample must be finite, got {self!r}")
        if abs(self.roll_rad) > math.pi or abs(self.pitch_rad) > math.pi / 2:
            raise ValueError(f"roll/pitch out of range: {self!r}")


@dataclass(frozen=True)
class AttitudeLookup:
    """The attitude at one station time, or why there is none.

    ``age_s``: how far the nearest sample is from the time asked (0 when
    interpolated between two).
    """

    status: AttitudeStatus
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    age_s: float | None = None
    clock_source: str | None = None

    @property
    def usable(self) -> bool:
        return self.status in ("ok", "held")

    @property
    def tilt_deg(self) -> float:
        c = math.cos(self.roll_rad) * math.cos(self.pitch_rad)
        return math.degrees(math.acos(max(-1.0, min(1.0, c))))

    @property
    def R_level_body_flu(self) -> np.ndarray:
        """The body (FLU) in the level frame with the body's heading, (3, 3)."""
        return R_level_body_flu(self.roll_rad, self.pitch_rad)


def R_level_body_frd(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Ry(pitch) @ Rx(roll): body FRD in the NED frame turned to the body's heading, (3, 3)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])


def R_level_body_flu(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """The same tilt with both frames in FLU (level frame z up), (3, 3)."""
    return R_FLU_FRD @ R_level_body_frd(roll_rad, pitch_rad) @ R_FLU_FRD


def level_T_cam_marker(
    T_cam_marker: np.ndarray, R_level_body: np.ndarray, T_body_cam: np.ndarray
) -> np.ndarray:
    """The marker seen from the levelled camera: T_lcam_marker, (4, 4).

    ``R_level_body`` (3, 3): the body's tilt (FLU, level frame with the body's
    heading); ``T_body_cam`` (4, 4): the mount. The levelled camera is the
    camera of the same body at the same place and heading with no roll or
    pitch; for a level marker its rotation is then a pure yaw.
    """
    T = np.asarray(T_cam_marker, dtype=np.float64)
    M = np.asarray(T_body_cam, dtype=np.float64)
    R = np.asarray(R_level_body, dtype=np.float64)
    if T.shape != (4, 4) or M.shape != (4, 4) or R.shape != (3, 3):
        raise ValueError(
            f"expected T_cam_marker (4, 4), R_level_body (3, 3), T_body_cam (4, 4);"
            f" got {T.shape}, {R.shape}, {M.shape}"
        )
    R_bc, t_bc = M[:3, :3], M[:3, 3]
    # inv(M) @ [R 0; 0 1] @ M = [R_bc' R R_bc, R_bc' (R t_bc - t_bc)]
    R_l = R_bc.T @ R @ R_bc
    t_l = R_bc.T @ (R @ t_bc - t_bc)
    out = np.eye(4)
    out[:3, :3] = R_l @ T[:3, :3]
    out[:3, 3] = R_l @ T[:3, 3] + t_l
    return out


def R_level_body_from_marker(R_cam_marker: np.ndarray, R_body_cam: np.ndarray) -> np.ndarray:
    """The body's tilt as the marker's own normal gives it, FLU, (3, 3).

    For a marker lying level (its z axis straight down, into the ground: the
    screen face up) the marker's z axis seen in the body is the body's "down",
    ``(sin p, -cos p sin r, -cos p cos r)`` for FLU roll r and pitch p (ZYX, as
    the autopilot's attitude). Only as good as the pose's normal: used when
    telemetry is missing, with a 6-DoF ArUco board.
    """
    R = np.asarray(R_cam_marker, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"R_cam_marker must be (3, 3), got {R.shape}")
    n = np.asarray(R_body_cam, dtype=np.float64) @ R[:, 2]  # marker z in the body
    n = n / np.linalg.norm(n)
    if n[2] >= 0:
        raise ValueError("the marker's normal points up in the body: not a screen below")
    pitch_flu = math.asin(max(-1.0, min(1.0, float(n[0]))))
    roll_flu = math.atan2(-float(n[1]), -float(n[2]))
    # FLU roll = FRD roll, FLU pitch = -FRD pitch.
    return R_level_body_flu(roll_flu, -pitch_flu)


class AutopilotClock:
    """Autopilot time -> station time, from TIMESYNC exchanges or else arrival times.

    ``timesync_due(now_s)`` says when to send a request (its ``ts1`` is the
    station time it was sent); ``on_timesync(ts1_station_s, tc1_autopilot_s,
    now_s)`` takes the answer. With at least one answer the exchange filter
    maps the clocks; before that, arrivals do (biased late by the link's
    minimum latency).
    """

    def __init__(
        self,
        *,
        request_period_s: float = 1.0,
        fast_requests: int = 5,
        window: int = 16,
        arrival_window: int = 250,
        jump_tolerance_s: float = 0.005,
    ) -> None:
        if not request_period_s > 0:
            raise ValueError(f"request_period_s must be > 0, got {request_period_s}")
        self.request_period_s = request_period_s
        self._fast_left = fast_requests  # the first few go out quickly: sync within 0.5 s
        self._exchanges = ClockOffsetEstimator(window=window, jump_tolerance_s=jump_tolerance_s)
        self._arrival_deltas: deque[float] = deque(maxlen=arrival_window)
        self._next_request_s: float | None = None
        self._pending: set[float] = set()
        self.n_timesync_answers = 0

    def timesync_due(self, now_s: float) -> bool:
        """True when a TIMESYNC request should go out now (the caller sends it, with ts1 = now)."""
        if self._next_request_s is not None and now_s < self._next_request_s:
            return False
        period = self.request_period_s
        if self._fast_left > 0:
            self._fast_left -= 1
            period = min(period, 0.1)
        self._next_request_s = now_s + period
        self._pending.add(now_s)
        while len(self._pending) > 32:
            self._pending.discard(min(self._pending))
        return True

    def on_timesync(self, ts1_station_s: float, tc1_autopilot_s: float, now_s: float) -> bool:
        """An answer to our request sent at ``ts1_station_s``. False: not ours, ignored."""
        match = next((t for t in self._pending if abs(t - ts1_station_s) < 1e-6), None)
        if match is None or not math.isfinite(tc1_autopilot_s):
            return False
        self._pending.discard(match)
        # The autopilot stamps once: t2 = t3 = tc1.
        if self._exchanges.add_sample(match, tc1_autopilot_s, tc1_autopilot_s, now_s) is None:
            return False
        self.n_timesync_answers += 1
        return True

    def on_arrival(self, t_autopilot_s: float, t_arrival_s: float) -> None:
        self._arrival_deltas.append(t_arrival_s - t_autopilot_s)

    @property
    def source(self) -> str | None:
        if self._exchanges.synced:
            return "timesync"
        if self._arrival_deltas:
            return "arrival"
        return None

    @property
    def offset_s(self) -> float | None:
        """Autopilot clock minus station clock, s (None: not mapped yet)."""
        if self._exchanges.synced:
            return self._exchanges.offset_s
        if self._arrival_deltas:
            return -min(self._arrival_deltas)
        return None

    def to_station_s(self, t_autopilot_s: float) -> float | None:
        off = self.offset_s
        return None if off is None else t_autopilot_s - off

    def to_autopilot_s(self, t_station_s: float) -> float | None:
        off = self.offset_s
        return None if off is None else t_station_s + off


@dataclass(frozen=True)
class AttitudeConfig:
    """How far the station trusts telemetry, s."""

    #: Interpolate only between samples at most this far apart (50 Hz: 0.02 s).
    max_gap_s: float = 0.1
    #: Past the newest sample, hold it for at most this long; later: stale.
    max_hold_s: float = 0.05
    #: Samples kept this long (a frame processed late still finds its attitude).
    keep_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("max_gap_s", "max_hold_s", "keep_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


class AttitudeTracker:
    """Recent attitude samples and the clock mapping; ``lookup(t_station_s)`` interpolates."""

    def __init__(self, config: AttitudeConfig | None = None, clock: AutopilotClock | None = None):
        self.config = config or AttitudeConfig()
        self.clock = clock or AutopilotClock()
        self._t: list[float] = []  # autopilot times, increasing
        self._s: list[AttitudeSample] = []
        self.n_samples = 0
        self.n_out_of_order = 0

    def on_sample(self, sample: AttitudeSample, t_arrival_s: float) -> None:
        """A sample arrived at station time ``t_arrival_s``."""
        self.clock.on_arrival(sample.t_autopilot_s, t_arrival_s)
        t = sample.t_autopilot_s
        if self._t and t <= self._t[-1]:
            # A duplicate or a reordered packet: the stream is ordered by its own stamps.
            self.n_out_of_order += 1
            return
        self._t.append(t)
        self._s.append(sample)
        self.n_samples += 1
        if len(self._t) > 64 and self._t[0] < t - self.config.keep_s:
            cut = bisect_right(self._t, t - self.config.keep_s)
            del self._t[:cut], self._s[:cut]

    def lookup(self, t_station_s: float) -> AttitudeLookup:
        """The attitude at station time ``t_station_s`` (a frame's capture time)."""
        src = self.clock.source
        t = self.clock.to_autopilot_s(t_station_s)
        if t is None or not self._t:
            return AttitudeLookup("missing", clock_source=src)
        cfg = self.config
        i = bisect_right(self._t, t)
        if i == 0:
            return AttitudeLookup("missing", age_s=self._t[0] - t, clock_source=src)
        if i == len(self._t):
            s = self._s[-1]
            age = t - self._t[-1]
            status: AttitudeStatus = "held" if age <= cfg.max_hold_s else "stale"
            return AttitudeLookup(status, s.roll_rad, s.pitch_rad, s.yaw_rad, age, src)
        t0, t1 = self._t[i - 1], self._t[i]
        a, b = self._s[i - 1], self._s[i]
        if t1 - t0 > cfg.max_gap_s:
            age = min(t - t0, t1 - t)
            return AttitudeLookup("stale", a.roll_rad, a.pitch_rad, a.yaw_rad, age, src)
        return interpolate(a, b, t, src)


def interpolate(a: AttitudeSample, b: AttitudeSample, t_s: float, src=None) -> AttitudeLookup:
    """Between two samples (autopilot time ``t_s``): linear in roll and pitch, yaw the short way."""
    span = b.t_autopilot_s - a.t_autopilot_s
    if not span > 0:
        raise ValueError(f"samples must be in time order, got {a.t_autopilot_s}, {b.t_autopilot_s}")
    f = (t_s - a.t_autopilot_s) / span
    dyaw = math.remainder(b.yaw_rad - a.yaw_rad, 2 * math.pi)
    return AttitudeLookup(
        "ok",
        a.roll_rad + f * (b.roll_rad - a.roll_rad),
        a.pitch_rad + f * (b.pitch_rad - a.pitch_rad),
        math.remainder(a.yaw_rad + f * dyaw, 2 * math.pi),
        0.0,
        src,
    )
