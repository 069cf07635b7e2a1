"""Landing logic: a small state machine on top of PBVS; pure, ``now`` is passed in.

States and what they command:

* ACQUIRE: no pose yet — hold (zero velocity).
* TRACK: PBVS to the hover pose ``hover_height_m`` above the marker. When a
  landing is requested and the camera is centred, go to DESCEND.
* DESCEND: PBVS laterally and in yaw; along the marker normal a constant
  ``descent_speed_mps`` while centred within tolerance, zero when off-centre
  (stop descending, re-centre, go on). With a ``schedule``
  (``dynmarker.control.descent``) the speed is scheduled instead by the
  height, the fix rate and the estimate's horizontal uncertainty that the
  pose carries (``PoseInput.fix_rate_hz``, ``sigma_xy_m``): the vehicle comes
  down on intermittent fixes through the predictor, slower the less it knows.
  Below ``touchdown_height_m``: TOUCHDOWN.
* TOUCHDOWN: terminal — ``land`` is True, zero velocity (the vehicle's own
  landing mode takes over).
* LOST: no fresh pose for ``lost_timeout_s`` — stop descending and hold for
  ``hold_s``, then climb at ``climb_speed_mps`` (for at most ``climb_max_s``,
  then hold) to bring the marker back into view; a fresh pose returns to TRACK
  (and, with the landing still requested, to DESCEND again).

Never acts on a pose older than ``stale_after_s`` (capture time vs ``now``;
for a predicted pose, the capture time of its newest fix) or on an ambiguous
frame: such steps command zero velocity and no descent. With a schedule a
predicted pose is flown on (laterally) while its newest fix is at most
``predict_timeout_s`` old, and descended on only as the schedule allows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from dynmarker.control.descent import DescentSchedule
from dynmarker.control.pbvs import (
    T_BODY_CAM_DOWN_FRD,
    CameraTwist,
    MountTwist,
    PbvsGains,
    camera_position_marker_xyz,
    check_T,
    desired_T_cstar_marker,
    pbvs_raw_twist_xyz,
)
from dynmarker.geometry.vec3 import Vec3, saturated


class LandingState(StrEnum):
    ACQUIRE = "acquire"
    TRACK = "track"
    DESCEND = "descend"
    TOUCHDOWN = "touchdown"
    LOST = "lost"


@dataclass(frozen=True)
class LandingConfig:
    """Heights in metres (camera above the marker plane), speeds m/s, times seconds."""

    hover_height_m: float = 2.0
    descent_speed_mps: float = 0.25
    #: Centred when the lateral offset is below abs + frac × height.
    centre_tolerance_m: float = 0.05
    centre_tolerance_frac: float = 0.05
    touchdown_height_m: float = 0.15
    #: Final approach: below this height a centred vehicle whose fix is fresh goes on
    #: down even when the schedule's uncertainty factor would hold it. There the
    #: acceptance radius is a few cm, and a hover just above touchdown only grows the
    #: estimate's uncertainty (seen: 30 s held at 0.21 m, 0.3 cm off centre).
    final_approach_m: float = 0.35
    stale_after_s: float = 0.3
    lost_timeout_s: float = 1.0
    hold_s: float = 2.0
    climb_speed_mps: float = 0.3
    climb_max_s: float = 10.0
    #: Never climb above this estimated height, m, nor at all when tracking at a
    #: hover height at or above it: neither when lost (higher up the marker only
    #: gets smaller: climbing loses it for good) nor to reach the hover height in
    #: TRACK (a far WhyCon's depth reads short, and servoing it up to the hover
    #: height walks the vehicle out of the marker's range).
    climb_ceiling_m: float = 5.0
    auto_land: bool = False
    desired_yaw_rad: float = 0.0
    #: Scheduled descent speed on intermittent fixes (None: the constant speed above,
    #: on measured poses only).
    schedule: DescentSchedule | None = None
    #: With a schedule: how old the newest fix behind a predicted pose may be for
    #: the vehicle still to centre on it, s (the descent has its own, tighter bound).
    predict_timeout_s: float = 1.0
    gains: PbvsGains = field(default_factory=PbvsGains)
    T_body_cam: np.ndarray = field(default_factory=lambda: T_BODY_CAM_DOWN_FRD.copy())

    def __post_init__(self) -> None:
        for name in (
            "hover_height_m",
            "descent_speed_mps",
            "touchdown_height_m",
            "stale_after_s",
            "lost_timeout_s",
            "climb_speed_mps",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v}")
        for name in ("centre_tolerance_m", "centre_tolerance_frac", "hold_s", "climb_max_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.touchdown_height_m >= self.hover_height_m:
            raise ValueError(
                f"touchdown_height_m ({self.touchdown_height_m}) must be below "
                f"hover_height_m ({self.hover_height_m})"
            )


@dataclass(frozen=True)
class PoseInput:
    """One pose for the landing logic: ``T_cam_marker`` (4, 4) estimated from a frame
    captured at ``t_capture_s`` (station time; for a predicted pose, the capture time
    of the measurement it was predicted from). ``ambiguous``: the timeline could not
    name the marker model, so the pose must not be used."""

    T_cam_marker: np.ndarray
    t_capture_s: float
    yaw_observable: bool = True
    ambiguous: bool = False
    #: The estimate's worth, for the descent schedule: fixes per second lately and
    #: the horizontal standard deviation of the estimate at ``now``, m (None: a
    #: plain measured pose).
    fix_rate_hz: float | None = None
    sigma_xy_m: float | None = None


@dataclass(frozen=True)
class LandingOutput:
    state: LandingState
    v_body_mps: np.ndarray  # (3,), body frame of T_body_cam
    yaw_rate_radps: float  # about body z
    twist: CameraTwist  # the same command in the camera frame
    land: bool
    height_m: float | None
    lateral_error_m: float | None
    reason: str


class LandingController:
    """Call ``step(now_s, pose)`` every control tick (pose None when there is none)."""

    def __init__(self, config: LandingConfig | None = None) -> None:
        self.config = config or LandingConfig()
        self.state = LandingState.ACQUIRE
        self.land_requested = self.config.auto_land
        self._last_good_capture_s: float | None = None
        self._lost_since_s: float | None = None
        self._last_height_m: float | None = None
        #: Has a descent begun (only then does a lost marker call for a climb)?
        self._descended = False
        self._T_cstar_marker = desired_T_cstar_marker(
            self.config.hover_height_m, self.config.desired_yaw_rad
        )
        self._mount = MountTwist(self.config.T_body_cam)

    def request_landing(self) -> None:
        """The operator's landing signal (the paper sent it once tracking was stable)."""
        self.land_requested = True

    def cancel_landing(self) -> None:
        """Stop descending; back to tracking at hover height."""
        self.land_requested = False
        if self.state == LandingState.DESCEND:
            self.state = LandingState.TRACK

    def _output(
        self, v_cam_mps: Vec3, w_cam_radps: Vec3, reason: str, height=None, lateral=None
    ) -> LandingOutput:
        v_body, w_body = self._mount.to_body_xyz(v_cam_mps, w_cam_radps)
        return LandingOutput(
            self.state,
            np.array(v_body),
            float(w_body[2]),
            CameraTwist(np.array(v_cam_mps), np.array(w_cam_radps)),
            self.state == LandingState.TOUCHDOWN,
            height,
            lateral,
            reason,
        )

    def _zero_output(self, reason: str, height=None, lateral=None) -> LandingOutput:
        return self._output(_ZERO3, _ZERO3, reason, height, lateral)

    def step(
        self, now_s: float, pose: PoseInput | None, *, descent_allowed: bool = True
    ) -> LandingOutput:
        """One control step. ``descent_allowed=False`` (e.g. the display link is down,
        so no marker change can be confirmed) keeps tracking the marker laterally but
        holds the height: the landing resumes where it stopped once allowed again."""
        cfg = self.config
        if not math.isfinite(now_s):
            raise ValueError(f"now_s must be finite, got {now_s}")
        if self.state == LandingState.TOUCHDOWN:
            return self._zero_output("landed")
        bound = cfg.stale_after_s
        if cfg.schedule is not None and pose is not None and pose.fix_rate_hz is not None:
            bound = max(bound, cfg.predict_timeout_s)
        fresh = pose is not None and not pose.ambiguous and 0.0 <= now_s - pose.t_capture_s <= bound
        if fresh:
            self._last_good_capture_s = pose.t_capture_s
            self._lost_since_s = None
            return self._with_pose(now_s, pose, descent_allowed)
        why = "no pose" if pose is None else ("ambiguous frame" if pose.ambiguous else "stale pose")
        if self.state == LandingState.ACQUIRE:
            return self._zero_output(f"acquiring: {why}")
        last = self._last_good_capture_s
        if (
            self.state != LandingState.LOST
            and last is not None
            and now_s - last > cfg.lost_timeout_s
        ):
            self.state = LandingState.LOST
            self._lost_since_s = now_s
        if self.state == LandingState.LOST:
            lost_for = now_s - (self._lost_since_s if self._lost_since_s is not None else now_s)
            if lost_for < cfg.hold_s:
                return self._zero_output("lost: holding")
            # Climbing re-acquires a marker the descent came too close to; lost from
            # the hover height (never descended) or high up, it only loses it more.
            last_h = self._last_height_m
            too_high = (
                not self._descended
                or cfg.hover_height_m >= cfg.climb_ceiling_m
                or (last_h is not None and last_h >= cfg.climb_ceiling_m)
            )
            if lost_for < cfg.hold_s + cfg.climb_max_s and not too_high:
                # climb along the optical axis away from the screen (the camera looks down)
                up = (0.0, 0.0, -cfg.climb_speed_mps)
                return self._output(up, _ZERO3, "lost: climbing to re-acquire")
            if too_high:
                return self._zero_output("lost: no climb from here (ceiling), holding")
            return self._zero_output("lost: climb limit reached, holding")
        # TRACK or DESCEND without a usable pose: hover, never descend.
        return self._zero_output(f"holding: {why}")

    def _with_pose(
        self, now_s: float, pose: PoseInput, descent_allowed: bool = True
    ) -> LandingOutput:
        cfg = self.config
        T = check_T("T_cam_marker", pose.T_cam_marker)
        px, py, pz = camera_position_marker_xyz(T)
        height = -float(pz)
        lateral = math.hypot(px, py)
        self._last_height_m = height
        centred = lateral <= cfg.centre_tolerance_m + cfg.centre_tolerance_frac * max(height, 0.0)
        if self.state in (LandingState.ACQUIRE, LandingState.LOST):
            self.state = LandingState.TRACK
        if self.state == LandingState.TRACK and self.land_requested and centred:
            self.state = LandingState.DESCEND
        if (
            self.state == LandingState.DESCEND
            and descent_allowed
            and height <= cfg.touchdown_height_m
        ):
            self.state = LandingState.TOUCHDOWN
            return self._zero_output("touchdown", height, lateral)
        # The law unsaturated: the parts of v that are dropped below must not shrink
        # the rest through the norm cap (``pbvs_raw_twist_xyz``).
        v, w = pbvs_raw_twist_xyz(T, self._T_cstar_marker, cfg.gains, pose.yaw_observable)
        w = saturated(w, cfg.gains.w_max_radps)
        v_max = cfg.gains.v_max_mps
        if self.state == LandingState.TRACK:
            # The paper's law, capped by the whole norm. Above the climb ceiling the climb
            # is dropped after the cap, as before: a far WhyCon's depth reads short, and
            # the cap on that phantom climb keeps the lateral command gentle there (capped
            # after the drop, at full gain on a 6 px ring, seed 30 from 10 m tilted 11 deg
            # instead of 6 and locked onto the beacon 1.5 s later).
            v = saturated(v, v_max)
            if height >= cfg.climb_ceiling_m or cfg.hover_height_m >= cfg.climb_ceiling_m:
                v = self._no_climb(v, T)
            return self._output(v, w, "tracking at hover height", height, lateral)
        # DESCEND: replace PBVS's motion along the marker normal by the descent speed.
        # n_cam: marker z (into the screen) in the camera frame: towards the marker.
        # The lateral part is capped on its own: PBVS's normal part is the way back up
        # to the hover height, which grows as the vehicle comes down and, capped
        # together, starved the centring (from 10 m to 1 m: 1/9 of its speed).
        n0, n1, n2 = float(T[0, 2]), float(T[1, 2]), float(T[2, 2])
        d = v[0] * n0 + v[1] * n1 + v[2] * n2
        v = saturated((v[0] - d * n0, v[1] - d * n1, v[2] - d * n2), v_max)
        if not descent_allowed:
            reason = "descent held: display link down"
        elif centred:
            s, reason = self._descent_speed(now_s, pose, height, lateral)
            if s > 0.0:
                v = (v[0] + s * n0, v[1] + s * n1, v[2] + s * n2)
                self._descended = True
        else:
            reason = "off-centre: holding height"
        return self._output(v, w, reason, height, lateral)

    @staticmethod
    def _no_climb(v: Vec3, T: np.ndarray) -> Vec3:
        """``v`` (camera frame) without its component away from the marker plane."""
        n0, n1, n2 = float(T[0, 2]), float(T[1, 2]), float(T[2, 2])
        d = v[0] * n0 + v[1] * n1 + v[2] * n2  # > 0: towards the marker
        if d >= 0:
            return v
        return (v[0] - d * n0, v[1] - d * n1, v[2] - d * n2)

    def _descent_speed(self, now_s: float, pose: PoseInput, height_m: float, lateral_m: float):
        """(speed m/s, reason): the constant one, or the schedule's on this estimate."""
        cfg = self.config
        age_s = now_s - pose.t_capture_s
        if cfg.schedule is None or pose.fix_rate_hz is None or pose.sigma_xy_m is None:
            if age_s > cfg.stale_after_s:
                return 0.0, "holding height: pose too old"
            return cfg.descent_speed_mps, "descending"
        accept_m = cfg.centre_tolerance_m + cfg.centre_tolerance_frac * max(height_m, 0.0)
        rate = cfg.schedule.speed(
            height_m=height_m,
            fix_rate_hz=pose.fix_rate_hz,
            sigma_xy_m=pose.sigma_xy_m,
            accept_radius_m=accept_m,
            fix_age_s=age_s,
        )
        if rate.speed_mps <= 0.0:
            if (
                rate.reason == "estimate too uncertain"
                and height_m <= cfg.final_approach_m
                and lateral_m <= accept_m
                and age_s <= cfg.schedule.max_fix_age_s(height_m)
            ):
                return cfg.schedule.min_speed_mps, "descending: final approach"
            return 0.0, f"holding height: {rate.reason}"
        return rate.speed_mps, "descending"


#: The zero twist, (0, 0, 0) m/s or rad/s.
_ZERO3: Vec3 = (0.0, 0.0, 0.0)
