"""A simulated autopilot's precision landing: what it does with LANDING_TARGET.

Simplified from ArduPilot's ``AC_PrecLand`` and PX4's ``PrecLand`` (read for
their behaviour, not their code). The vehicle is already in the air in the
precision-land mode (the station never arms it or changes its mode):

- Each target is turned into a target position in the world frame:
  ArduPilot gets the line of sight from the *camera* in body FRD
  (``MAV_FRAME_BODY_FRD``) and adds its own camera offset (``PLND_CAM_POS``);
  it ignores ``time_usec`` and rotates the sight into the world with the
  vehicle's attitude (roll, pitch and yaw: the body tilts) and position
  ``lag_s`` ago (``PLND_LAG``). PX4 gets the target's absolute position in its
  local NED frame (``MAV_FRAME_LOCAL_NED``) and uses it as is.
- The target position is smoothed (a first-order filter, ``target_tau_s``),
  standing in for the autopilots' target estimators (ArduPilot's and PX4's
  Kalman filters): one noisy or badly timed measurement does not jerk the
  vehicle into a steep tilt.
- Landing: horizontal velocity towards the target (gain ``gain_per_s``,
  limited to ``max_speed_xy_mps``) and, while the horizontal error is within
  ``descend_radius_m`` (plus ``descend_radius_per_m`` per metre of height),
  descent at ``descent_mps``. Above that error it holds its height (PX4's
  horizontal approach before the descent).
- No target for ``target_timeout_s`` (PX4 ``PLD_BTOUT``): hold position; for
  ``search_after_s`` more, climb at ``search_climb_mps`` up to
  ``search_height_m`` (PX4's search). Below ``final_height_m`` the camera sees
  too little: the final approach continues down over the last target
  position whatever comes in, as both autopilots do.

Frames: the simulator's world (x, y on the ground, z up; ``dynmarker.sim.vehicle``);
local NED here is x_ned = x, y_ned = −y, z_ned = −z. Pure: no clock (``now_s``
is an argument), no sockets.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

#: World (x, y, z up) to local NED (x, −y, −z), and back (the same matrix).
R_NED_WORLD = np.diag([1.0, -1.0, -1.0])
#: Body FLU (the simulator's) to body FRD (the autopilot's), and back.
R_FRD_FLU = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class PrecLandParams:
    gain_per_s: float = 0.6
    max_speed_xy_mps: float = 0.5
    target_tau_s: float = 0.3
    descent_mps: float = 0.25
    descend_radius_m: float = 0.10
    descend_radius_per_m: float = 0.08
    target_timeout_s: float = 1.0
    search_after_s: float = 2.0
    search_climb_mps: float = 0.2
    search_height_m: float = 3.0
    final_height_m: float = 0.30
    #: ArduPilot's PLND_LAG: how old its sight is taken to be, s.
    lag_s: float = 0.10

    def __post_init__(self) -> None:
        for name in ("gain_per_s", "max_speed_xy_mps", "descent_mps", "target_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.target_tau_s < 0:
            raise ValueError(f"target_tau_s must be >= 0, got {self.target_tau_s}")
        if self.lag_s < 0:
            raise ValueError(f"lag_s must be >= 0, got {self.lag_s}")


@dataclass
class PrecLandStats:
    targets_used: int = 0
    targets_rejected: int = 0  # wrong frame for this autopilot, or not position_valid
    target_timeouts: int = 0
    final_approach_t_s: float | None = None


class PrecisionLander:
    """One autopilot's precision-land mode. ``autopilot``: ardupilot or px4."""

    def __init__(
        self,
        autopilot: str,
        t_body_cam_flu_m: np.ndarray,
        params: PrecLandParams | None = None,
    ) -> None:
        if autopilot not in ("ardupilot", "px4"):
            raise ValueError(f"autopilot must be ardupilot or px4, got {autopilot!r}")
        self.autopilot = autopilot
        self.params = params or PrecLandParams()
        self.t_body_cam_frd_m = R_FRD_FLU @ np.asarray(t_body_cam_flu_m, dtype=np.float64)
        self.stats = PrecLandStats()
        self.target_world_m: np.ndarray | None = None  # (2,) where it believes the target is
        self._t_target_s = -math.inf
        self._poses: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=400)
        self._final = False
        self.was_lost = False

    def record_pose(self, now_s: float, p_world_m: np.ndarray, R_world_body: np.ndarray) -> None:
        """The vehicle's own estimate over time (ArduPilot's lag compensation reads it);
        ``R_world_body`` (3, 3) is its attitude, body FLU to world."""
        p = np.asarray(p_world_m, dtype=np.float64).copy()
        self._poses.append((now_s, p, np.asarray(R_world_body, dtype=np.float64).copy()))

    def _pose_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        best = None
        for t, p, R in self._poses:
            if t <= t_s or best is None:
                best = (p, R)
            if t > t_s:
                break
        return best

    def on_landing_target(self, frame: int, xyz_m, position_valid: int, now_s: float) -> bool:
        """One LANDING_TARGET; True if it was used. ``frame`` is MAV_FRAME_*."""
        xyz = np.asarray(xyz_m, dtype=np.float64).reshape(3)
        want = 12 if self.autopilot == "ardupilot" else 1  # BODY_FRD / LOCAL_NED
        if frame != want or not position_valid or not np.all(np.isfinite(xyz)):
            self.stats.targets_rejected += 1
            return False
        if self.autopilot == "ardupilot":
            pose = self._pose_at(now_s - self.params.lag_s)
            if pose is None:
                self.stats.targets_rejected += 1
                return False
            p, R_world_body = pose
            sight_frd = xyz + self.t_body_cam_frd_m  # PLND_CAM_POS: from the body origin
            target = p[:2] + (R_world_body @ (R_FRD_FLU @ sight_frd))[:2]
        else:
            target = (R_NED_WORLD @ xyz)[:2]
        if self.target_world_m is None or self.params.target_tau_s == 0:
            self.target_world_m = target
        else:
            dt = max(0.0, now_s - self._t_target_s)
            a = 1.0 - math.exp(-dt / self.params.target_tau_s)
            self.target_world_m = self.target_world_m + a * (target - self.target_world_m)
        self._t_target_s = now_s
        self.stats.targets_used += 1
        self.was_lost = False
        return True

    def velocity_world_mps(self, now_s: float, p_world_m: np.ndarray) -> np.ndarray:
        """The land controller's velocity command, world frame (3,)."""
        pr = self.params
        p = np.asarray(p_world_m, dtype=np.float64)
        height = float(p[2])
        if self.target_world_m is None:
            return np.zeros(3)  # never saw it: hold where the pilot left it
        if height < pr.final_height_m and not self._final:
            self._final = True
            self.stats.final_approach_t_s = now_s
        err = self.target_world_m - p[:2]
        v_xy = pr.gain_per_s * err
        speed = float(np.hypot(*v_xy))
        if speed > pr.max_speed_xy_mps:
            v_xy *= pr.max_speed_xy_mps / speed
        if self._final:
            return np.array([v_xy[0], v_xy[1], -pr.descent_mps])
        age = now_s - self._t_target_s
        if age > pr.target_timeout_s:
            if not self.was_lost:
                self.was_lost = True
                self.stats.target_timeouts += 1
            climb = 0.0
            if age > pr.target_timeout_s + pr.search_after_s and height < pr.search_height_m:
                climb = pr.search_climb_mps
            return np.array([0.0, 0.0, climb])
        radius = pr.descend_radius_m + pr.descend_radius_per_m * height
        vz = -pr.descent_mps if float(np.hypot(*err)) <= radius else 0.0
        return np.array([v_xy[0], v_xy[1], vz])
