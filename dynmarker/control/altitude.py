"""The vehicle's height above the ground at a frame's capture time, from the autopilot's report.

Pure (no clock, no I/O): every time is an argument.

The autopilot forwards its downward rangefinder (MAVLink DISTANCE_SENSOR,
orientation down: ``current_distance`` in cm along the sensor axis, valid
only inside ``[min_distance, max_distance]``), stamped in *its* clock. The
station maps that clock with the attitude's ``AutopilotClock`` (one clock
per autopilot), keeps recent readings and answers, for a capture time, the
slant range there (interpolated between two readings at most ``max_gap_s``
apart, or the newest held for ``max_hold_s``), which the caller turns into a
height with the attitude at that time (``height_from_range``).

What must never happen is a descent on a height that is not there: no
reading yet, the sensor silent (stale), a reading outside its range (no
return: nothing is known), a non-finite one. ``HeightLookup.status`` says
which; only ``ok`` gives a height. Every refused reading is counted.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Literal

from dynmarker.control.attitude import AutopilotClock

HeightStatus = Literal["ok", "stale", "missing", "out_of_range"]


@dataclass(frozen=True)
class RangeSample:
    """One DISTANCE_SENSOR reading: autopilot time (s), range along the sensor axis and
    the sensor's valid range, m."""

    t_autopilot_s: float
    range_m: float
    min_m: float
    max_m: float

    @property
    def valid(self) -> bool:
        return (
            math.isfinite(self.range_m)
            and math.isfinite(self.t_autopilot_s)
            and self.min_m <= self.range_m <= self.max_m
        )


@dataclass(frozen=True)
class HeightConfig:
    """How far the station trusts the height report, s."""

    #: Interpolate only between readings at most this far apart (20 Hz: 0.05 s).
    max_gap_s: float = 0.25
    #: Past the newest reading, hold it for at most this long; later: stale.
    max_hold_s: float = 0.25
    keep_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("max_gap_s", "max_hold_s", "keep_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")


@dataclass(frozen=True)
class HeightLookup:
    """The slant range at one station time, or why there is none (``range_m`` None)."""

    status: HeightStatus
    range_m: float | None = None
    age_s: float | None = None

    @property
    def usable(self) -> bool:
        return self.status == "ok"


def height_from_range(range_m: float, roll_rad: float, pitch_rad: float) -> float:
    """The sensor's height over flat ground from its slant range and the body's tilt."""
    return range_m * math.cos(roll_rad) * math.cos(pitch_rad)


class HeightTracker:
    """Recent rangefinder readings; ``lookup(t_station_s)`` gives the range at that time."""

    def __init__(self, clock: AutopilotClock, config: HeightConfig | None = None) -> None:
        self.clock = clock
        self.config = config or HeightConfig()
        # (autopilot time, range or None for an invalid reading), increasing in time:
        # an invalid reading is kept so that it ends what the last good one said.
        self._t: list[float] = []
        self._r: list[float | None] = []
        self.n_samples = 0
        self.n_invalid = 0
        self.n_out_of_order = 0

    def on_sample(self, sample: RangeSample, t_arrival_s: float) -> None:
        """A reading arrived at station time ``t_arrival_s``."""
        t = sample.t_autopilot_s
        if not math.isfinite(t):
            self.n_invalid += 1
            return
        self.clock.on_arrival(t, t_arrival_s)
        if self._t and t <= self._t[-1]:
            self.n_out_of_order += 1
            return
        self.n_samples += 1
        if not sample.valid:
            self.n_invalid += 1
        self._t.append(t)
        self._r.append(sample.range_m if sample.valid else None)
        if len(self._t) > 64 and self._t[0] < t - self.config.keep_s:
            cut = bisect_right(self._t, t - self.config.keep_s)
            del self._t[:cut], self._r[:cut]

    def lookup(self, t_station_s: float) -> HeightLookup:
        t = self.clock.to_autopilot_s(t_station_s)
        if t is None or not self._t:
            return HeightLookup("missing")
        cfg = self.config
        i = bisect_right(self._t, t)
        if i == 0:
            return HeightLookup("missing", age_s=self._t[0] - t)
        if i == len(self._t):
            age = t - self._t[-1]
            r = self._r[-1]
            if r is None:
                return HeightLookup("out_of_range", age_s=age)
            if age > cfg.max_hold_s:
                return HeightLookup("stale", age_s=age)
            return HeightLookup("ok", r, age)
        t0, t1 = self._t[i - 1], self._t[i]
        r0, r1 = self._r[i - 1], self._r[i]
        age = min(t - t0, t1 - t)
        if r0 is None or r1 is None:
            return HeightLookup("out_of_range", age_s=age)
        if t1 - t0 > cfg.max_gap_s:
            return HeightLookup("stale", age_s=age)
        f = (t - t0) / (t1 - t0)
        return HeightLookup("ok", r0 + f * (r1 - r0), 0.0)
