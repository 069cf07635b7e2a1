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

from dynmarker.geometry.transforms import make_T, rot_z
from dynmarker.geometry.vec3 import (
    Vec3,
    cross,
    mat_matT,
    mat_vec,
    matT_vec,
    rotvec,
    saturated,
    split_T,
)

#: A camera looking straight down from an FRD body (x forward, y right, z down):
#: image x = body right, image y = body backward (the image top points forward),
#: optical axis = body down. Camera at the body origin.
T_BODY_CAM_DOWN_FRD = make_T(
    np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3)
)


def check_T(name: str, T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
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


def pbvs_twist_xyz(
    T_cam_marker: np.ndarray, T_cstar_marker: np.ndarray, gains: PbvsGains, yaw_observable: bool
) -> tuple[Vec3, Vec3]:
    """``pbvs_twist`` on validated transforms, as float tuples (v_cam_mps, w_cam_radps)."""
    v, w = pbvs_raw_twist_xyz(T_cam_marker, T_cstar_marker, gains, yaw_observable)
    return saturated(v, gains.v_max_mps), saturated(w, gains.w_max_radps)


def pbvs_raw_twist_xyz(
    T_cam_marker: np.ndarray, T_cstar_marker: np.ndarray, gains: PbvsGains, yaw_observable: bool
) -> tuple[Vec3, Vec3]:
    """The law before saturation, as float tuples (v_cam_mps, w_cam_radps).

    For callers that replace a part of v before the cap: capping the whole v by
    its norm first lets a part they then drop shrink the rest (a descent from
    10 m has 8 m of height error along the normal, and the cap scaled the lateral
    correction down ~10x with it)."""
    R_cm, t_cm = split_T(T_cam_marker)
    R_sm, t_sm = split_T(T_cstar_marker)
    # T_cstar_cam = T_cstar_marker @ inv(T_cam_marker)
    R = mat_matT(R_sm, R_cm)
    Rt = mat_vec(R, t_cm)
    t = (t_sm[0] - Rt[0], t_sm[1] - Rt[1], t_sm[2] - Rt[2])
    lv, lw = gains.lambda_v, gains.lambda_w
    Rtt = matT_vec(R, t)
    v = (-lv * Rtt[0], -lv * Rtt[1], -lv * Rtt[2])
    u = rotvec(R)
    w = (-lw * u[0], -lw * u[1], -lw * u[2])
    if not yaw_observable:
        n_cam = (R_cm[0][2], R_cm[1][2], R_cm[2][2])
        d = w[0] * n_cam[0] + w[1] * n_cam[1] + w[2] * n_cam[2]
        w = (w[0] - d * n_cam[0], w[1] - d * n_cam[1], w[2] - d * n_cam[2])
    return v, w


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
    T_cam_marker = check_T("T_cam_marker", T_cam_marker)
    T_cstar_marker = check_T("T_cstar_marker", T_cstar_marker)
    v, w = pbvs_twist_xyz(T_cam_marker, T_cstar_marker, gains, yaw_observable)
    return CameraTwist(np.array(v), np.array(w))


class MountTwist:
    """Twist conversions for one fixed, validated camera mount ``T_body_cam`` (4, 4).

    The same maths as ``camera_twist_to_body`` / ``body_to_camera_twist``, with the
    mount split once, for callers that convert every control step.
    """

    def __init__(self, T_body_cam: np.ndarray) -> None:
        self.T_body_cam = check_T("T_body_cam", T_body_cam)
        self._R_body_cam, self._t_body_cam_m = split_T(self.T_body_cam)

    def to_body_xyz(self, v_cam_mps: Vec3, w_cam_radps: Vec3) -> tuple[Vec3, Vec3]:
        """Camera twist → (v_body_mps, w_body_radps) as float tuples."""
        R, r = self._R_body_cam, self._t_body_cam_m
        w_body = mat_vec(R, w_cam_radps)
        Rv = mat_vec(R, v_cam_mps)
        c = cross(w_body, r)
        return (Rv[0] - c[0], Rv[1] - c[1], Rv[2] - c[2]), w_body

    def to_camera_xyz(self, v_body_mps: Vec3, w_body_radps: Vec3) -> tuple[Vec3, Vec3]:
        """Body twist → (v_cam_mps, w_cam_radps) as float tuples."""
        R, r = self._R_body_cam, self._t_body_cam_m
        c = cross(w_body_radps, r)
        v = (v_body_mps[0] + c[0], v_body_mps[1] + c[1], v_body_mps[2] + c[2])
        return matT_vec(R, v), matT_vec(R, w_body_radps)


def _vec3(name: str, x) -> Vec3:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {np.shape(x)}")
    return tuple(a.tolist())  # type: ignore[return-value]


def camera_twist_to_body(
    twist: CameraTwist, T_body_cam: np.ndarray = T_BODY_CAM_DOWN_FRD
) -> tuple[np.ndarray, np.ndarray]:
    """Camera twist → (v_body_mps (3,), w_body_radps (3,)) of the body origin, body frame.

    The camera sits at t_body_cam on the rigid body: v_cam = v_body + ω × t_body_cam.
    """
    mount = MountTwist(T_body_cam)
    v, w = mount.to_body_xyz(
        _vec3("v_cam_mps", twist.v_cam_mps), _vec3("w_cam_radps", twist.w_cam_radps)
    )
    return np.array(v), np.array(w)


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
    mount = MountTwist(T_body_cam)
    v, w = mount.to_camera_xyz(_vec3("v_body_mps", v_body_mps), _vec3("w_body_radps", w_body_radps))
    return CameraTwist(np.array(v), np.array(w))


def camera_position_marker_xyz(T_cam_marker: np.ndarray) -> Vec3:
    R, t = split_T(T_cam_marker)
    p = matT_vec(R, t)
    return (-p[0], -p[1], -p[2])


def camera_position_marker_m(T_cam_marker: np.ndarray) -> np.ndarray:
    """The camera's position in the marker frame, metres, shape (3,). A camera above a
    screen lying face up has a negative z (the marker's z points into the screen)."""
    T = check_T("T_cam_marker", T_cam_marker)
    return np.array(camera_position_marker_xyz(T))
