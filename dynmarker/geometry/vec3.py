"""Plain-float 3-vector and 3×3 helpers for per-frame hot paths.

The control step runs every frame on 3-vectors and 3×3 rotations, where
numpy's per-call overhead is most of the cost; these work on tuples of
floats instead. A ``Mat3`` is a row-major tuple of 3 rows. Inputs are not
validated: callers check their transforms once at their public entry point.
"""

from __future__ import annotations

import math

import numpy as np

from dynmarker.geometry.transforms import R_to_rotvec

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


def split_T(T: np.ndarray) -> tuple[Mat3, Vec3]:
    """(R rows, t) of a (4, 4) transform, as floats."""
    r0, r1, r2, _ = T.tolist()
    return (
        ((r0[0], r0[1], r0[2]), (r1[0], r1[1], r1[2]), (r2[0], r2[1], r2[2])),
        (r0[3], r1[3], r2[3]),
    )


def mat_vec(R: Mat3, v: Vec3) -> Vec3:
    """R @ v."""
    a, b, c = v
    return (
        R[0][0] * a + R[0][1] * b + R[0][2] * c,
        R[1][0] * a + R[1][1] * b + R[1][2] * c,
        R[2][0] * a + R[2][1] * b + R[2][2] * c,
    )


def matT_vec(R: Mat3, v: Vec3) -> Vec3:
    """Rᵀ @ v."""
    a, b, c = v
    return (
        R[0][0] * a + R[1][0] * b + R[2][0] * c,
        R[0][1] * a + R[1][1] * b + R[2][1] * c,
        R[0][2] * a + R[1][2] * b + R[2][2] * c,
    )


def mat_matT(A: Mat3, B: Mat3) -> Mat3:
    """A @ Bᵀ."""
    return tuple(  # type: ignore[return-value]
        tuple(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] for b in B) for a in A
    )


def cross(a: Vec3, b: Vec3) -> Vec3:
    """a × b."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def saturated(x: Vec3, limit: float) -> Vec3:
    """x scaled down to norm ``limit`` if longer."""
    n = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    if n > limit:
        k = limit / n
        return (x[0] * k, x[1] * k, x[2] * k)
    return x


def rotvec(R: Mat3) -> Vec3:
    """θu of a rotation (as ``R_to_rotvec``), θ in [0, π]."""
    cos_theta = max(-1.0, min(1.0, (R[0][0] + R[1][1] + R[2][2] - 1.0) / 2.0))
    theta = math.acos(cos_theta)
    if theta < 1e-9:
        return (0.0, 0.0, 0.0)
    if math.pi - theta < 1e-6:
        return tuple(R_to_rotvec(np.array(R)).tolist())  # type: ignore[return-value]
    k = theta / (2.0 * math.sin(theta))
    return ((R[2][1] - R[1][2]) * k, (R[0][2] - R[2][0]) * k, (R[1][0] - R[0][1]) * k)
