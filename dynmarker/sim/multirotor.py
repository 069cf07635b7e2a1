"""A multirotor's rigid body under its attitude loop: tilt, thrust lag, drag, gravity.

Frames: world ENU (z up), body FLU (x forward, y left, z up). Attitude is
ZYX Euler, ``R_world_body = Rz(yaw) @ Ry(pitch) @ Rx(roll)``; with FLU a
positive pitch tilts the thrust towards body +x (nose down, flying forward)
and a positive roll towards body -y (right side down, flying right).

What is modelled, all mass-normalised (accelerations, m/s^2):

* the attitude loop of the autopilot (PX4's or ArduPilot's rate + angle
  controllers seen from outside): roll and pitch follow their setpoints as a
  damped second-order system (``att_omega_radps``, ``att_zeta``), yaw rate
  follows its setpoint to first order (``tau_yaw_s``);
* collective thrust follows its setpoint to first order: motor and ESC lag
  (``motor_tau_s``);
* drag on the airspeed (ground velocity minus wind): linear (rotor drag,
  ``drag_linear_per_s``) plus quadratic (the frame, ``drag_quadratic_per_m``).

The state is plain floats and the step explicit (semi-implicit Euler, exact
first-order lags): the simulator steps it at 200 Hz in pure Python, and this
costs a few tens of microseconds a step. ``tests/sim/test_multirotor_vs_rotorpy.py``
checks its response against RotorPy's full multirotor (rotor speeds, aero
wrench, RK45), which costs about 2 s of wall time per simulated second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G_MPS2 = 9.81


@dataclass(frozen=True)
class AirframeParams:
    """The attitude loop, motor lag and drag of a small quadcopter (mass-normalised)."""

    att_omega_radps: float = 12.0  # natural frequency of the roll/pitch response
    att_zeta: float = 0.8
    tau_yaw_s: float = 0.2
    motor_tau_s: float = 0.03
    drag_linear_per_s: float = 0.35
    drag_quadratic_per_m: float = 0.02
    max_tilt_rad: float = math.radians(35.0)
    #: Largest collective thrust, in g (a thrust-to-weight ratio).
    max_thrust_g: float = 2.0

    def __post_init__(self) -> None:
        for name in ("att_omega_radps", "att_zeta", "tau_yaw_s", "motor_tau_s", "max_thrust_g"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.drag_linear_per_s < 0 or self.drag_quadratic_per_m < 0:
            raise ValueError("drag coefficients must be >= 0")
        if not 0 < self.max_tilt_rad < math.pi / 2:
            raise ValueError(f"max_tilt_rad must be in (0, pi/2), got {self.max_tilt_rad}")


def R_world_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Rz(yaw) @ Ry(pitch) @ Rx(roll), (3, 3)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def tilt_setpoint(
    ax_mps2: float, ay_mps2: float, az_mps2: float, yaw_rad: float
) -> tuple[float, float, float]:
    """Roll, pitch (rad) and collective thrust (m/s^2) that give the world
    acceleration (ax, ay, az) at this yaw: the thrust vector is (ax, ay, g + az).

    This is what a PX4/ArduPilot velocity controller does with its
    acceleration setpoint: 1 m/s^2 sideways tilts by atan(1 / 9.81) = 5.8 deg.
    """
    fz = G_MPS2 + az_mps2
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    fx = c * ax_mps2 + s * ay_mps2  # into the heading frame: Rz(-yaw) @ f
    fy = -s * ax_mps2 + c * ay_mps2
    f = math.sqrt(fx * fx + fy * fy + fz * fz)
    roll = math.asin(max(-1.0, min(1.0, -fy / f)))
    pitch = math.atan2(fx, fz)
    return roll, pitch, f


class RigidBody:
    """Position, velocity, attitude and thrust of the vehicle; ``step`` integrates.

    Units: m, m/s, rad, rad/s; ``thrust_mps2`` is thrust over mass.
    """

    def __init__(self, p_world_m, yaw_rad: float, params: AirframeParams | None = None) -> None:
        self.params = params or AirframeParams()
        self.px, self.py, self.pz = (float(v) for v in p_world_m)
        self.vx = self.vy = self.vz = 0.0
        self.roll = self.pitch = 0.0
        self.roll_rate = self.pitch_rate = 0.0
        self.yaw = float(yaw_rad)
        self.yaw_rate = 0.0
        self.thrust_mps2 = G_MPS2  # starts in hover

    def step(
        self,
        dt_s: float,
        roll_sp: float,
        pitch_sp: float,
        yaw_rate_sp: float,
        thrust_sp_mps2: float,
        wind_xyz: tuple[float, float, float],
    ) -> None:
        a = self.params
        lim = a.max_tilt_rad
        roll_sp = min(max(roll_sp, -lim), lim)
        pitch_sp = min(max(pitch_sp, -lim), lim)
        thrust_sp = min(max(thrust_sp_mps2, 0.0), a.max_thrust_g * G_MPS2)
        # Attitude loop: damped second order, semi-implicit (rate first) so it
        # stays stable at omega * dt = 0.06.
        w2, d = a.att_omega_radps**2, 2.0 * a.att_zeta * a.att_omega_radps
        self.roll_rate += dt_s * (w2 * (roll_sp - self.roll) - d * self.roll_rate)
        self.pitch_rate += dt_s * (w2 * (pitch_sp - self.pitch) - d * self.pitch_rate)
        self.roll += dt_s * self.roll_rate
        self.pitch += dt_s * self.pitch_rate
        self.yaw_rate += (1.0 - math.exp(-dt_s / a.tau_yaw_s)) * (yaw_rate_sp - self.yaw_rate)
        self.yaw = math.remainder(self.yaw + self.yaw_rate * dt_s, 2.0 * math.pi)
        self.thrust_mps2 += (1.0 - math.exp(-dt_s / a.motor_tau_s)) * (thrust_sp - self.thrust_mps2)
        # Thrust along body z: Rz(yaw) @ (sin p cos r, -sin r, cos p cos r).
        cr, sr = math.cos(self.roll), math.sin(self.roll)
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        bx, by, bz = sp * cr, -sr, cp * cr
        T = self.thrust_mps2
        # Drag on the airspeed.
        ux, uy, uz = self.vx - wind_xyz[0], self.vy - wind_xyz[1], self.vz - wind_xyz[2]
        k = a.drag_linear_per_s + a.drag_quadratic_per_m * math.sqrt(ux * ux + uy * uy + uz * uz)
        ax = T * (cy * bx - sy * by) - k * ux
        ay = T * (sy * bx + cy * by) - k * uy
        az = T * bz - G_MPS2 - k * uz
        self.vx += ax * dt_s
        self.vy += ay * dt_s
        self.vz += az * dt_s
        self.px += self.vx * dt_s
        self.py += self.vy * dt_s
        self.pz += self.vz * dt_s

    @property
    def tilt_rad(self) -> float:
        """Angle between body z and world z."""
        return math.acos(max(-1.0, min(1.0, math.cos(self.roll) * math.cos(self.pitch))))

    def body_rates_radps(self) -> tuple[float, float, float]:
        """Angular velocity in the body frame (FLU) from the Euler rates, rad/s."""
        sr, cr = math.sin(self.roll), math.cos(self.roll)
        sp, cp = math.sin(self.pitch), math.cos(self.pitch)
        dr, dp, dy = self.roll_rate, self.pitch_rate, self.yaw_rate
        return (dr - dy * sp, dp * cr + dy * cp * sr, -dp * sr + dy * cp * cr)
