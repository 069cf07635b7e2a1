"""Search for the marker when nothing was acquired: climb, fly an expanding square, decide.

The landing starts with the marker out of view (the vehicle is off to the
side, or too low to see it). As PX4's precision landing in its "required"
mode does, the vehicle climbs (``climb_m``, at ``climb_speed_mps``) and flies a
search pattern; ArduPilot's ``PLND_STRICT`` and PX4's ``PLD_SRCH_TOUT`` say
what happens when the search times out, here ``SearchPolicy``:

* ``strict``: never land without the target — fly the pattern again and
  again (ArduPilot ``PLND_STRICT`` = 2 does not land without it);
* ``fallback``: after ``timeout_s`` a normal landing where the vehicle is
  (PX4's required mode after ``PLD_SRCH_TOUT``; ``PLND_STRICT`` = 0);
* ``abort``: after ``timeout_s`` stop and hold: the attempt is given up
  (the operator, or a return-to-launch, takes over).

The pattern is an expanding square centred on where the search began, legs
of 1, 1, 2, 2, 3, 3, ... spacings, so that the camera footprint of one leg
overlaps the next by ``overlap``: spacing = (1 − overlap) · 2 · h · tan(φ_min)
with φ_min the smaller half field of view and h the search height (when
unknown, ``assumed_height_m``). Its waypoints stay within ``radius_m`` of the
centre (a square of that half side).

The station has no position from the autopilot (only attitude), so the
search flies by dead reckoning on the velocities it commands itself: its
own position estimate is their integral (the autopilot tracks velocity
commands; wind makes the pattern drift a little, which the footprint overlap
absorbs). Frames: the search frame is the level body frame at the start of
the search (x forward, y left, z up; the yaw is held during a search), m.

Pure (h11 style): the phases' transitions are in ``TRANSITIONS``; ``step``
takes ``now_s`` and whether a fix came, returns the velocity to command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum


class SearchPolicy(StrEnum):
    STRICT = "strict"
    FALLBACK = "fallback"
    ABORT = "abort"


class SearchPhase(StrEnum):
    CLIMB = "search_climb"
    PATTERN = "search"
    FOUND = "search_found"
    FALLBACK_LAND = "search_fallback_land"
    ABORTED = "search_aborted"


class SearchEvent(StrEnum):
    AT_ALTITUDE = "at_altitude"
    FIX = "fix"
    TIMEOUT = "timeout"


#: (phase, event, policy or None for any) -> next phase. A missing pair: stay.
TRANSITIONS: dict[tuple[SearchPhase, SearchEvent, SearchPolicy | None], SearchPhase] = {
    (SearchPhase.CLIMB, SearchEvent.AT_ALTITUDE, None): SearchPhase.PATTERN,
    (SearchPhase.CLIMB, SearchEvent.FIX, None): SearchPhase.FOUND,
    (SearchPhase.PATTERN, SearchEvent.FIX, None): SearchPhase.FOUND,
    (SearchPhase.CLIMB, SearchEvent.TIMEOUT, SearchPolicy.FALLBACK): SearchPhase.FALLBACK_LAND,
    (SearchPhase.PATTERN, SearchEvent.TIMEOUT, SearchPolicy.FALLBACK): SearchPhase.FALLBACK_LAND,
    (SearchPhase.CLIMB, SearchEvent.TIMEOUT, SearchPolicy.ABORT): SearchPhase.ABORTED,
    (SearchPhase.PATTERN, SearchEvent.TIMEOUT, SearchPolicy.ABORT): SearchPhase.ABORTED,
    # strict: a timeout changes nothing, the pattern is flown again.
}

#: Phases the search never leaves.
TERMINAL = frozenset({SearchPhase.FOUND, SearchPhase.FALLBACK_LAND, SearchPhase.ABORTED})


@dataclass(frozen=True)
class SearchConfig:
    """Heights and distances in m, speeds in m/s, times in s, angles in rad."""

    policy: SearchPolicy = SearchPolicy.FALLBACK
    climb_m: float = 2.5
    climb_speed_mps: float = 0.5
    #: The search height used to size the pattern when no height is known.
    assumed_height_m: float = 5.0
    radius_m: float = 4.0
    overlap: float = 0.3
    speed_mps: float = 0.6
    #: Waypoint reached within this distance.
    waypoint_tolerance_m: float = 0.15
    timeout_s: float = 40.0
    #: The camera's smaller half field of view.
    half_fov_min_rad: float = math.radians(27.0)

    def __post_init__(self) -> None:
        if not isinstance(self.policy, SearchPolicy):
            try:
                object.__setattr__(self, "policy", SearchPolicy(self.policy))
            except ValueError:
                known = ", ".join(p.value for p in SearchPolicy)
                raise ValueError(f"policy must be one of {known}, got {self.policy!r}") from None
        for name in (
            "climb_speed_mps",
            "assumed_height_m",
            "radius_m",
            "speed_mps",
            "waypoint_tolerance_m",
            "timeout_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v}")
        if not (math.isfinite(self.climb_m) and self.climb_m >= 0):
            raise ValueError(f"climb_m must be >= 0, got {self.climb_m}")
        if not 0 <= self.overlap < 1:
            raise ValueError(f"overlap must be in [0, 1), got {self.overlap}")
        if not 0 < self.half_fov_min_rad < math.pi / 2:
            raise ValueError(f"half_fov_min_rad must be in (0, pi/2), got {self.half_fov_min_rad}")


def leg_spacing_m(height_m: float, half_fov_min_rad: float, overlap: float) -> float:
    """Distance between parallel legs so that their footprints overlap by ``overlap``."""
    if not (math.isfinite(height_m) and height_m > 0):
        raise ValueError(f"height_m must be positive, got {height_m}")
    return (1.0 - overlap) * 2.0 * height_m * math.tan(half_fov_min_rad)


def expanding_square_m(spacing_m: float, radius_m: float) -> list[tuple[float, float]]:
    """Waypoints (x, y) of an expanding square from (0, 0), m: legs of 1, 1, 2, 2, ...
    spacings, turning left each time; the last waypoint is the last one that stays
    within the square of half side ``radius_m`` (the first leg always is flown)."""
    if not (math.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"spacing_m must be positive, got {spacing_m}")
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"radius_m must be positive, got {radius_m}")
    directions = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))
    out: list[tuple[float, float]] = []
    x = y = 0.0
    leg = 0
    while True:
        n = leg // 2 + 1
        dx, dy = directions[leg % 4]
        nx, ny = x + dx * n * spacing_m, y + dy * n * spacing_m
        if out and max(abs(nx), abs(ny)) > radius_m + 1e-9:
            return out
        x, y = nx, ny
        out.append((x, y))
        leg += 1
        if len(out) > 10_000:  # a radius hugely larger than the spacing: enough legs
            return out


@dataclass(frozen=True)
class SearchOutput:
    phase: SearchPhase
    #: Velocity to command in the search frame (level body at the start: x forward,
    #: y left, z up), m/s.
    v_mps: tuple[float, float, float]
    #: Hand over to the vehicle's own landing mode (fallback).
    land: bool
    reason: str


class SearchController:
    """One search, from ``start(now_s)`` until a fix, or the policy ends it."""

    def __init__(self, config: SearchConfig | None = None) -> None:
        self.config = config or SearchConfig()
        self.phase: SearchPhase | None = None
        self.t_start_s: float | None = None
        self.t_end_s: float | None = None
        self.n_patterns = 0
        #: Dead-reckoned position in the search frame, m (the commands' integral).
        self.p_m = [0.0, 0.0, 0.0]
        self._t_last_s: float | None = None
        self._v = (0.0, 0.0, 0.0)
        self._waypoints: list[tuple[float, float]] = []
        self._i = 0
        self._deadline_s: float | None = None

    @property
    def active(self) -> bool:
        return self.phase is not None and self.phase not in TERMINAL

    def start(self, now_s: float, height_m: float | None = None) -> None:
        """Begin: climb ``climb_m`` from here, then fly the pattern sized for the height
        reached (``height_m`` now when known, else ``assumed_height_m``)."""
        cfg = self.config
        self.phase = SearchPhase.CLIMB
        self.t_start_s = self._t_last_s = now_s
        self._deadline_s = now_s + cfg.timeout_s
        h = (height_m + cfg.climb_m) if height_m is not None else cfg.assumed_height_m
        spacing = leg_spacing_m(h, cfg.half_fov_min_rad, cfg.overlap)
        self._waypoints = expanding_square_m(spacing, cfg.radius_m) + [(0.0, 0.0)]
        self._i = 0

    def _fire(self, event: SearchEvent, now_s: float) -> None:
        nxt = TRANSITIONS.get((self.phase, event, None)) or TRANSITIONS.get(
            (self.phase, event, self.config.policy)
        )
        if nxt is not None:
            self.phase = nxt
            if nxt in TERMINAL:
                self.t_end_s = now_s

    def step(self, now_s: float, *, fix: bool) -> SearchOutput:
        """One step; ``fix``: the station has a paired pose in this step."""
        if self.phase is None:
            raise ValueError("step() before start()")
        if not math.isfinite(now_s):
            raise ValueError(f"now_s must be finite, got {now_s}")
        # dead reckoning: the velocity commanded last step was flown until now
        dt = max(0.0, now_s - self._t_last_s)
        self._t_last_s = now_s
        self.p_m = [p + v * dt for p, v in zip(self.p_m, self._v, strict=True)]
        if self.active and fix:
            self._fire(SearchEvent.FIX, now_s)
        if self.active and now_s >= self._deadline_s:
            self._fire(SearchEvent.TIMEOUT, now_s)
            if self.active:  # strict: search on, another round
                self._deadline_s = now_s + self.config.timeout_s
        cfg = self.config
        if self.phase == SearchPhase.CLIMB and self.p_m[2] >= cfg.climb_m - 1e-9:
            self._fire(SearchEvent.AT_ALTITUDE, now_s)
        out = self._command()
        self._v = out.v_mps
        return out

    def _command(self) -> SearchOutput:
        cfg = self.config
        zero = (0.0, 0.0, 0.0)
        if self.phase == SearchPhase.FOUND:
            return SearchOutput(self.phase, zero, False, "search: target found")
        if self.phase == SearchPhase.FALLBACK_LAND:
            return SearchOutput(self.phase, zero, True, "search timed out: normal landing")
        if self.phase == SearchPhase.ABORTED:
            return SearchOutput(self.phase, zero, False, "search timed out: aborted, holding")
        if self.phase == SearchPhase.CLIMB:
            return SearchOutput(
                self.phase, (0.0, 0.0, cfg.climb_speed_mps), False, "search: climbing"
            )
        wx, wy = self._waypoints[self._i]
        ex, ey = wx - self.p_m[0], wy - self.p_m[1]
        d = math.hypot(ex, ey)
        if d <= cfg.waypoint_tolerance_m:
            self._i += 1
            if self._i >= len(self._waypoints):
                self._i = 0  # back at the centre: the pattern again
                self.n_patterns += 1
            wx, wy = self._waypoints[self._i]
            ex, ey = wx - self.p_m[0], wy - self.p_m[1]
            d = math.hypot(ex, ey)
        if d <= 1e-9:
            return SearchOutput(self.phase, zero, False, "search: at waypoint")
        # full speed along the leg, slowing into the waypoint (no overshoot per step)
        s = min(cfg.speed_mps, d)
        return SearchOutput(
            self.phase, (s * ex / d, s * ey / d, 0.0), False, f"search: leg {self._i + 1}"
        )
