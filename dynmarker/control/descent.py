"""The descent rate on intermittent fixes: how fast to come down on the estimate there is.

Far away a marker is found in a fraction of the frames (a WhyCon of 6 px at
10 m in one frame of ten); in between, the predictor carries the pose with the
commands flown and its covariance grows. Instead of requiring a continuous
track, the descent speed is *scheduled* by what the estimate is worth:

    v = v_nominal(h) · f_rate(fix rate) · f_sigma(σ_xy / r_accept)

* ``v_nominal(h) = clamp(h / time_to_contact_s, min_speed_mps, max_speed_mps)``:
  a constant time to contact, so the marker's image grows at the same rate
  at every height (the marker controller's size ladder and the detector's
  tracking window keep up) — fast high up, the old 0.25 m/s near the screen;
* ``f_rate``: 0 below ``min_fix_rate_hz``, 1 from ``full_fix_rate_hz`` on,
  linear between (fixes per second over the last ``rate_window_s``: 2 s, so one
  lone fix is 0.5 per second, not enough);
* ``f_sigma``: 1 while 2σ of the horizontal estimate is below
  ``sigma_full_frac`` of the acceptance radius, 0 from ``sigma_zero_frac`` of
  it on, linear between (``r_accept`` is the centring tolerance at that height:
  what "above the marker" means there).

And a hard bound: no descent at all on a newest fix older than
``max_fix_age_s(h) = max(fix_age_min_s, fix_age_per_m_s · h)`` (the predictor
is trusted longer high up, where a drift of some centimetres is nothing
against the acceptance radius; near the screen it is not). No fix for the
landing logic's ``lost_timeout_s`` is handled there (hold, then climb or
search: as PX4's ``PLD_BTOUT``), not here.

Pure: every input is an argument, nothing reads a clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class DescentSchedule:
    """Speeds in m/s, heights in m, rates in Hz, times in s."""

    time_to_contact_s: float = 10.0
    min_speed_mps: float = 0.25
    max_speed_mps: float = 1.0
    min_fix_rate_hz: float = 0.5
    full_fix_rate_hz: float = 6.0
    sigma_full_frac: float = 0.5
    sigma_zero_frac: float = 1.0
    fix_age_min_s: float = 0.35
    fix_age_per_m_s: float = 0.08
    rate_window_s: float = 2.0

    def __post_init__(self) -> None:
        for name in (
            "time_to_contact_s",
            "min_speed_mps",
            "max_speed_mps",
            "full_fix_rate_hz",
            "sigma_zero_frac",
            "fix_age_min_s",
            "rate_window_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v}")
        for name in ("min_fix_rate_hz", "sigma_full_frac", "fix_age_per_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        if self.min_speed_mps > self.max_speed_mps:
            raise ValueError(
                f"min_speed_mps ({self.min_speed_mps}) must not exceed "
                f"max_speed_mps ({self.max_speed_mps})"
            )
        if self.min_fix_rate_hz >= self.full_fix_rate_hz:
            raise ValueError("min_fix_rate_hz must be below full_fix_rate_hz")
        if self.sigma_full_frac >= self.sigma_zero_frac:
            raise ValueError("sigma_full_frac must be below sigma_zero_frac")

    def nominal_speed_mps(self, height_m: float) -> float:
        """The speed on a perfect estimate at ``height_m`` (constant time to contact)."""
        v = max(height_m, 0.0) / self.time_to_contact_s
        return min(self.max_speed_mps, max(self.min_speed_mps, v))

    def max_fix_age_s(self, height_m: float) -> float:
        """The oldest newest-fix the descent may rest on at ``height_m``."""
        return max(self.fix_age_min_s, self.fix_age_per_m_s * max(height_m, 0.0))

    def rate_factor(self, fix_rate_hz: float) -> float:
        lo, hi = self.min_fix_rate_hz, self.full_fix_rate_hz
        return _ramp(fix_rate_hz, lo, hi)

    def sigma_factor(self, sigma_xy_m: float, accept_radius_m: float) -> float:
        if accept_radius_m <= 0:
            return 0.0
        ratio = 2.0 * sigma_xy_m / accept_radius_m
        return 1.0 - _ramp(ratio, self.sigma_full_frac, self.sigma_zero_frac)

    def speed(
        self,
        *,
        height_m: float,
        fix_rate_hz: float,
        sigma_xy_m: float,
        accept_radius_m: float,
        fix_age_s: float,
    ) -> DescentRate:
        """The scheduled descent speed (>= 0, m/s) and why."""
        for name, v in (
            ("height_m", height_m),
            ("fix_rate_hz", fix_rate_hz),
            ("sigma_xy_m", sigma_xy_m),
            ("accept_radius_m", accept_radius_m),
            ("fix_age_s", fix_age_s),
        ):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        if fix_age_s > self.max_fix_age_s(height_m):
            return DescentRate(0.0, 0.0, 0.0, "newest fix too old")
        f_rate = self.rate_factor(fix_rate_hz)
        f_sigma = self.sigma_factor(sigma_xy_m, accept_radius_m)
        v = self.nominal_speed_mps(height_m) * f_rate * f_sigma
        if v <= 0.0:
            why = "too few fixes" if f_rate <= 0.0 else "estimate too uncertain"
            return DescentRate(0.0, f_rate, f_sigma, why)
        return DescentRate(v, f_rate, f_sigma, "descending")


@dataclass(frozen=True)
class DescentRate:
    speed_mps: float
    rate_factor: float
    sigma_factor: float
    reason: str


def _ramp(x: float, lo: float, hi: float) -> float:
    """0 at or below ``lo``, 1 at or above ``hi``, linear between."""
    if x <= lo:
        return 0.0
    if x >= hi:
        return 1.0
    return (x - lo) / (hi - lo)


class FixRate:
    """Fixes per second over a sliding window of capture times (s, station time)."""

    def __init__(self, window_s: float = 1.0) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise ValueError(f"window_s must be positive, got {window_s}")
        self.window_s = window_s
        self._t: deque[float] = deque()

    def on_fix(self, t_capture_s: float) -> None:
        if self._t and t_capture_s < self._t[-1]:
            return  # out of order: already counted a newer one
        self._t.append(float(t_capture_s))

    def rate_hz(self, now_s: float) -> float:
        while self._t and self._t[0] < now_s - self.window_s:
            self._t.popleft()
        return len(self._t) / self.window_s
