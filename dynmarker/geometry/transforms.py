"""Homogeneous transforms. ``T_a_b`` maps points of frame b into frame a: p_a = T_a_b @ p_b."""

from __future__ import annotations

import math

import numpy as np

#: Copied for every new transform: cheaper than building an identity each call.
_EYE4 = np.eye(4)


def _check(name: str, a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    return a


def make_T(R_a_b: np.ndarray, t_a_b: np.ndarray) -> np.ndarray:
    """4×4 transform from a rotation (3, 3) and a translation (3,)."""
    R = _check("R_a_b", R_a_b, (3, 3))
    t = _check("t_a_b", np.ravel(t_a_b), (3,))
    T = _EYE4.copy()
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def inv_T(T_a_b: np.ndarray) -> np.ndarray:
    """T_b_a from T_a_b, using the rotation's transpose (exact for rigid transforms)."""
    T = _check("T_a_b", T_a_b, (4, 4))
    R_b_a = T[:3, :3].T
    out = _EYE4.copy()
    out[:3, :3] = R_b_a
    out[:3, 3] = -R_b_a @ T[:3, 3]
    return out


def transform_points(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Apply T_a_b to points p_b of shape (N, 3); returns p_a, shape (N, 3)."""
    T = _check("T_a_b", T_a_b, (4, 4))
    p = np.asarray(p_b, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"p_b: expected shape (N, 3), got {p.shape}")
    return p @ T[:3, :3].T + T[:3, 3]


def rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array(((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0)))


def rotvec_to_R(rotvec_rad: np.ndarray) -> np.ndarray:
    """Rodrigues: axis-angle θu (3,) to a rotation matrix (3, 3), without OpenCV."""
    w = _check("rotvec_rad", np.ravel(rotvec_rad), (3,))
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * (K @ K)


def R_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Inverse Rodrigues: a rotation (3, 3) to θu (3,), θ in [0, π]."""
    R = _check("R", R, (3, 3))
    cos_theta = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    theta = math.acos(cos_theta)
    if theta < 1e-9:
        return np.zeros(3)
    if math.pi - theta < 1e-6:
        # Near π the antisymmetric part vanishes; take the axis from R + I.
        M = (R + np.eye(3)) / 2.0
        axis = M[:, int(np.argmax(np.diag(M)))]
        axis = axis / np.linalg.norm(axis)
        return axis * theta
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * (theta / (2.0 * math.sin(theta)))


def wrap_angle_rad(angle_rad: float) -> float:
    """Wrap an angle to (-π, π]."""
    a = math.fmod(angle_rad + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi
