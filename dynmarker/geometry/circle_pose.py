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
    C = np.asarray(C, dtype=np.float64)
    if C.shape != (3, 3):
        raise ValueError(f"conic: expected shape (3, 3), got {C.shape}")
    if not np.all(np.isfinite(C)):
        raise ValueError("conic: contains non-finite values")
    return (C + C.T) / 2.0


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
    C = _check_conic(C)
    p = np.asarray(points, dtype=np.float64)
    X = np.column_stack([p, np.ones(len(p))])
    CX = X @ C
    alg = np.sum(CX * X, axis=1)
    grad = 2.0 * np.hypot(CX[:, 0], CX[:, 1])
    return alg / np.maximum(grad, 1e-300)


def _cone_eigen(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues l1 >= l2 > 0 > l3 of the (sign-normalised) cone and eigenvectors (columns)."""
    w, V = np.linalg.eigh(C)
    if w[1] <= 0:
        w, V = -w[::-1], V[:, ::-1]
    if not (w[0] < 0 < w[1]):
        raise ValueError(f"conic is not a real ellipse seen by the camera (eigenvalues {w})")
    # eigh is ascending: (l3, l2, l1) -> (l1, l2, l3).
    return w[::-1].copy(), V[:, ::-1].copy()


def candidate_normals(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two plane normals (3,) whose cut of the cone ``C`` is a circle (unoriented)."""
    C = _check_conic(C)
    (l1, l2, l3), V = _cone_eigen(C)
    a = math.sqrt(max(l1 - l2, 0.0) / (l1 - l3))
    b = math.sqrt(max(l2 - l3, 0.0) / (l1 - l3))
    return a * V[:, 0] + b * V[:, 2], -a * V[:, 0] + b * V[:, 2]


def _unit_perpendiculars(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) completing the unit vector n to an orthonormal basis."""
    nx, ny, nz = float(n[0]), float(n[1]), float(n[2])
    # u = n x e, with e the axis least aligned with n (written out: np.cross is slow).
    if abs(nx) < 0.9:
        ux, uy, uz = 0.0, nz, -ny  # n x (1, 0, 0)
    else:
        ux, uy, uz = -nz, 0.0, nx  # n x (0, 1, 0)
    s = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / s, uy / s, uz / s
    v = (ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux)
    return np.array([ux, uy, uz]), np.array(v)


def plane_cut(C: np.ndarray, normal_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Cut the cone ``C`` (3, 3) with the plane of this normal at unit distance.

    Returns the normal oriented away from the camera (3,), the centre of the
    cut on the plane n.x = 1 (3,) (the pole of the vanishing line), and the
    cut's area-equivalent radius there (exact for the true plane of a circle).
    """
    n = np.asarray(normal_cam, dtype=np.float64).ravel()
    n = n / math.sqrt(float(n @ n))
    c_dir = np.linalg.solve(C, n)
    if c_dir[2] < 0:
        c_dir = -c_dir
    if float(n @ c_dir) < 0:
        n = -n
    c1 = c_dir / float(n @ c_dir)
    u, v = _unit_perpendiculars(n)
    Cu, Cv = C @ u, C @ v
    # The conic restricted to the plane, about the pole (so no linear term).
    m00, m01, m11 = float(u @ Cu), float(u @ Cv), float(v @ Cv)
    k = float(c1 @ C @ c1)
    det = m00 * m11 - m01 * m01
    if det <= 0 or k * m00 >= 0:
        raise ValueError("the plane does not cut the cone in an ellipse")
    return n, c1, math.sqrt(abs(k) / math.sqrt(det))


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
    n = n / np.linalg.norm(n)
    axis = np.array([-n[1], n[0], 0.0])  # z x n
    s = math.hypot(n[0], n[1])
    c = float(n[2])
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        return np.diag([1.0, -1.0, -1.0])  # facing away: turn half a turn about x
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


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
