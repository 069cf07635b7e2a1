"""The simulated autopilot's height report: a downward rangefinder as MAVLink DISTANCE_SENSOR.

What a flight controller forwards to a companion computer from a downward
rangefinder (orientation ``MAV_SENSOR_ROTATION_PITCH_270``), as the station
gets it: ``current_distance`` in whole centimetres along the sensor's axis
(so a tilted vehicle reads the slant range, ``h / cos(tilt)`` over flat
ground), ``min_distance`` / ``max_distance`` its valid range (a reading
outside it means "nothing measured"), stamped ``time_boot_ms`` in the
autopilot's clock, at ``rate_hz``.

The reading is the truth through the sensor: a first-order lag
(``lag_s``, the sensor's own filtering), a per-flight scale error (the
speed-of-sound / calibration error, ``scale_bias_std``), white noise
(``noise_m + noise_frac · range``) and centimetre quantisation. ``scale``
and ``stop_after_s`` make it wrong or silent on purpose (the station must
then hold, never descend on it). The sensor sits at the body origin (the
feet), so on the ground it reads 0 (below ``min_distance``: invalid).

The true height never crosses over: only the message fields and the arrival
time do (``dynmarker.station.sim_telemetry``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: MAV_SENSOR_ROTATION_PITCH_270: the sensor looks down.
ORIENTATION_DOWN = 25
#: MAV_DISTANCE_SENSOR_LASER.
SENSOR_TYPE_LASER = 0


@dataclass(frozen=True)
class RangefinderParams:
    """A lidar-like downward rangefinder; metres, seconds, Hz."""

    rate_hz: float = 20.0
    lag_s: float = 0.05
    noise_m: float = 0.01
    noise_frac: float = 0.005
    #: Per-flight scale error, std of the factor - 1 (a 1 % calibration error).
    scale_bias_std: float = 0.01
    min_m: float = 0.1
    max_m: float = 40.0
    #: A faulty sensor: every reading times this (1: a good one).
    scale: float = 1.0
    #: No reading from this station time on (a dead sensor, for the hold tests).
    stop_after_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("rate_hz", "max_m", "scale"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v}")
        for name in ("lag_s", "noise_m", "noise_frac", "scale_bias_std", "min_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        if self.min_m >= self.max_m:
            raise ValueError(f"min_m ({self.min_m}) must be below max_m ({self.max_m})")


@dataclass(frozen=True)
class DistanceSensorMessage:
    """MAVLink DISTANCE_SENSOR as received: autopilot ms, centimetres, station arrival."""

    time_boot_ms: int
    current_distance_cm: int
    min_distance_cm: int
    max_distance_cm: int
    orientation: int
    t_arrival_s: float


class Rangefinder:
    """The sensor: ``step(dt_s, vehicle)`` every physics step (the lag filter), and
    ``sample(t_s, vehicle)`` when a reading is due (None otherwise)."""

    def __init__(self, params: RangefinderParams | None = None, seed: int = 0) -> None:
        self.params = p = params or RangefinderParams()
        self.rng = np.random.default_rng([seed, 0x4A6E])
        self.scale_error = 1.0 + float(self.rng.normal(0.0, p.scale_bias_std))
        self._filtered_m: float | None = None
        self._period_s = 1.0 / p.rate_hz
        self._next_s: float | None = None
        self.n_sent = 0
        # Readings outside [min, max] (the station must count them invalid), and those
        # of them sent with the true range well inside it (a sensor fault, or noise).
        self.n_out_of_range = 0
        self.n_out_of_range_aloft = 0

    def _true_range_m(self, vehicle) -> float:
        b = vehicle.body
        cos_tilt = math.cos(b.roll) * math.cos(b.pitch)
        return max(b.pz, 0.0) / max(cos_tilt, 0.1)

    def step(self, dt_s: float, vehicle) -> None:
        r = self._true_range_m(vehicle)
        lag = self.params.lag_s
        if self._filtered_m is None or lag <= 0:
            self._filtered_m = r
        else:
            self._filtered_m += (r - self._filtered_m) * (1.0 - math.exp(-dt_s / lag))

    def due(self, t_s: float) -> bool:
        if self._next_s is None:
            self._next_s = t_s
        if t_s + 1e-12 < self._next_s:
            return False
        self._next_s += self._period_s
        if self._next_s <= t_s:
            self._next_s = t_s + self._period_s
        stop = self.params.stop_after_s
        return stop is None or t_s < stop

    def reading_cm(self, vehicle) -> tuple[int, int, int]:
        """(current, min, max) distance in cm of one reading (max + 1: out of range)."""
        p = self.params
        if self._filtered_m is None:
            self.step(0.0, vehicle)
        r = self._filtered_m * self.scale_error * p.scale
        r += float(self.rng.normal(0.0, p.noise_m + p.noise_frac * r))
        lo_cm, hi_cm = int(round(100 * p.min_m)), int(round(100 * p.max_m))
        cm = int(round(100.0 * r))
        if cm > hi_cm:
            cm = hi_cm + 1  # the usual "no return" reading: above the range
        cm = max(cm, 0)
        self.n_sent += 1
        if not lo_cm <= cm <= hi_cm:
            self.n_out_of_range += 1
            if 2.0 * p.min_m <= self._true_range_m(vehicle) <= 0.9 * p.max_m:
                self.n_out_of_range_aloft += 1
        return cm, lo_cm, hi_cm
