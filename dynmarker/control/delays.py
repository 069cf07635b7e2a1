"""Bounds on the paper's delays (section II.E), which its two waiting rules rely on.

All in seconds, station time:

* d_ms = tb − t0: command sent → config on screen,
* d_mu = tc − t0: command sent → displayed-ack received,
* d_ack = tc − tb: on screen → displayed-ack received,
* d_cp: frame captured → pose ready (video transmission + pose). The paper's
  d_cp also holds the frame-grab wait d_frame; the waiting rules add it where
  the paper does.

The paper's rules are only as safe as these bounds. ``widened`` lets a
timeline grow them with every measured change, so a live sample outside the
configured prior makes the next waits longer, never shorter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class DelayBounds:
    """Lower / upper bounds of d_ms, d_mu, d_ack and d_cp, seconds."""

    d_ms_lo_s: float = 0.010
    d_ms_hi_s: float = 0.060
    d_mu_hi_s: float = 0.080
    d_ack_lo_s: float = 0.002
    d_ack_hi_s: float = 0.020
    d_cp_lo_s: float = 0.090
    d_cp_hi_s: float = 0.130

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        for lo, hi in (
            ("d_ms_lo_s", "d_ms_hi_s"),
            ("d_ack_lo_s", "d_ack_hi_s"),
            ("d_cp_lo_s", "d_cp_hi_s"),
        ):
            if getattr(self, lo) > getattr(self, hi):
                raise ValueError(f"{lo} ({getattr(self, lo)}) exceeds {hi} ({getattr(self, hi)})")

    def paper_safe_wait_s(self, frame_period_s: float, d_fu_s: float = 0.0) -> float:
        """d_wait = max(d_cl, d_mu) with d_cl = d_ms + d_frame + d_cp at their upper bounds
        (and never before the detector holds the new model, d_fu)."""
        d_cl_hi = self.d_ms_hi_s + frame_period_s + self.d_cp_hi_s
        return max(d_cl_hi, self.d_mu_hi_s, d_fu_s)

    def optimised_spread_s(self) -> float:
        """How far the first new-marker pose can move once tc is known: the spread of
        d_ack plus the spread of d_cp. The paper's optimised rule (d_wait = d_fu +
        d_safety) is safe only while this is ≤ d_fu + d_safety."""
        return (self.d_ack_hi_s - self.d_ack_lo_s) + (self.d_cp_hi_s - self.d_cp_lo_s)

    def widened(
        self,
        d_ms_s: float | None = None,
        d_mu_s: float | None = None,
        d_ack_s: float | None = None,
    ) -> DelayBounds:
        """These bounds grown to include one change's measured delays (None: not measured)."""
        out = self
        if d_ms_s is not None and math.isfinite(d_ms_s):
            out = replace(
                out,
                d_ms_lo_s=max(0.0, min(out.d_ms_lo_s, d_ms_s)),
                d_ms_hi_s=max(out.d_ms_hi_s, d_ms_s),
            )
        if d_mu_s is not None and math.isfinite(d_mu_s):
            out = replace(out, d_mu_hi_s=max(out.d_mu_hi_s, d_mu_s))
        if d_ack_s is not None and math.isfinite(d_ack_s):
            out = replace(
                out,
                d_ack_lo_s=max(0.0, min(out.d_ack_lo_s, d_ack_s)),
                d_ack_hi_s=max(out.d_ack_hi_s, d_ack_s),
            )
        return out


def timeline_margin_s(
    capture_time_error_s: float, clock_sync_error_s: float, panel_response_s: float = 0.0
) -> float:
    """The timeline mode's margin around each presented time tb, seconds.

    A frame's capture time is known to ± ``capture_time_error_s`` (the jitter of
    the video latency it was computed with), tb to ± ``clock_sync_error_s`` (half
    the round trip of the best clock-sync sample), and the panel needs
    ``panel_response_s`` to settle; the margin is their sum, so a frame outside
    [tb − margin, tb + margin] certainly shows one config.
    """
    for name, v in (
        ("capture_time_error_s", capture_time_error_s),
        ("clock_sync_error_s", clock_sync_error_s),
        ("panel_response_s", panel_response_s),
    ):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {v}")
    return capture_time_error_s + clock_sync_error_s + panel_response_s
