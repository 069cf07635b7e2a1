"""Circle pose from an ellipse: against synthetic ellipses of known 3D circles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.geometry.circle_pose import (
    candidate_normals,
    circle_poses_from_conic,
    conic_from_circle,
    ellipse_axes,
    ellipse_center,
    fit_ellipse_conic,
    plane_cut,
    radius_on_plane,
    rotation_from_normal,
    sampson_distances,
)
from dynmarker.geometry.transforms import rot_x, rot_y


def _circle_points(c: np.ndarray, n: np.ndarray, r: float, k: int = 64) -> np.ndarray:
    """Normalised image points (k, 2) of a 3D circle."""
    u = np.cross(n, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    ph = np.linspace(0, 2 * np.pi, k, endpoint=False)
    X = c + r * (np.outer(np.cos(ph), u) + np.outer(np.sin(ph), v))
    return X[:, :2] / X[:, 2:]


def _random_circle(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    z = rng.uniform(0.5, 6.0)
    c = np.array([rng.uniform(-0.4, 0.4) * z, rng.uniform(-0.3, 0.3) * z, z])
    n = rot_x(rng.uniform(-0.8, 0.8)) @ rot_y(rng.uniform(-0.8, 0.8)) @ np.array([0, 0, 1.0])
    if n @ c < 0:
        n = -n
    return c, n, rng.uniform(0.02, 0.3)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(
        math.acos(min(1.0, abs(float(a @ b)) / np.linalg.norm(a) / np.linalg.norm(b)))
    )


def test_one_of_the_two_solutions_is_the_true_circle():
    rng = np.random.default_rng(3)
    for _ in range(50):
        c, n, r = _random_circle(rng)
        a, b = circle_poses_from_conic(conic_from_circle(c, n, r), r)
        best = min((a, b), key=lambda p: np.linalg.norm(p.center_cam_m - c))
        assert np.linalg.norm(best.center_cam_m - c) < 1e-9 * np.linalg.norm(c)
        assert _angle_deg(best.normal_cam, n) < 1e-6
        # The normal is oriented away from the camera, like the marker's z axis.
        assert best.normal_cam @ best.center_cam_m > 0
        # The perspective-corrected centre is the projection of the true centre.
        assert np.allclose(best.center_ray[:2], c[:2] / c[2], atol=1e-12)


def test_the_other_solution_explains_the_same_ellipse():
    rng = np.random.default_rng(4)
    for _ in range(20):
        c, n, r = _random_circle(rng)
        C = conic_from_circle(c, n, r)
        for p in circle_poses_from_conic(C, r):
            C2 = conic_from_circle(p.center_cam_m, p.normal_cam, r)
            C2 *= np.sign(C2[2, 2]) * np.sign(C[2, 2])
            assert np.allclose(C2, C, atol=1e-9)


def test_head_on_circle_has_one_solution_and_no_centre_shift():
    c = np.array([0.0, 0.0, 2.0])
    C = conic_from_circle(c, np.array([0.0, 0.0, 1.0]), 0.1)
    a, b = circle_poses_from_conic(C, 0.1)
    for p in (a, b):
        assert np.allclose(p.center_cam_m, c, atol=1e-12)
        assert np.allclose(p.normal_cam, [0, 0, 1], atol=1e-6)
    assert np.allclose(ellipse_center(C), 0.0, atol=1e-12)


def test_ellipse_centre_is_not_the_circle_centre_under_tilt():
    # 40 degree tilt, off-axis: the ellipse's centre lies away from the centre's image.
    c = np.array([0.3, 0.1, 1.0])
    n = rot_x(math.radians(40)) @ np.array([0.0, 0.0, 1.0])
    C = conic_from_circle(c, n, 0.05)
    shift = np.linalg.norm(ellipse_center(C) - c[:2] / c[2])
    assert shift > 1e-4  # ~0.05 px at f = 500: real, if small
    best = min(circle_poses_from_conic(C, 0.05), key=lambda p: _angle_deg(p.normal_cam, n))
    assert np.linalg.norm(best.center_ray[:2] - c[:2] / c[2]) < 1e-12


def test_radius_ratio_of_concentric_circles_is_free_of_perspective():
    c = np.array([0.25, -0.2, 0.8])
    n = rot_y(math.radians(45)) @ np.array([0.0, 0.0, 1.0])
    Co = conic_from_circle(c, n, 0.1)
    Ci = conic_from_circle(c, n, 0.05)
    ro, rayo = radius_on_plane(Co, n)
    ri, rayi = radius_on_plane(Ci, n)
    assert ri / ro == pytest.approx(0.5, abs=1e-12)
    assert np.allclose(rayo, rayi, atol=1e-12)
    # The naive ratio of the ellipses' areas is off by perspective.
    _, ao, bo = ellipse_axes(Co)
    _, ai, bi = ellipse_axes(Ci)
    assert abs(math.sqrt(ai * bi / (ao * bo)) - 0.5) > 1e-3
    # For the wrong normal the two centres disagree: that resolves the ambiguity.
    wrong = max(candidate_normals(Co), key=lambda m: _angle_deg(m, n))
    _, co1, _ = plane_cut(Co, wrong)
    _, ci1, _ = plane_cut(Ci, wrong)
    assert np.linalg.norm(co1[:2] / co1[2] - ci1[:2] / ci1[2]) > 1e-3


def test_fit_recovers_the_conic_from_points_and_scales_residuals():
    rng = np.random.default_rng(5)
    for _ in range(20):
        c, n, r = _random_circle(rng)
        pts = _circle_points(c, n, r, k=40)
        C = fit_ellipse_conic(pts)
        Ct = conic_from_circle(c, n, r)
        Ct *= np.sign(Ct[2, 2]) * np.sign(C[2, 2])
        assert np.allclose(C, Ct, atol=1e-8)
        assert np.abs(sampson_distances(C, pts)).max() < 1e-12
        # A point 1e-5 off the curve along its normal is 1e-5 away (first order).
        moved = pts[:1] * 1.0
        grad = (C @ np.append(moved[0], 1.0))[:2]
        moved[0] += 1e-5 * grad / np.linalg.norm(grad)
        assert abs(sampson_distances(C, moved)[0]) == pytest.approx(1e-5, rel=0.02)


def test_fit_with_noise_gives_an_accurate_pose():
    rng = np.random.default_rng(6)
    f = 500.0  # px per normalised unit: noise of 0.05 px
    c = np.array([0.1, 0.05, 1.0])
    n = rot_x(math.radians(40)) @ np.array([0.0, 0.0, 1.0])
    pts = _circle_points(c, n, 0.05, k=200) + rng.normal(0, 0.05 / f, (200, 2))
    best = min(
        circle_poses_from_conic(fit_ellipse_conic(pts), 0.05),
        key=lambda p: _angle_deg(p.normal_cam, n),
    )
    assert np.linalg.norm(best.center_cam_m - c) < 0.002 * np.linalg.norm(c)
    assert _angle_deg(best.normal_cam, n) < 1.0


def test_rotation_from_normal_is_minimal_and_proper():
    assert np.allclose(rotation_from_normal(np.array([0, 0, 2.0])), np.eye(3))
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = rng.normal(size=3)
        n[2] = abs(n[2]) + 0.1
        n /= np.linalg.norm(n)
        R = rotation_from_normal(n)
        assert np.allclose(R @ [0, 0, 1], n)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        # Minimal: the rotation axis is perpendicular to both z and n.
        axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        assert abs(axis[2]) < 1e-12


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="at least 5"):
        fit_ellipse_conic(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="shape"):
        fit_ellipse_conic(np.zeros((10, 3)))
    with pytest.raises(ValueError):
        fit_ellipse_conic(np.column_stack([np.arange(10.0), 2 * np.arange(10.0)]))
    with pytest.raises(ValueError, match="not a real ellipse"):
        circle_poses_from_conic(np.diag([1.0, 1.0, 1.0]), 0.1)  # x^2 + y^2 + 1 = 0: empty
    with pytest.raises(ValueError, match="shape"):
        circle_poses_from_conic(np.eye(2), 0.1)
    with pytest.raises(ValueError, match="radius"):
        circle_poses_from_conic(np.diag([1.0, 1.0, -0.01]), 0.0)
