"""A small multirotor for the simulator: position, yaw, velocity commands, wind, ground.

Frames (all right-handed, metres, radians):

* **world** — origin at the screen centre, x and y on the ground, z up.
* **body** — the vehicle: x forward, y left, z up (FLU); its origin is the
  bottom of the landing legs, so the vehicle stands on the ground at z = 0.
  Roll and pitch are not modelled: a multirotor's attitude loop keeps the
  body level at these speeds, and a gimbal-free camera tilts by only a few
  degrees, which the perception tests cover separately.
* **camera** — OpenCV: x right, y down, z along the optical axis. The default
  mount looks straight down with image x along body forward and image y
  along body right (``R_body_cam = diag(1, -1, -1)``, a half turn about body
  x), a few centimetres from the body origin (``t_body_cam_m``).
* **marker** (= screen, see ``dynmarker.markers.specs``) — x right, y down the
  screen, z into the screen. A screen lying face-up on the ground with its x
  along world x has its y along world −y and its z along world −z:
  ``R_world_marker = diag(1, -1, -1)`` (see ``screen_pose``). With that
  default, a vehicle at yaw 0 straight above the screen sees the marker with
  ``R_cam_marker = I``: the yaw the PBVS aligns to is the screen's own yaw.

Velocity commands are in the body frame (FLU) plus a yaw rate; an inner loop
tracks them to first order with a time constant, after saturating them to the
vehicle's limits. Wind is a seeded Ornstein–Uhlenbeck gust velocity around a
steady mean. The autopilot's velocity loop measures ground velocity and
rejects wind with the same time constant, so what moves the vehicle is the
part of the wind the loop has not caught up with yet (the wind minus its
low-pass at ``tau_s``): a steady wind is rejected, gusts leak through.

``land()`` is the autopilot's landing mode, which the station hands over to
at the touchdown height: straight down, holding the horizontal position where
it began with the autopilot's own position estimate (gain 1/s, its error
``land_hold_noise_m``), no more visual steering.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from dynmarker.geometry.transforms import make_T, rot_z, wrap_angle_rad

#: Camera looking down, image x along body forward, image y along body right.
R_BODY_CAM_DOWN = np.diag([1.0, -1.0, -1.0])

#: Screen face up on the ground, its x along world x (so its y is world −y).
R_WORLD_MARKER_FACE_UP = np.diag([1.0, -1.0, -1.0])


def screen_pose(x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0) -> np.ndarray:
    """T_world_marker (4, 4) of a screen lying face up on the ground.

    ``yaw_rad`` turns the screen about world z (counter-clockwise seen from above).
    """
    return make_T(rot_z(yaw_rad) @ R_WORLD_MARKER_FACE_UP, np.array([x_m, y_m, 0.0]))


@dataclass(frozen=True)
class VehicleParams:
    """Inner-loop dynamics and limits; defaults are those of a small quadcopter."""

    tau_s: float = 0.3  # first-order time constant of the velocity loop
    tau_yaw_s: float = 0.2
    max_speed_xy_mps: float = 1.0
    max_speed_z_mps: float = 0.5
    max_yaw_rate_radps: float = math.radians(60.0)
    land_speed_mps: float = 0.3
    #: With no new command for this long the autopilot holds (an offboard setpoint
    #: timeout, as PX4 and ArduPilot have): a stalled station never flies it blind.
    command_timeout_s: float = 0.5
    land_hold_gain: float = 1.0  # 1/s, the landing mode's horizontal position hold
    t_body_cam_m: tuple[float, float, float] = (0.04, 0.0, 0.06)
    R_body_cam: np.ndarray = field(default_factory=lambda: R_BODY_CAM_DOWN.copy())

    def __post_init__(self) -> None:
        for name in ("tau_s", "tau_yaw_s", "max_speed_xy_mps", "max_speed_z_mps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.max_yaw_rate_radps > 0:
            raise ValueError(f"max_yaw_rate_radps must be > 0, got {self.max_yaw_rate_radps}")
        R = np.asarray(self.R_body_cam, dtype=np.float64)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9):
            raise ValueError(f"R_body_cam must be a rotation (3, 3), got {R!r}")

    @property
    def T_body_cam(self) -> np.ndarray:
        """The camera mount: p_body = T_body_cam @ p_cam, (4, 4)."""
        return self._T_body_cam.copy()

    @cached_property
    def _T_body_cam(self) -> np.ndarray:
        # Built once: the mount is read every frame (a copy goes out, so no caller
        # can change the cached one).
        return make_T(self.R_body_cam, np.asarray(self.t_body_cam_m, dtype=np.float64))


@dataclass(frozen=True)
class WindParams:
    """Gusts: an Ornstein–Uhlenbeck velocity per axis with a steady mean, m/s."""

    mean_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0  # stationary standard deviation of each horizontal axis
    gust_std_z_mps: float = 0.0
    correlation_s: float = 2.0  # how long one gust lasts

    def __post_init__(self) -> None:
        if self.gust_std_mps < 0 or self.gust_std_z_mps < 0:
            raise ValueError("gust standard deviations must be >= 0")
        if not self.correlation_s > 0:
            raise ValueError(f"correlation_s must be > 0, got {self.correlation_s}")


@dataclass(frozen=True)
class VelocityCommand:
    """Body-frame (FLU) velocity and yaw rate the vehicle should fly, m/s and rad/s."""

    v_body_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rate_radps: float = 0.0

    @staticmethod
    def hover() -> VelocityCommand:
        return VelocityCommand()


@dataclass
class VehicleState:
    """Where the vehicle is, in the world frame."""

    p_world_m: np.ndarray  # (3,) body origin
    yaw_rad: float
    v_world_mps: np.ndarray  # (3,) without wind
    yaw_rate_radps: float = 0.0
    on_ground: bool = False


class Vehicle:
    """Integrates the inner loop, wind and ground contact with a fixed step.

    ``step(dt_s)`` advances the state; ``touchdown_t_s`` is set the first time
    the vehicle reaches the ground while descending. After touchdown the
    motors are off: the vehicle stays where it landed.
    """

    def __init__(
        self,
        p_world_m: np.ndarray,
        yaw_rad: float,
        params: VehicleParams | None = None,
        wind: WindParams | None = None,
        seed: int = 0,
    ) -> None:
        p = np.asarray(p_world_m, dtype=np.float64).reshape(3)
        if p[2] < 0:
            raise ValueError(f"start height must be >= 0, got z = {p[2]}")
        self.params = params or VehicleParams()
        self.wind = wind or WindParams()
        self._rng = np.random.default_rng(seed)
        self.state = VehicleState(
            p_world_m=p.copy(), yaw_rad=float(yaw_rad), v_world_mps=np.zeros(3)
        )
        self._cmd = VelocityCommand.hover()
        self._hover = self._cmd
        std = self.wind.gust_std_mps
        # The wind state is kept as plain floats: the physics steps at 200 Hz and
        # numpy's per-call overhead on 3-vectors is most of its cost.
        self._gust_std = (std, std, self.wind.gust_std_z_mps)
        self._gust_on = self.wind.gust_std_mps != 0 or self.wind.gust_std_z_mps != 0
        self._wind_mean = tuple(float(m) for m in self.wind.mean_mps)
        n = self._rng.standard_normal(3).tolist()
        self._gust = tuple(a * b for a, b in zip(self._gust_std, n, strict=True))
        # What the velocity loop has already compensated of the wind (starts caught up).
        self._wind_rejected = self._wind_xyz()
        self._land_hold_xy: tuple[float, float] | None = None
        self._t_last_command_s = 0.0
        self.n_command_timeouts = 0
        self.t_s = 0.0
        self.touchdown_t_s: float | None = None
        self.landed = False
        self.landing_mode = False

    def command(self, cmd: VelocityCommand) -> None:
        """Set the velocity command the inner loop tracks from now on.

        Ignored once the vehicle's own landing mode has taken over (``land()``).
        """
        # Checked on the numbers themselves (no array per command): 3 finite numbers.
        v = cmd.v_body_mps
        try:
            ok = len(v) == 3 and all(math.isfinite(x) for x in v)
            ok = ok and math.isfinite(cmd.yaw_rate_radps)
        except TypeError:
            ok = False
        if not ok:
            raise ValueError(f"velocity command must be 3 finite numbers and a yaw rate: {cmd}")
        if self.landing_mode:
            return
        self._cmd = cmd
        self._t_last_command_s = self.t_s

    def land(self) -> None:
        """The autopilot's landing mode: straight down, holding the horizontal position."""
        if self.landing_mode:
            return
        self._cmd = VelocityCommand((0.0, 0.0, -self.params.land_speed_mps), 0.0)
        self._land_hold_xy = (float(self.state.p_world_m[0]), float(self.state.p_world_m[1]))
        self.landing_mode = True

    def disarm(self) -> None:
        """Motors off: the vehicle stops where it is if on the ground."""
        if self.state.on_ground:
            self.landed = True

    @property
    def wind_world_mps(self) -> np.ndarray:
        return np.array(self._wind_xyz())

    def _wind_xyz(self) -> tuple[float, float, float]:
        m, g = self._wind_mean, self._gust
        return (m[0] + g[0], m[1] + g[1], m[2] + g[2])

    def _saturated_command_world(self) -> tuple[np.ndarray, float]:
        vx, vy, vz, r = self._saturated_command_world_xyz()
        return np.array([vx, vy, vz]), r

    def _saturated_command_world_xyz(self) -> tuple[float, float, float, float]:
        """The command in the world frame after the limits: (vx, vy, vz) m/s, yaw rate rad/s."""
        p = self.params
        if not self.landing_mode and self.t_s - self._t_last_command_s > p.command_timeout_s:
            if self._cmd != self._hover:
                self.n_command_timeouts += 1
                self._cmd = self._hover
        bx, by, bz = self._cmd.v_body_mps
        c, s = math.cos(self.state.yaw_rad), math.sin(self.state.yaw_rad)
        # rot_z(yaw) @ v_body
        vx = c * bx - s * by
        vy = s * bx + c * by
        vz = float(bz)
        speed_xy = math.hypot(vx, vy)
        if speed_xy > p.max_speed_xy_mps:
            k = p.max_speed_xy_mps / speed_xy
            vx *= k
            vy *= k
        vz = min(max(vz, -p.max_speed_z_mps), p.max_speed_z_mps)
        r = min(max(self._cmd.yaw_rate_radps, -p.max_yaw_rate_radps), p.max_yaw_rate_radps)
        return vx, vy, vz, r

    def step(self, dt_s: float) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        s = self.state
        self.t_s += dt_s
        if self.landed:
            s.v_world_mps[:] = 0.0
            s.yaw_rate_radps = 0.0
            return
        p = self.params
        cx, cy, cz, r_cmd = self._saturated_command_world_xyz()
        px, py, pz = s.p_world_m.tolist()
        if self._land_hold_xy is not None:
            hx, hy = self._land_hold_xy
            cx = p.land_hold_gain * (hx - px)
            cy = p.land_hold_gain * (hy - py)
        # Exact discretisation of the first-order lag, so any step is stable.
        a = 1.0 - math.exp(-dt_s / p.tau_s)
        a_yaw = 1.0 - math.exp(-dt_s / p.tau_yaw_s)
        vx, vy, vz = s.v_world_mps.tolist()
        vx += a * (cx - vx)
        vy += a * (cy - vy)
        vz += a * (cz - vz)
        s.yaw_rate_radps += a_yaw * (r_cmd - s.yaw_rate_radps)
        self._step_wind(dt_s)
        wx, wy, wz = self._wind_xyz()
        rx, ry, rz = self._wind_rejected
        rx += a * (wx - rx)
        ry += a * (wy - ry)
        rz += a * (wz - rz)
        self._wind_rejected = (rx, ry, rz)
        if s.on_ground:
            # Standing on the ground: wind does not slide the vehicle, only a
            # climb command lifts it off.
            if cz > 0.05:
                s.on_ground = False
            else:
                s.v_world_mps[:] = 0.0
                return
        s.v_world_mps[:] = (vx, vy, vz)
        px += (vx + (wx - rx)) * dt_s
        py += (vy + (wy - ry)) * dt_s
        pz += (vz + (wz - rz)) * dt_s
        s.yaw_rad = wrap_angle_rad(s.yaw_rad + s.yaw_rate_radps * dt_s)
        if pz <= 0.0:
            s.p_world_m[:] = (px, py, 0.0)
            s.v_world_mps[:] = 0.0
            s.yaw_rate_radps = 0.0
            s.on_ground = True
            if self.touchdown_t_s is None:
                self.touchdown_t_s = self.t_s
            return
        s.p_world_m[:] = (px, py, pz)

    def _step_wind(self, dt_s: float) -> None:
        if not self._gust_on:
            return
        # Exact OU update: keeps the stationary std whatever the step.
        phi = math.exp(-dt_s / self.wind.correlation_s)
        k = math.sqrt(1 - phi * phi)
        n = self._rng.standard_normal(3).tolist()
        g, std = self._gust, self._gust_std
        self._gust = (
            phi * g[0] + std[0] * k * n[0],
            phi * g[1] + std[1] * k * n[1],
            phi * g[2] + std[2] * k * n[2],
        )

    # --- poses -------------------------------------------------------------

    @property
    def T_world_body(self) -> np.ndarray:
        return make_T(rot_z(self.state.yaw_rad), self.state.p_world_m)

    @property
    def T_world_cam(self) -> np.ndarray:
        return self.T_world_body @ self.params._T_body_cam

    def velocity_cam_mps(self) -> np.ndarray:
        """Camera velocity (with wind) expressed in the camera frame, for motion blur, (3,)."""
        v_world = self.state.v_world_mps
        if not self.state.on_ground:
            v_world = v_world + (self.wind_world_mps - self._wind_rejected)
        R_world_cam = self.T_world_cam[:3, :3]
        return R_world_cam.T @ v_world
