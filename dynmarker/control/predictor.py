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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dynmarker.geometry.transforms import inv_T, make_T, rot_z, wrap_angle_rad

_EYE8 = np.eye(8)
#: Where dt goes in the state transition F = [[I, dt I], [0, I]] (position/yaw from velocity).
_F_DT_INDEX = (np.arange(4), np.arange(4) + 4)
#: The process noise entries of the three position axes: (i, i), (i, i+4) and (i+4, i), (i+4, i+4).
_Q_DIAG_POS = (np.arange(3), np.arange(3))
_Q_CROSS_POS = (np.r_[0:3, 4:7], np.r_[4:7, 0:3])
_Q_VEL_POS = (np.arange(4, 7), np.arange(4, 7))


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
        # Measurement noise covariances, position + yaw and position only.
        self._Rn_pos_yaw = np.diag([pos_noise_m**2] * 3 + [yaw_noise_rad**2])
        self._Rn_pos = np.eye(3) * pos_noise_m**2
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.t_s: float | None = None
        self._R_marker_cam_tilt = np.eye(3)
        self._commands: list[tuple[float, np.ndarray, float]] = []

    @property
    def initialised(self) -> bool:
        return self.x is not None

    # -- inputs ---------------------------------------------------------------------

    def commanded(
        self, t_s: float, velocity_marker_mps: np.ndarray, yaw_rate_radps: float = 0.0
    ) -> None:
        """Log the velocity command in effect from ``t_s`` on (marker frame, m/s; yaw rate
        about the marker normal, rad/s). Commands must come in time order."""
        u = np.asarray(velocity_marker_mps, dtype=np.float64).reshape(-1)
        if u.shape != (3,) or not np.all(np.isfinite(u)) or not math.isfinite(yaw_rate_radps):
            raise ValueError(f"velocity_marker_mps: expected finite shape (3,), got {u.shape}")
        if self._commands and t_s < self._commands[-1][0]:
            raise ValueError(
                f"command at {t_s} is older than the last one ({self._commands[-1][0]})"
            )
        self._commands.append((float(t_s), u, float(yaw_rate_radps)))
        if len(self._commands) > self.max_history:
            del self._commands[: len(self._commands) - self.max_history]

    def _command_integral(self, t_a: float, t_b: float) -> tuple[np.ndarray, float]:
        """∫ u dt and ∫ r dt over [t_a, t_b] from the zero-order-hold command log."""
        dp, dyaw = np.zeros(3), 0.0
        cmds = self._commands
        for i, (t_i, u, r) in enumerate(cmds):
            t_next = cmds[i + 1][0] if i + 1 < len(cmds) else math.inf
            lo, hi = max(t_a, t_i), min(t_b, t_next)
            if hi > lo:
                dp += u * (hi - lo)
                dyaw += r * (hi - lo)
        return dp, dyaw

    def _propagate(self, x: np.ndarray, P: np.ndarray, t_a: float, t_b: float, override=None):
        dt = t_b - t_a
        if dt <= 0:
            return x.copy(), P.copy()
        if override is None:
            dp, dyaw = self._command_integral(t_a, t_b)
        else:
            dp, dyaw = override[0] * dt, override[1] * dt
        F = _EYE8.copy()
        F[_F_DT_INDEX] = dt
        x = F @ x
        x[0:3] += dp
        x[3] = wrap_angle_rad(x[3] + dyaw)
        # white-acceleration process noise per axis: [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] q
        q_pos = self.accel_noise**2
        q_yaw = self.yaw_accel_noise**2
        q4, q3, q2 = dt**4 / 4, dt**3 / 2, dt**2
        Q = np.zeros((8, 8))
        Q[_Q_DIAG_POS] = q_pos * q4
        Q[3, 3] = q_yaw * q4
        Q[_Q_CROSS_POS] = q_pos * q3
        Q[3, 7] = Q[7, 3] = q_yaw * q3
        Q[_Q_VEL_POS] = q_pos * q2
        Q[7, 7] = q_yaw * q2
        return x, F @ P @ F.T + Q

    # -- filter ---------------------------------------------------------------------

    def update(
        self,
        T_cam_marker: np.ndarray,
        t_capture_s: float,
        *,
        yaw_observable: bool = True,
    ) -> bool:
        """Fuse one measured pose captured at ``t_capture_s``. Returns False (and ignores
        it) when it is older than the last fused measurement."""
        T = np.asarray(T_cam_marker, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"T_cam_marker: expected a finite (4, 4) transform, got {T.shape}")
        if not math.isfinite(t_capture_s):
            raise ValueError(f"t_capture_s must be finite, got {t_capture_s}")
        T_marker_cam = inv_T(T)
        p = T_marker_cam[:3, 3]
        yaw = yaw_of_T_cam_marker(T)
        if self.x is None:
            self.x = np.concatenate([p, [yaw if yaw_observable else 0.0], np.zeros(4)])
            big = 1e3 if not yaw_observable else self.yaw_noise**2
            self.P = np.diag([self.pos_noise**2] * 3 + [big] + [self.v0_std**2] * 4)
            self.t_s = t_capture_s
            self._set_tilt(T_marker_cam[:3, :3], yaw)
            return True
        if t_capture_s < self.t_s:
            return False
        x, P = self._propagate(self.x, self.P, self.t_s, t_capture_s)
        # H = [I 0] picks the first m states (position, and yaw when observed); the
        # products with H are written as the slices they are (exact, same numbers).
        if yaw_observable:
            m = 4
            z = np.concatenate([p, [yaw]])
            y = z - x[:4]
            y[3] = wrap_angle_rad(y[3])
            Rn = self._Rn_pos_yaw
        else:
            m = 3
            y = p - x[:3]
            Rn = self._Rn_pos
        S = P[:m, :m] + Rn
        K = np.ascontiguousarray(P[:, :m]) @ np.linalg.inv(S)
        x = x + K @ y
        x[3] = wrap_angle_rad(x[3])
        I_KH = _EYE8.copy()
        I_KH[:, :m] -= K
        P = I_KH @ P
        self.x, self.P, self.t_s = x, 0.5 * (P + P.T), float(t_capture_s)
        self._set_tilt(T_marker_cam[:3, :3], yaw)
        # commands older than the filter time are no longer needed (keep the one in effect)
        while len(self._commands) >= 2 and self._commands[1][0] <= self.t_s:
            self._commands.pop(0)
        return True

    def _set_tilt(self, R_marker_cam: np.ndarray, measured_yaw: float) -> None:
        # keep the measured roll/pitch only; the yaw comes from the filter
        self._R_marker_cam_tilt = rot_z(-measured_yaw) @ R_marker_cam

    def predict(
        self,
        now_s: float,
        commanded_velocity_marker_mps: np.ndarray | None = None,
        commanded_yaw_rate_radps: float = 0.0,
    ) -> PosePrediction:
        """The relative pose at ``now_s``. The commands flown since the last measurement
        come from the log (``commanded``), or, if ``commanded_velocity_marker_mps`` is
        given, that one command is taken as flown over the whole interval."""
        if self.x is None:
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
            override = (u, float(commanded_yaw_rate_radps))
        x, P = self._propagate(self.x, self.P, self.t_s, now_s, override)
        if override is not None:
            u_now, r_now = override
        else:
            u_now, r_now = self._command_at(now_s)
        R_marker_cam = rot_z(x[3]) @ self._R_marker_cam_tilt
        T_cam_marker = inv_T(make_T(R_marker_cam, x[0:3]))
        return PosePrediction(
            t_s=float(now_s),
            p_marker_cam_m=x[0:3].copy(),
            yaw_rad=float(x[3]),
            v_marker_mps=x[4:7] + u_now,
            yaw_rate_radps=float(x[7] + r_now),
            T_cam_marker=T_cam_marker,
            covariance=P,
            latency_s=float(now_s - self.t_s),
        )

    def _command_at(self, t_s: float) -> tuple[np.ndarray, float]:
        u, r = np.zeros(3), 0.0
        for t_i, u_i, r_i in self._commands:
            if t_i <= t_s:
                u, r = u_i, r_i
        return u, r
