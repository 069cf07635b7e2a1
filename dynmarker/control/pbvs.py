"""Position-based visual servoing: the paper's decoupled law (section II.B), pure math.

With the desired camera frame c* and the current camera frame c, the
feature is s = (c*t_c, θu) with R = c*R_c and s* = 0; the law is

    v_c = −λ_v · Rᵀ · c*t_c,      ω_c = −λ_ω · θu

in the current camera frame. All poses come as ``T_cam_marker`` (the marker
frame: screen centre, x right, y down the screen, z into the screen, metres).

WhyCon gives no yaw: when ``yaw_observable`` is False the component of ω_c
about the marker normal is set to zero (the translation part does not depend
on the unknown yaw: v_c = λ_v · (t_cam_marker − R_cam_marker · t_marker_cstar)
only uses the marker normal for a desired pose on the marker axis).

The vehicle flies body velocities: ``camera_twist_to_body`` moves a camera
twist to the body origin with the known mounting ``T_body_cam``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dynmarker.geometry.transforms import R_to_rotvec, inv_T, make_T, rot_z

#: A camera looking straight down from an FRD body (x forward, y right, z down):
#: image x = body right, image y = body backward (the image top points forward),
#: optical axis = body down. Camera at the body origin.
T_BODY_CAM_DOWN_FRD = make_T(
    np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3)
)


def _check_T(name: str, T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: expected a finite (4, 4) transform, got shape {T.shape}")
    return T


@dataclass(frozen=True)
class PbvsGains:
    """Gains λ (1/s) and saturation: the norm of v (m/s) and of ω (rad/s) are capped."""

    lambda_v: float = 0.8
    lambda_w: float = 0.8
    v_max_mps: float = 1.0
    w_max_radps: float = 0.8

    def __post_init__(self) -> None:
        for name in ("lambda_v", "lambda_w", "v_max_mps", "w_max_radps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v}")


@dataclass(frozen=True)
class CameraTwist:
    """Velocity of the camera in its own frame: ``v_cam_mps`` (3,), ``w_cam_radps`` (3,)."""

    v_cam_mps: np.ndarray
    w_cam_radps: np.ndarray


@dataclass(frozen=True)
class BodyVelocity:
    """Velocity setpoint of the vehicle in its body frame (the frame of ``T_body_cam``;
    with ``T_BODY_CAM_DOWN_FRD`` x forward, y right, z down): ``v_body_mps`` (3,)
    and the yaw rate about body z, ``yaw_rate_radps``."""

    v_body_mps: np.ndarray
    yaw_rate_radps: float


def desired_T_cstar_marker(hover_height_m: float, yaw_rad: float = 0.0) -> np.ndarray:
    """The desired camera pose: ``hover_height_m`` above the marker centre, looking
    straight down (optical axis along the marker's z, into the screen), turned by
    ``yaw_rad`` about that axis (0: image x along the marker's x). Returns T_cstar_marker."""
    if not (math.isfinite(hover_height_m) and hover_height_m > 0):
        raise ValueError(f"hover_height_m must be positive, got {hover_height_m}")
    R_marker_cstar = rot_z(yaw_rad)
    return make_T(R_marker_cstar.T, np.array([0.0, 0.0, hover_height_m]))


def _saturate(x: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(x))
    return x * (limit / n) if n > limit else x


def pbvs_twist(
    T_cam_marker: np.ndarray,
    T_cstar_marker: np.ndarray,
    gains: PbvsGains | None = None,
    *,
    yaw_observable: bool = True,
) -> CameraTwist:
    """The decoupled PBVS law: camera twist (in the current camera frame) that drives
    the camera to c*. Saturated by norm; ω about the marker normal is zero when the
    yaw is not observable (WhyCon)."""
    gains = gains or PbvsGains()
    T_cam_marker = _check_T("T_cam_marker", T_cam_marker)
    T_cstar_marker = _check_T("T_cstar_marker", T_cstar_marker)
    T_cstar_cam = T_cstar_marker @ inv_T(T_cam_marker)
    R = T_cstar_cam[:3, :3]
    t = T_cstar_cam[:3, 3]
    v = -gains.lambda_v * (R.T @ t)
    w = -gains.lambda_w * R_to_rotvec(R)
    if not yaw_observable:
        n_cam = T_cam_marker[:3, 2]
        w = w - float(w @ n_cam) * n_cam
    return CameraTwist(_saturate(v, gains.v_max_mps), _saturate(w, gains.w_max_radps))


def camera_twist_to_body(
    twist: CameraTwist, T_body_cam: np.ndarray = T_BODY_CAM_DOWN_FRD
) -> tuple[np.ndarray, np.ndarray]:
    """Camera twist → (v_body_mps (3,), w_body_radps (3,)) of the body origin, body frame.

    The camera sits at t_body_cam on the rigid body: v_cam = v_body + ω × t_body_cam.
    """
    T_body_cam = _check_T("T_body_cam", T_body_cam)
    R = T_body_cam[:3, :3]
    r = T_body_cam[:3, 3]
    w_body = R @ twist.w_cam_radps
    v_body = R @ twist.v_cam_mps - np.cross(w_body, r)
    return v_body, w_body


def body_velocity(twist: CameraTwist, T_body_cam: np.ndarray = T_BODY_CAM_DOWN_FRD) -> BodyVelocity:
    """A multirotor setpoint from a camera twist: body linear velocity and yaw rate
    (roll and pitch rates are dropped: a multirotor tilts to accelerate, it cannot
    hold them)."""
    v_body, w_body = camera_twist_to_body(twist, T_body_cam)
    return BodyVelocity(v_body, float(w_body[2]))


def body_to_camera_twist(
    v_body_mps: np.ndarray,
    w_body_radps: np.ndarray,
    T_body_cam: np.ndarray = T_BODY_CAM_DOWN_FRD,
) -> CameraTwist:
    """Inverse of ``camera_twist_to_body``: body twist → camera twist in the camera frame."""
    T_body_cam = _check_T("T_body_cam", T_body_cam)
    R = T_body_cam[:3, :3]
    r = T_body_cam[:3, 3]
    w_b = np.asarray(w_body_radps, dtype=np.float64).reshape(3)
    v_b = np.asarray(v_body_mps, dtype=np.float64).reshape(3)
    return CameraTwist(R.T @ (v_b + np.cross(w_b, r)), R.T @ w_b)


def camera_position_marker_m(T_cam_marker: np.ndarray) -> np.ndarray:
    """The camera's position in the marker frame, metres, shape (3,). A camera above a
    screen lying face up has a negative z (the marker's z points into the screen)."""
    T = _check_T("T_cam_marker", T_cam_marker)
    return -T[:3, :3].T @ T[:3, 3]
