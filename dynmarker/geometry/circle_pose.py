"""3D pose of a circle of known radius from its image ellipse (pure numpy).

Everything here works in **normalised camera coordinates**: an image point
is the ray (x, y, 1) of the undistorted pinhole camera (x = (u - cx) / fx).
An ellipse is a conic, a symmetric (3, 3) matrix ``C`` with
``[x y 1] C [x y 1]^T = 0`` on the curve. Read as a quadratic form in 3D,
the same matrix is the cone of rays through the camera centre and the
circle; cutting that cone with a plane gives a circle for exactly two plane
orientations (the classic two-fold ambiguity of a single circle).

Derivation used below: sort the cone's eigenvalues so that
``l1 >= l2 > 0 > l3`` (eigenvectors e1, e2, e3). Then
``Q = l2 I + (a e1 + b e3)(a e1 - b e3)^T`` (symmetrised), with
``a = sqrt(l1 - l2)``, ``b = sqrt(l2 - l3)``. On a plane with normal
``a e1 ± b e3`` the cone equation becomes ``l2 |x|^2 + linear = 0``, a sphere,
so the cut is a circle. Given a normal n, the circle's centre is the pole of
the plane's vanishing line ``n`` with respect to the conic: the ray
``Q^-1 n``. The radius of the cut at plane distance 1 scales linearly with
distance, which fixes the distance from the known radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CirclePose:
    """One of the two circle solutions, in the camera frame.

    ``center_cam_m`` (3,): circle centre, metres. ``normal_cam`` (3,): unit
    plane normal pointing away from the camera (the marker's +z, into the
    screen). ``center_ray`` (3,): the centre's image as a ray with z = 1,
    i.e. the perspective-corrected centre in normalised coordinates.
    """

    center_cam_m: np.ndarray
    normal_cam: np.ndarray
    center_ray: np.ndarray


def _check_conic(C: np.ndarray) -> np.ndarray:
    if not (type(C) is np.ndarray and C.dtype == np.float64):
        C = np.asarray(C, dtype=np.float64)
    if C.shape != (3, 3):
        raise ValueError(f"conic: expected shape (3, 3), got {C.shape}")
    if not np.isfinite(C).all():
        raise ValueError("conic: contains non-finite values")
    return (C + C.T) * 0.5


def conic_from_circle(
    center_cam_m: np.ndarray, normal_cam: np.ndarray, radius_m: float
) -> np.ndarray:
    """Image conic (normalised coordinates) of a 3D circle: the exact forward model.

    Used to test the inverse and to predict ellipses. Shapes: (3,), (3,).
    """
    c = np.asarray(center_cam_m, dtype=np.float64).ravel()
    n = np.asarray(normal_cam, dtype=np.float64).ravel()
    if c.shape != (3,) or n.shape != (3,):
        raise ValueError(f"center and normal: expected shape (3,), got {c.shape}, {n.shape}")
    if radius_m <= 0:
        raise ValueError(f"radius_m must be positive, got {radius_m}")
    n = n / np.linalg.norm(n)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    # Plane point (p, q) maps to the ray H [p q 1]; the circle is p^2 + q^2 = r^2.
    H = np.column_stack([u, v, c])
    Hi = np.linalg.inv(H)
    C = Hi.T @ np.diag([1.0, 1.0, -radius_m * radius_m]) @ Hi
    return C / np.linalg.norm(C)


def fit_ellipse_conic(points: np.ndarray) -> np.ndarray:
    """Direct least-squares ellipse fit (Fitzgibbon, in Halir & Flusser's stable form).

    ``points`` (N, 2), N >= 5. Returns the conic (3, 3), unit Frobenius norm,
    in the points' own coordinates. Raises ValueError when no ellipse fits.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points: expected shape (N, 2), got {p.shape}")
    if p.shape[0] < 5:
        raise ValueError(f"points: an ellipse needs at least 5 points, got {p.shape[0]}")
    # Condition the problem: centre and scale to unit RMS radius.
    m = p.mean(axis=0)
    d = p - m
    s = math.sqrt(2.0 / max(float(np.mean(np.sum(d * d, axis=1))), 1e-300))
    x = d[:, 0] * s
    y = d[:, 1] * s
    D = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    S = D.T @ D
    S1, S2, S3 = S[:3, :3], S[:3, 3:], S[3:, 3:]
    try:
        T = -np.linalg.solve(S3, S2.T)
    except np.linalg.LinAlgError:
        raise ValueError("points are degenerate (collinear)") from None
    M = S1 + S2 @ T
    # Multiply by the inverse of the constraint matrix for 4ac - b^2 = 1.
    M = np.array([M[2] / 2.0, -M[1], M[0] / 2.0])
    w, V = np.linalg.eig(M)
    V = np.real(V)
    cond = 4.0 * V[0] * V[2] - V[1] * V[1]
    ok = np.flatnonzero(cond > 0)
    if ok.size == 0:
        raise ValueError("no ellipse fits these points")
    a1 = V[:, ok[0]]
    a2 = T @ a1
    A, B, Cc = a1
    Dd, E, F = a2
    Cn = np.array([[A, B / 2, Dd / 2], [B / 2, Cc, E / 2], [Dd / 2, E / 2, F]])
    Hn = np.array([[s, 0.0, -s * m[0]], [0.0, s, -s * m[1]], [0.0, 0.0, 1.0]])
    C = Hn.T @ Cn @ Hn
    return C / np.linalg.norm(C)


def ellipse_center(C: np.ndarray) -> np.ndarray:
    """Centre of the ellipse (2,), in the conic's coordinates."""
    C = _check_conic(C)
    return np.linalg.solve(C[:2, :2], -C[:2, 2])


def sampson_distances(C: np.ndarray, points: np.ndarray) -> np.ndarray:
    """First-order geometric distance of each point (N, 2) to the conic, same units."""
    (a, b, d), (_, c, e), (_, _, f) = _check_conic(C).tolist()
    p = np.asarray(points, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    gx = a * x + b * y + d  # half the gradient of x^T C x
    gy = b * x + c * y + e
    alg = x * gx + y * gy + d * x + e * y + f
    return alg / np.maximum(2.0 * np.hypot(gx, gy), 1e-300)


def candidate_normals(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two plane normals (3,) whose cut of the cone ``C`` is a circle (unoriented)."""
    C = _check_conic(C)
    w, V = np.linalg.eigh(C)  # ascending
    # Rows of V: x, y, z components of the eigenvectors for (l3, l2, l1).
    (l3, l2, l1), ((v30, _, v10), (v31, _, v11), (v32, _, v12)) = w.tolist(), V.tolist()
    if l2 <= 0:  # two negative eigenvalues: flip the sign of the cone
        l1, l2, l3 = -l3, -l2, -l1
        v10, v11, v12, v30, v31, v32 = v30, v31, v32, v10, v11, v12
    if not (l3 < 0 < l2):
        raise ValueError(f"conic is not a real ellipse seen by the camera (eigenvalues {w})")
    # Plain floats from here: two 3-vectors (this runs once per detection).
    a = math.sqrt(max(l1 - l2, 0.0) / (l1 - l3))
    b = math.sqrt(max(l2 - l3, 0.0) / (l1 - l3))
    return (
        np.array([a * v10 + b * v30, a * v11 + b * v31, a * v12 + b * v32]),
        np.array([-a * v10 + b * v30, -a * v11 + b * v31, -a * v12 + b * v32]),
    )


def plane_cuts(
    C: np.ndarray, normals_cam: np.ndarray, *, C_inv: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut the cone ``C`` (3, 3) with the planes of k normals (k, 3) at unit distance.

    Returns the normals oriented away from the camera (k, 3), the centre
    rays of the cuts (k, 3) with z = 1 (the pole of each plane's vanishing
    line, i.e. the perspective-corrected centre) and the cuts' radii on the
    planes n.x = 1 (k,) (area-equivalent; exact for a circle's true plane).

    With s = n^T C^-1 n, the pole is C^-1 n, and the restriction of C to the
    plane through it has determinant det(C) s and constant term 1/s, so
    r^2 = 1 / (|s| sqrt(det(C) s)). ``C_inv``: C's inverse, if known.
    Raises ValueError when a plane does not cut the cone in an ellipse.
    """
    # Plain floats: for 3x3 matrices and two normals, numpy's per-call cost
    # is most of the time (the detector calls this twice per frame).
    (a, b, c), (_, d, e), (_, _, f) = np.asarray(C, dtype=np.float64).tolist()
    if C_inv is None:
        # Adjugate of the symmetric matrix [[a b c] [b d e] [c e f]].
        A, B, Cc = d * f - e * e, c * e - b * f, b * e - c * d
        D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
        det = a * A + b * B + c * Cc
        if det == 0:
            raise ValueError("degenerate conic (determinant 0)")
        inv = (
            (A / det, B / det, Cc / det),
            (B / det, D / det, E / det),
            (Cc / det, E / det, F / det),
        )
    else:
        inv = np.asarray(C_inv, dtype=np.float64).tolist()
        det = float(np.linalg.det(C))
    out_n, out_r, out_rad = [], [], []
    for n in np.asarray(normals_cam, dtype=np.float64).reshape(-1, 3).tolist():
        k = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        n0, n1, n2 = n[0] / k, n[1] / k, n[2] / k
        p0 = inv[0][0] * n0 + inv[0][1] * n1 + inv[0][2] * n2
        p1 = inv[1][0] * n0 + inv[1][1] * n1 + inv[1][2] * n2
        p2 = inv[2][0] * n0 + inv[2][1] * n1 + inv[2][2] * n2
        s = p0 * n0 + p1 * n1 + p2 * n2
        ds = det * s
        if ds <= 0 or p2 == 0:
            raise ValueError("a plane does not cut the cone in an ellipse")
        ray = (p0 / p2, p1 / p2, 1.0)
        if n0 * ray[0] + n1 * ray[1] + n2 < 0:
            n0, n1, n2 = -n0, -n1, -n2
        out_n.append((n0, n1, n2))
        out_r.append(ray)
        out_rad.append(1.0 / math.sqrt(abs(s) * math.sqrt(ds)))
    return np.array(out_n), np.array(out_r), np.array(out_rad)


def plane_cut(
    C: np.ndarray, normal_cam: np.ndarray, *, C_inv: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """One plane of ``plane_cuts``: oriented normal (3,), centre on n.x = 1 (3,), radius."""
    N, rays, r = plane_cuts(C, normal_cam, C_inv=C_inv)
    n, ray = N[0], rays[0]
    return n, ray / float(n @ ray), float(r[0])


def circle_poses_from_conic(C: np.ndarray, radius_m: float) -> tuple[CirclePose, CirclePose]:
    """Both circle solutions for an image conic ``C`` (3, 3) and the circle's radius.

    The two differ in normal and (slightly) in centre; which is right cannot
    be told from one ellipse alone. For a circle seen head-on they coincide.
    """
    if not radius_m > 0:
        raise ValueError(f"radius_m must be positive, got {radius_m}")
    C = _check_conic(C)
    out = []
    for n in candidate_normals(C):
        n, c1, r1 = plane_cut(C, n)
        dist = radius_m / r1
        out.append(CirclePose(center_cam_m=c1 * dist, normal_cam=n, center_ray=c1 / c1[2]))
    return out[0], out[1]


def radius_on_plane(C: np.ndarray, normal_cam: np.ndarray) -> tuple[float, np.ndarray]:
    """Radius of the cut of cone ``C`` by this normal's plane at distance 1, and its centre ray.

    For two concentric coplanar circles, the ratio of their radii on the same
    plane is their true diameter ratio, free of perspective. The centre ray
    (3,) has z = 1.
    """
    C = _check_conic(C)
    n = np.asarray(normal_cam, dtype=np.float64).ravel()
    _, c1, r1 = plane_cut(C, n)
    return r1, c1 / c1[2]


def rotation_from_normal(normal_cam: np.ndarray) -> np.ndarray:
    """R_cam_marker (3, 3) whose z column is the normal, with "yaw zero".

    Yaw zero means the smallest rotation taking the camera's z axis to the
    normal: a marker seen head-on gets the identity, and the marker's x axis
    stays as close to the camera's x axis as the tilt allows.
    """
    n = np.asarray(normal_cam, dtype=np.float64).ravel()
    if n.shape != (3,):
        raise ValueError(f"normal_cam: expected shape (3,), got {n.shape}")
    k = math.sqrt(float(n @ n))
    nx, ny, nz = float(n[0]) / k, float(n[1]) / k, float(n[2]) / k
    s = math.hypot(nx, ny)  # sin of the tilt; the axis is z x n = (-ny, nx, 0) / s
    if s < 1e-12:
        return np.eye(3) if nz > 0 else np.diag([1.0, -1.0, -1.0])  # away: half turn about x
    # Rodrigues about the unit axis (kx, ky, 0), cos = nz, sin = s, written out.
    kx, ky = -ny / s, nx / s
    v = 1.0 - nz
    return np.array(
        [
            [1.0 - v * ky * ky, v * kx * ky, s * ky],
            [v * kx * ky, 1.0 - v * kx * kx, -s * kx],
            [-s * ky, s * kx, nz],
        ]
    )


def ellipse_axes(C: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Centre (2,), semi-major and semi-minor axis lengths of the ellipse ``C``."""
    C = _check_conic(C)
    c = ellipse_center(C)
    ch = np.append(c, 1.0)
    f0 = float(ch @ C @ ch)
    mu = np.linalg.eigvalsh(C[:2, :2])
    if f0 == 0 or not np.all(mu * -f0 > 0):
        raise ValueError("conic is not a real ellipse")
    semi = np.sqrt(-f0 / mu)
    return c, float(semi.max()), float(semi.min())


def conic_from_ellipse(
    center: tuple[float, float], semi_axes: tuple[float, float], angle_rad: float
) -> np.ndarray:
    """Conic (3, 3), unit norm, of the ellipse with this centre, semi-axes (a, b) and angle.

    ``angle_rad`` turns the first axis from the x axis (as OpenCV's RotatedRect).
    """
    a, b = float(semi_axes[0]), float(semi_axes[1])
    if not (a > 0 and b > 0):
        raise ValueError(f"semi_axes must be positive, got {semi_axes}")
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    ia, ib = 1.0 / (a * a), 1.0 / (b * b)
    A00 = c * c * ia + s * s * ib
    A01 = c * s * (ia - ib)
    A11 = s * s * ia + c * c * ib
    x, y = float(center[0]), float(center[1])
    g0 = -(A00 * x + A01 * y)
    g1 = -(A01 * x + A11 * y)
    f = A00 * x * x + 2 * A01 * x * y + A11 * y * y - 1.0
    C = np.array([[A00, A01, g0], [A01, A11, g1], [g0, g1, f]])
    return C / frobenius_norm(C)


def frobenius_norm(M: np.ndarray) -> float:
    """``np.linalg.norm(M)`` of a float array, the same value without the wrapper's cost.

    (numpy computes it as sqrt(x . x) of the flattened array; so does this.)
    """
    x = M.ravel(order="K")
    return math.sqrt(x.dot(x))
