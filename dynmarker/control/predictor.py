"""Observer / predictor for the video delay: a Kalman filter on the relative pose.

The paper bridged its WiFi delay with an observer and a predictor; here the
delay is mostly the video latency. The state is the camera's position in the
marker frame and its yaw about the marker normal, plus a velocity:

    x = [p_marker_cam (3), yaw, v_d (3), yaw_rate_d],   p' = u + v_d,  yaw' = r + yaw_rate_d

where u, r are the commanded velocity and yaw rate (marker frame; zero-order
hold between commands) and v_d, yaw_rate_d a constant-velocity residual
(wind, tracking lag, a moving screen — and the whole velocity when no
commands are given: then it is a plain constant-velocity filter). Measurements
are dated by their capture time; ``predict(now_s)`` carries the estimate from
the last capture time to ``now`` with the commands flown meanwhile.

yaw is the rotation of the camera about the marker's z axis, 0 when image x
is along the marker's x. WhyCon measurements update the position only.

The four axes (x, y, z, yaw) never couple: F, Q and H = [I 0] act on each
(position, velocity) pair alone and the initial covariance is diagonal, so the
8-state filter is four 2-state filters; they run on plain floats (the filter
steps every frame, where numpy's per-call overhead was most of its cost).
``x`` and ``P`` give the full (8,) state and (8, 8) covariance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dynmarker.geometry.transforms import wrap_angle_rad

#: One axis of the filter: position (or yaw), velocity and the 2×2 covariance
#: [[pp, pv], [vp, vv]] (kept as four numbers: the propagation need not be symmetric).
_Axis = list  # [pos, vel, pp, pv, vp, vv]


@dataclass(frozen=True)
class PosePrediction:
    """The relative pose at ``t_s``: camera position in the marker frame (3,), yaw
    about the marker normal, velocity (3,) and yaw rate, and the predicted
    ``T_cam_marker`` (4, 4) (the last measured tilt, the predicted yaw and position).
    ``latency_s``: how far it was carried past the last measurement."""

    t_s: float
    p_marker_cam_m: np.ndarray
    yaw_rad: float
    v_marker_mps: np.ndarray
    yaw_rate_radps: float
    T_cam_marker: np.ndarray
    covariance: np.ndarray  # (8, 8)
    latency_s: float


def yaw_of_T_cam_marker(T_cam_marker: np.ndarray) -> float:
    """Yaw of the camera about the marker's z axis, from R_marker_cam (exact for a level camera)."""
    R_marker_cam = np.asarray(T_cam_marker, dtype=np.float64)[:3, :3].T
    return math.atan2(R_marker_cam[1, 0], R_marker_cam[0, 0])


def _rot_z_rows(angle_rad: float) -> tuple[tuple[float, float, float], ...]:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def _mat_mul(A, B) -> tuple[tuple[float, float, float], ...]:
    """A @ B of two 3×3 row tuples."""
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return tuple(
        (
            a0 * b00 + a1 * b10 + a2 * b20,
            a0 * b01 + a1 * b11 + a2 * b21,
            a0 * b02 + a1 * b12 + a2 * b22,
        )
        for a0, a1, a2 in A
    )


class RelativePosePredictor:
    """Constant-velocity Kalman filter on (position, yaw) with commanded velocities as input.

    Noise settings: ``accel_noise_mps2`` / ``yaw_accel_noise_radps2`` — white
    acceleration driving the residual velocity; ``pos_noise_m`` /
    ``yaw_noise_rad`` — measurement standard deviations.
    """

    def __init__(
        self,
        *,
        accel_noise_mps2: float = 0.5,
        yaw_accel_noise_radps2: float = 0.5,
        pos_noise_m: float = 0.02,
        yaw_noise_rad: float = 0.03,
        initial_velocity_std_mps: float = 0.5,
        max_history: int = 512,
    ) -> None:
        for name, v in (
            ("accel_noise_mps2", accel_noise_mps2),
            ("yaw_accel_noise_radps2", yaw_accel_noise_radps2),
            ("pos_noise_m", pos_noise_m),
            ("yaw_noise_rad", yaw_noise_rad),
            ("initial_velocity_std_mps", initial_velocity_std_mps),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v}")
        self.accel_noise = accel_noise_mps2
        self.yaw_accel_noise = yaw_accel_noise_radps2
        self.pos_noise = pos_noise_m
        self.yaw_noise = yaw_noise_rad
        self.v0_std = initial_velocity_std_mps
        self.max_history = max_history
        #: Per axis (x, y, z, yaw): [pos, vel, pp, pv, vp, vv]; None before the first update.
        self._axes: list[_Axis] | None = None
        self.t_s: float | None = None
        self._R_marker_cam_tilt = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        self._commands: list[tuple[float, tuple[float, float, float], float]] = []

    @property
    def initialised(self) -> bool:
        return self._axes is not None

    @property
    def x(self) -> np.ndarray | None:
        """The state [p_marker_cam (3), yaw, v_d (3), yaw_rate_d], (8,); None before an update."""
        return None if self._axes is None else _state_array(self._axes)

    @property
    def P(self) -> np.ndarray | None:
        """The state covariance (8, 8); None before an update."""
        return None if self._axes is None else _covariance_array(self._axes)

    # -- inputs ---------------------------------------------------------------------

    def commanded(
        self, t_s: float, velocity_marker_mps: np.ndarray, yaw_rate_radps: float = 0.0
    ) -> None:
        """Log the velocity command in effect from ``t_s`` on (marker frame, m/s; yaw rate
        about the marker normal, rad/s). Commands must come in time order."""
        u = np.asarray(velocity_marker_mps, dtype=np.float64).reshape(-1)
        if u.shape != (3,) or not np.isfinite(u).all() or not math.isfinite(yaw_rate_radps):
            raise ValueError(f"velocity_marker_mps: expected finite shape (3,), got {u.shape}")
        if self._commands and t_s < self._commands[-1][0]:
            raise ValueError(
                f"command at {t_s} is older than the last one ({self._commands[-1][0]})"
            )
        self._commands.append((float(t_s), tuple(u.tolist()), float(yaw_rate_radps)))
        if len(self._commands) > self.max_history:
            del self._commands[: len(self._commands) - self.max_history]

    def _command_integral(self, t_a: float, t_b: float) -> tuple[list[float], float]:
        """∫ u dt and ∫ r dt over [t_a, t_b] from the zero-order-hold command log."""
        dp, dyaw = [0.0, 0.0, 0.0], 0.0
        cmds = self._commands
        for i, (t_i, u, r) in enumerate(cmds):
            t_next = cmds[i + 1][0] if i + 1 < len(cmds) else math.inf
            lo, hi = max(t_a, t_i), min(t_b, t_next)
            if hi > lo:
                h = hi - lo
                dp[0] += u[0] * h
                dp[1] += u[1] * h
                dp[2] += u[2] * h
                dyaw += r * h
        return dp, dyaw

    def _propagate(self, axes: list[_Axis], t_a: float, t_b: float, override=None):
        """The axes carried from t_a to t_b (new lists; the inputs are left alone)."""
        dt = t_b - t_a
        if dt <= 0:
            return [list(a) for a in axes]
        if override is None:
            dp, dyaw = self._command_integral(t_a, t_b)
        else:
            dp, dyaw = [u * dt for u in override[0]], override[1] * dt
        # white-acceleration process noise per axis: [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] q
        q4, q3, q2 = dt**4 / 4, dt**3 / 2, dt**2
        q_pos = self.accel_noise**2
        q_yaw = self.yaw_accel_noise**2
        out = []
        for i, (p, v, pp, pv, vp, vv) in enumerate(axes):
            q = q_pos if i < 3 else q_yaw
            # x = F x with F = [[1, dt], [0, 1]]; P = F P Fᵀ + Q
            p = p + dt * v
            p = p + dp[i] if i < 3 else wrap_angle_rad(p + dyaw)
            fpp, fpv = pp + dt * vp, pv + dt * vv
            out.append(
                [p, v, fpp + dt * fpv + q * q4, fpv + q * q3, vp + dt * vv + q * q3, vv + q * q2]
            )
        return out

    # -- filter ---------------------------------------------------------------------

    def update(
        self,
        T_cam_marker: np.ndarray,
        t_capture_s: float,
        *,
        yaw_observable: bool = True,
        pos_noise_m: tuple[float, float, float] | None = None,
    ) -> bool:
        """Fuse one measured pose captured at ``t_capture_s``. Returns False (and ignores
        it) when it is older than the last fused measurement. ``pos_noise_m``: this
        measurement's position standard deviations (x, y, z in the marker frame, m)
        when they are not the filter's ``pos_noise_m`` (a beacon fix is coarser)."""
        T = np.asarray(T_cam_marker, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"T_cam_marker: expected a finite (4, 4) transform, got {T.shape}")
        if not math.isfinite(t_capture_s):
            raise ValueError(f"t_capture_s must be finite, got {t_capture_s}")
        r0, r1, r2, _ = T.tolist()
        # R_marker_cam = R_cam_markerᵀ; p_marker_cam = -R_marker_cam t_cam_marker
        R_mc = ((r0[0], r1[0], r2[0]), (r0[1], r1[1], r2[1]), (r0[2], r1[2], r2[2]))
        t = (r0[3], r1[3], r2[3])
        p = [-(row[0] * t[0] + row[1] * t[1] + row[2] * t[2]) for row in R_mc]
        yaw = math.atan2(R_mc[1][0], R_mc[0][0])
        if pos_noise_m is None:
            r_xyz = (self.pos_noise**2,) * 3
        else:
            if len(pos_noise_m) != 3 or not all(math.isfinite(v) and v > 0 for v in pos_noise_m):
                raise ValueError(f"pos_noise_m: expected 3 positive numbers, got {pos_noise_m}")
            r_xyz = tuple(v * v for v in pos_noise_m)
        if self._axes is None:
            var0 = list(r_xyz) + [1e3 if not yaw_observable else self.yaw_noise**2]
            pos0 = p + [yaw if yaw_observable else 0.0]
            v0 = self.v0_std**2
            self._axes = [[pos0[i], 0.0, var0[i], 0.0, 0.0, v0] for i in range(4)]
            self.t_s = t_capture_s
            self._set_tilt(R_mc, yaw)
            return True
        if t_capture_s < self.t_s:
            return False
        axes = self._propagate(self._axes, self.t_s, t_capture_s)
        z = p + [yaw]
        r_yaw = self.yaw_noise**2
        for i in range(4 if yaw_observable else 3):
            ax = axes[i]
            pos, vel, pp, pv, vp, vv = ax
            y = z[i] - pos
            if i == 3:
                y = wrap_angle_rad(y)
            s_inv = 1.0 / (pp + (r_xyz[i] if i < 3 else r_yaw))
            k_p, k_v = pp * s_inv, vp * s_inv
            pos, vel = pos + k_p * y, vel + k_v * y
            if i == 3:
                pos = wrap_angle_rad(pos)
            # P = (I - K H) P, then symmetrised
            a, b = (1.0 - k_p) * pp, (1.0 - k_p) * pv
            c, d = vp - k_v * pp, vv - k_v * pv
            sym = 0.5 * (b + c)
            axes[i] = [pos, vel, a, sym, sym, d]
        for i in range(3 if yaw_observable else 4, 4):
            # not measured (the yaw, for WhyCon): only symmetrised and wrapped
            pos, vel, pp, pv, vp, vv = axes[i]
            sym = 0.5 * (pv + vp)
            axes[i] = [wrap_angle_rad(pos), vel, pp, sym, sym, vv]
        self._axes, self.t_s = axes, float(t_capture_s)
        self._set_tilt(R_mc, yaw)
        # commands older than the filter time are no longer needed (keep the one in effect)
        while len(self._commands) >= 2 and self._commands[1][0] <= self.t_s:
            self._commands.pop(0)
        return True

    def _set_tilt(self, R_marker_cam, measured_yaw: float) -> None:
        # keep the measured roll/pitch only; the yaw comes from the filter
        self._R_marker_cam_tilt = _mat_mul(_rot_z_rows(-measured_yaw), R_marker_cam)

    def predict(
        self,
        now_s: float,
        commanded_velocity_marker_mps: np.ndarray | None = None,
        commanded_yaw_rate_radps: float = 0.0,
    ) -> PosePrediction:
        """The relative pose at ``now_s``. The commands flown since the last measurement
        come from the log (``commanded``), or, if ``commanded_velocity_marker_mps`` is
        given, that one command is taken as flown over the whole interval."""
        if self._axes is None:
            raise ValueError("predict() before the first update(): nothing to predict from")
        if not math.isfinite(now_s):
            raise ValueError(f"now_s must be finite, got {now_s}")
        override = None
        if commanded_velocity_marker_mps is not None:
            u = np.asarray(commanded_velocity_marker_mps, dtype=np.float64).reshape(-1)
            if u.shape != (3,):
                raise ValueError(
                    f"commanded_velocity_marker_mps: expected shape (3,), got {u.shape}"
                )
            override = (tuple(u.tolist()), float(commanded_yaw_rate_radps))
        axes = self._propagate(self._axes, self.t_s, now_s, override)
        if override is not None:
            u_now, r_now = override
        else:
            u_now, r_now = self._command_at(now_s)
        px, py, pz, yaw = (a[0] for a in axes)
        R = _mat_mul(_rot_z_rows(yaw), self._R_marker_cam_tilt)  # R_marker_cam
        # T_cam_marker = inv(T_marker_cam): [Rᵀ, -Rᵀ p]
        T_cam_marker = np.array(
            [
                [R[0][0], R[1][0], R[2][0], -(R[0][0] * px + R[1][0] * py + R[2][0] * pz)],
                [R[0][1], R[1][1], R[2][1], -(R[0][1] * px + R[1][1] * py + R[2][1] * pz)],
                [R[0][2], R[1][2], R[2][2], -(R[0][2] * px + R[1][2] * py + R[2][2] * pz)],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        return PosePrediction(
            t_s=float(now_s),
            p_marker_cam_m=np.array([px, py, pz]),
            yaw_rad=float(yaw),
            v_marker_mps=np.array([axes[i][1] + u_now[i] for i in range(3)]),
            yaw_rate_radps=float(axes[3][1] + r_now),
            T_cam_marker=T_cam_marker,
            covariance=_covariance_array(axes),
            latency_s=float(now_s - self.t_s),
        )

    def _command_at(self, t_s: float) -> tuple[tuple[float, float, float], float]:
        u, r = (0.0, 0.0, 0.0), 0.0
        for t_i, u_i, r_i in self._commands:
            if t_i <= t_s:
                u, r = u_i, r_i
        return u, r


#: Where each axis' covariance entries (pp, pv, vp, vv) go in the (8, 8) matrix.
_COV_ROWS = np.array([[i, i, i + 4, i + 4] for i in range(4)]).ravel()
_COV_COLS = np.array([[i, i + 4, i, i + 4] for i in range(4)]).ravel()


def _state_array(axes: list[_Axis]) -> np.ndarray:
    return np.array([a[0] for a in axes] + [a[1] for a in axes])


def _covariance_array(axes: list[_Axis]) -> np.ndarray:
    P = np.zeros((8, 8))
    P[_COV_ROWS, _COV_COLS] = [v for a in axes for v in a[2:]]
    return P
