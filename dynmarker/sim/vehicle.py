"""The simulated multirotor: its autopilot's velocity loop on a tilting rigid body.

Frames (all right-handed, metres, radians):

* **world** — origin at the screen centre, x and y on the ground, z up.
* **body** — the vehicle: x forward, y left, z up (FLU); its origin is the
  bottom of the landing legs, so the vehicle stands on the ground at z = 0.
  It rolls and pitches: ``R_world_body = Rz(yaw) Ry(pitch) Rx(roll)``
  (``dynmarker.sim.multirotor``).
* **camera** — OpenCV: x right, y down, z along the optical axis. The default
  mount looks straight down with image x along body forward and image y
  along body right (``R_body_cam = diag(1, -1, -1)``, a half turn about body
  x), a few centimetres from the body origin (``t_body_cam_m``). Fixed to
  the body, it tilts with it; ``gimbal=True`` keeps it level (a stabilised
  gimbal: only the yaw of the body turns it).
* **marker** (= screen, see ``dynmarker.markers.specs``) — x right, y down the
  screen, z into the screen. A screen lying face-up on the ground with its x
  along world x has its y along world −y and its z along world −z:
  ``R_world_marker = diag(1, -1, -1)`` (see ``screen_pose``). With that
  default, a vehicle at yaw 0 straight above the screen sees the marker with
  ``R_cam_marker = I``: the yaw the PBVS aligns to is the screen's own yaw.

Velocity commands are in the body frame (FLU, rotated by yaw only, as
MAVLink's body-frame setpoints are) plus a yaw rate. The autopilot saturates
them to the vehicle's limits and runs a PX4/ArduPilot-style velocity loop on
its (ground) velocity: P gain ``1 / tau_s`` plus an integrator, giving an
acceleration setpoint, limited to ``max_acc_xy_mps2``; that acceleration is
turned into roll, pitch and collective thrust (``tilt_setpoint``: 1 m/s^2
tilts by about 6 deg), which the attitude loop, motor lag and drag of
``multirotor.RigidBody`` follow. Wind (``dynmarker.sim.wind``: mean plus
Dryden gusts) acts through drag on the airspeed; the integrator takes out a
steady wind, gusts push the vehicle.

``land()`` is the autopilot's landing mode, which the station hands over to
at the touchdown height: down at ``land_speed_mps``, holding the horizontal
position where it began with the autopilot's own position estimate (gain
``land_hold_gain`` 1/s). That estimate wanders (an Ornstein–Uhlenbeck error
of ``land_hold_noise_m`` per axis, correlation ``land_hold_noise_correlation_s``),
so the vehicle drifts as a real one does; no more visual steering.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from dynmarker.geometry.transforms import make_T, rot_z
from dynmarker.sim.multirotor import G_MPS2, AirframeParams, R_world_body, RigidBody, tilt_setpoint
from dynmarker.sim.wind import DrydenWind, WindParams

__all__ = [
    "R_BODY_CAM_DOWN",
    "R_WORLD_MARKER_FACE_UP",
    "Vehicle",
    "VehicleParams",
    "VehicleState",
    "VelocityCommand",
    "WindParams",
    "screen_pose",
]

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
    """Autopilot loops, limits and the camera mount; defaults are a small quadcopter's."""

    tau_s: float = 0.3  # the velocity loop's time constant: P gain 1 / tau_s (1/s)
    tau_yaw_s: float = 0.2
    #: The velocity loop's integrator (m/s^2 per m of accumulated error): takes out
    #: steady wind and drag; its output is limited to ``vel_i_max_mps2``.
    vel_i_gain_per_s2: float = 1.0
    vel_i_max_mps2: float = 1.5
    #: Largest horizontal acceleration the velocity loop asks for (PX4's MPC_ACC_HOR: 3).
    max_acc_xy_mps2: float = 3.0
    max_acc_z_mps2: float = 3.0
    max_speed_xy_mps: float = 1.0
    max_speed_z_mps: float = 0.5
    max_yaw_rate_radps: float = math.radians(60.0)
    land_speed_mps: float = 0.3
    #: With no new command for this long the autopilot holds (an offboard setpoint
    #: timeout, as PX4 and ArduPilot have): a stalled station never flies it blind.
    command_timeout_s: float = 0.5
    land_hold_gain: float = 1.0  # 1/s, the landing mode's horizontal position hold
    #: The landing mode's own position estimate wanders by this much (std per axis, m)
    #: over this correlation time (s): what makes it drift.
    land_hold_noise_m: float = 0.015
    land_hold_noise_correlation_s: float = 2.0
    t_body_cam_m: tuple[float, float, float] = (0.04, 0.0, 0.06)
    R_body_cam: np.ndarray = field(default_factory=lambda: R_BODY_CAM_DOWN.copy())
    #: A stabilised gimbal keeps the camera level (only the body's yaw turns it).
    gimbal: bool = False
    airframe: AirframeParams = field(default_factory=AirframeParams)

    def __post_init__(self) -> None:
        for name in (
            "tau_s",
            "tau_yaw_s",
            "max_speed_xy_mps",
            "max_speed_z_mps",
            "max_acc_xy_mps2",
            "max_acc_z_mps2",
            "land_hold_noise_correlation_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.max_yaw_rate_radps > 0:
            raise ValueError(f"max_yaw_rate_radps must be > 0, got {self.max_yaw_rate_radps}")
        for name in ("vel_i_gain_per_s2", "vel_i_max_mps2", "land_hold_noise_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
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
class VelocityCommand:
    """Body-frame (FLU) velocity and yaw rate the vehicle should fly, m/s and rad/s."""

    v_body_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rate_radps: float = 0.0

    @staticmethod
    def hover() -> VelocityCommand:
        return VelocityCommand()


@dataclass
class VehicleState:
    """Where the vehicle is, in the world frame (kept in step with the rigid body)."""

    p_world_m: np.ndarray  # (3,) body origin
    yaw_rad: float
    v_world_mps: np.ndarray  # (3,) ground velocity
    yaw_rate_radps: float = 0.0
    on_ground: bool = False
    roll_rad: float = 0.0
    pitch_rad: float = 0.0


class Vehicle:
    """The autopilot, the rigid body, wind and ground contact, integrated with a fixed step.

    ``step(dt_s)`` advances the state; ``touchdown_t_s`` is set the first time
    the vehicle reaches the ground while descending. After touchdown the
    motors are off: the vehicle stays where it landed. ``max_tilt_deg`` is
    the largest tilt it had in the air (the scorer's figure, truth).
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
        self._wind = DrydenWind(self.wind, self._rng)
        # The landing mode's estimate error has its own stream: adding it never
        # changes the wind a seed gives.
        self._rng_land = np.random.default_rng([seed, 0x1A4D])
        self.body = RigidBody(p, yaw_rad, self.params.airframe)
        self.state = VehicleState(
            p_world_m=p.copy(), yaw_rad=float(yaw_rad), v_world_mps=np.zeros(3)
        )
        self._cmd = VelocityCommand.hover()
        self._hover = self._cmd
        self._vel_int = (0.0, 0.0, 0.0)  # the velocity loop's integrator state, m
        self._land_hold_xy: tuple[float, float] | None = None
        self._land_err = [0.0, 0.0]  # the landing mode's position estimate error, m
        self._t_last_command_s = 0.0
        self.n_command_timeouts = 0
        self.t_s = 0.0
        self.touchdown_t_s: float | None = None
        self.landed = False
        self.landing_mode = False
        self.max_tilt_deg = 0.0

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
        """The autopilot's landing mode: down, holding the horizontal position it estimates."""
        if self.landing_mode:
            return
        self._cmd = VelocityCommand((0.0, 0.0, -self.params.land_speed_mps), 0.0)
        # The hold target is where the autopilot *thinks* it is now; its estimate
        # error starts drawn from its stationary distribution.
        std = self.params.land_hold_noise_m
        n = self._rng_land.standard_normal(2).tolist()
        self._land_err = [std * n[0], std * n[1]]
        b = self.body
        self._land_hold_xy = (b.px + self._land_err[0], b.py + self._land_err[1])
        self.landing_mode = True

    def disarm(self) -> None:
        """Motors off: the vehicle stops where it is if on the ground."""
        if self.state.on_ground:
            self.landed = True

    @property
    def wind_world_mps(self) -> np.ndarray:
        return np.array(self._wind.xyz)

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
        c, s = math.cos(self.body.yaw), math.sin(self.body.yaw)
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

    def _velocity_loop(self, dt_s: float, cx: float, cy: float, cz: float):
        """PI on the ground velocity: the world acceleration setpoint, m/s^2."""
        p, b = self.params, self.body
        kp, ki = 1.0 / p.tau_s, p.vel_i_gain_per_s2
        ex, ey, ez = cx - b.vx, cy - b.vy, cz - b.vz
        ix, iy, iz = self._vel_int
        ix, iy, iz = ix + ex * dt_s, iy + ey * dt_s, iz + ez * dt_s
        if ki > 0:  # anti-windup: the integrator's output stays within vel_i_max_mps2
            lim = p.vel_i_max_mps2 / ki
            ix = min(max(ix, -lim), lim)
            iy = min(max(iy, -lim), lim)
            iz = min(max(iz, -lim), lim)
        self._vel_int = (ix, iy, iz)
        ax, ay, az = kp * ex + ki * ix, kp * ey + ki * iy, kp * ez + ki * iz
        a_xy = math.hypot(ax, ay)
        if a_xy > p.max_acc_xy_mps2:
            k = p.max_acc_xy_mps2 / a_xy
            ax *= k
            ay *= k
        az = min(max(az, -p.max_acc_z_mps2), p.max_acc_z_mps2)
        return ax, ay, az

    def step(self, dt_s: float) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        s, b = self.state, self.body
        self.t_s += dt_s
        if self.landed:
            s.v_world_mps[:] = 0.0
            s.yaw_rate_radps = 0.0
            return
        p = self.params
        cx, cy, cz, r_cmd = self._saturated_command_world_xyz()
        if self._land_hold_xy is not None:
            self._step_land_estimate(dt_s)
            hx, hy = self._land_hold_xy
            cx = p.land_hold_gain * (hx - (b.px + self._land_err[0]))
            cy = p.land_hold_gain * (hy - (b.py + self._land_err[1]))
        wind = self._wind.step(dt_s)
        if s.on_ground:
            # Standing on the ground: wind does not slide the vehicle, only a
            # climb command lifts it off.
            if cz > 0.05:
                s.on_ground = False
            else:
                s.v_world_mps[:] = 0.0
                return
        ax, ay, az = self._velocity_loop(dt_s, cx, cy, cz)
        roll_sp, pitch_sp, thrust_sp = tilt_setpoint(ax, ay, az, b.yaw)
        # The autopilot holds altitude while tilted: the thrust setpoint is |f|, whose
        # vertical part is g + az only once the body has reached the tilt.
        b.step(dt_s, roll_sp, pitch_sp, r_cmd, thrust_sp, wind)
        if b.pz <= 0.0:
            b.pz = 0.0
            b.vx = b.vy = b.vz = 0.0
            b.roll = b.pitch = b.roll_rate = b.pitch_rate = b.yaw_rate = 0.0
            b.thrust_mps2 = G_MPS2
            self._vel_int = (0.0, 0.0, 0.0)
            s.on_ground = True
            if self.touchdown_t_s is None:
                self.touchdown_t_s = self.t_s
        else:
            tilt = math.degrees(b.tilt_rad)
            if tilt > self.max_tilt_deg:
                self.max_tilt_deg = tilt
        s.p_world_m[:] = (b.px, b.py, b.pz)
        s.v_world_mps[:] = (b.vx, b.vy, b.vz)
        s.yaw_rad, s.yaw_rate_radps = b.yaw, b.yaw_rate
        s.roll_rad, s.pitch_rad = b.roll, b.pitch

    def _step_land_estimate(self, dt_s: float) -> None:
        std = self.params.land_hold_noise_m
        if std == 0:
            return
        phi = math.exp(-dt_s / self.params.land_hold_noise_correlation_s)
        k = std * math.sqrt(1 - phi * phi)
        n = self._rng_land.standard_normal(2).tolist()
        self._land_err = [phi * self._land_err[0] + k * n[0], phi * self._land_err[1] + k * n[1]]

    # --- poses -------------------------------------------------------------

    @property
    def R_world_body(self) -> np.ndarray:
        b = self.body
        return R_world_body(b.roll, b.pitch, b.yaw)

    @property
    def T_world_body(self) -> np.ndarray:
        return make_T(self.R_world_body, self.state.p_world_m)

    @property
    def T_world_cam(self) -> np.ndarray:
        T = self.T_world_body @ self.params._T_body_cam
        if self.params.gimbal:
            # The gimbal sits on the body (its position tilts with it) but keeps
            # the camera's rotation level.
            T[:3, :3] = rot_z(self.body.yaw) @ self.params.R_body_cam
        return T

    def velocity_cam_mps(self) -> np.ndarray:
        """Camera velocity (ground frame motion) expressed in the camera frame, for blur, (3,)."""
        R_world_cam = self.T_world_cam[:3, :3]
        return R_world_cam.T @ self.state.v_world_mps

    def angular_velocity_cam_radps(self) -> np.ndarray:
        """The camera's angular velocity in its own frame (body rates through the mount), (3,)."""
        if self.params.gimbal:
            w_body = np.array([0.0, 0.0, self.body.yaw_rate])
        else:
            w_body = np.array(self.body.body_rates_radps())
        return self.params.R_body_cam.T @ w_body
