"""The steep-view helpers of the WhyCon detector (``dynmarker.vision.whycon_tilt``).

Geometry from the exact forward model (``conic_from_circle``); edge profiles
from a drawn, blurred ellipse with a glare spot added in linear light.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.circle_pose import conic_from_circle, sampson_distances
from dynmarker.vision import whycon_tilt

CAM = preset("640x480")
K = CAM.K
K_INV = np.linalg.inv(K)


def _tilted_ring(tilt_deg: float = 70.0, dist_m: float = 1.2):
    """Centre (3,), normal (3,) of a 15 cm ring seen ``tilt_deg`` off its normal."""
    t = math.radians(tilt_deg)
    normal = np.array([0.0, math.sin(t), math.cos(t)])
    centre = np.array([0.05, -0.03, dist_m])
    return centre, normal


def _px_conic(centre, normal, radius_m):
    C = K_INV.T @ conic_from_circle(centre, normal, radius_m) @ K_INV
    return C / np.linalg.norm(C)


def _points_on(C_px: np.ndarray, n: int = 120) -> np.ndarray:
    """n points (n, 2) on the ellipse of pixel conic C_px."""
    A = C_px[:2, :2]
    c = np.linalg.solve(A, -C_px[:2, 2])
    k = float(c @ A @ c - C_px[2, 2])  # (x - c)^T A (x - c) = k on the conic
    w, V = np.linalg.eigh(A / k)
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    u = np.stack([np.cos(th) / math.sqrt(w[0]), np.sin(th) / math.sqrt(w[1])], axis=1)
    return c + u @ V.T


def test_predicted_inner_ellipse_is_the_true_one_for_the_true_normal():
    centre, normal = _tilted_ring()
    C_out_n = conic_from_circle(centre, normal, 0.075)
    conics = whycon_tilt.predicted_inner_conics_px(C_out_n, [0.5, 0.7], K)
    truth = _points_on(_px_conic(centre, normal, 0.0375))
    # One of the two normals predicts the true inner ellipse to 1e-6 px, the
    # other ratio is pixels away.
    best = min(float(np.abs(sampson_distances(row[0], truth)).max()) for row in conics)
    assert best < 1e-6
    other = min(float(np.abs(sampson_distances(row[1], truth)).mean()) for row in conics)
    assert other > 1.0


def test_inner_support_names_the_ratio_and_ignores_a_glared_arc():
    centre, normal = _tilted_ring()
    C_out_n = conic_from_circle(centre, normal, 0.075)
    pts = _points_on(_px_conic(centre, normal, 0.0375), 100)
    rng = np.random.default_rng(0)
    pts += rng.normal(0.0, 0.1, pts.shape)
    c = pts.mean(axis=0)
    pts[:25] = c + 1.3 * (pts[:25] - c)  # a quarter of the outline pushed out >= 1.3 px
    s = whycon_tilt.inner_support(C_out_n, pts, [0.5, 0.7], K, tol_px=0.5)
    assert s is not None
    assert s.ratio_index == 0
    assert s.inlier_frac == pytest.approx(0.75, abs=0.03)
    assert 0.6 <= s.coverage <= 0.8
    assert s.runner_up_ratio_frac < 0.1


def test_inner_support_fails_for_a_biased_outer_ellipse():
    """An outer ellipse 6 % too small (a range 6 % too long) predicts an inner ellipse
    the true inner edge does not follow."""
    centre, normal = _tilted_ring()
    C_out_n = conic_from_circle(centre, normal, 0.075 * 0.94)
    pts = _points_on(_px_conic(centre, normal, 0.0375), 100)
    s = whycon_tilt.inner_support(C_out_n, pts, [0.5, 0.7], K, tol_px=0.3)
    assert s is not None and s.inlier_frac < 0.5


def test_inner_support_needs_points_and_a_positive_tolerance():
    centre, normal = _tilted_ring()
    C_out_n = conic_from_circle(centre, normal, 0.075)
    assert whycon_tilt.inner_support(C_out_n, np.zeros((3, 2)), [0.5], K, tol_px=0.5) is None
    with pytest.raises(ValueError, match="tol_px"):
        whycon_tilt.inner_support(C_out_n, np.zeros((8, 2)), [0.5], K, tol_px=0.0)
    with pytest.raises(ValueError, match="ratio"):
        whycon_tilt.predicted_inner_conics_px(C_out_n, [1.5], K)


def _edge_image(glare: float):
    """Linear-light image (120, 160): a dark ellipse (0.2) on white (0.8), blurred, with a
    Gaussian glare spot of this strength centred on its right end."""
    img = np.full((120, 160), 0.8, np.float32)
    cv2.ellipse(img, ((80.0, 60.0), (80.0, 30.0), 0.0), 0.2, -1, cv2.LINE_AA)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    yy, xx = np.mgrid[0:120, 0:160]
    img += glare * np.exp(-((xx - 118.0) ** 2 + (yy - 60.0) ** 2) / (2 * 6.0**2))
    return np.minimum(img, 1.0).astype(np.float32)


def test_local_level_edges_follow_the_glare():
    """Under a glare spot a crossing of the global half-way level (0.5) moves into the
    dark side; each profile's own half-way level keeps the edge in place."""
    img = _edge_image(0.15)
    # The right end of the ellipse (x = 120.5: OpenCV fills pixel centres up to 120)
    # along the row y = 60: the global level's crossing, found on the profile.
    row = img[60].astype(np.float64)
    x = np.arange(160)
    k = int(np.flatnonzero((row[:-1] < 0.5) & (row[1:] >= 0.5) & (x[:-1] > 100))[0])
    x_global = k + (0.5 - row[k]) / (row[k + 1] - row[k])
    assert x_global < 120.2  # pulled into the dark side
    moved, ok = whycon_tilt.local_level_edges(img, np.array([[x_global, 60.0]]))
    assert ok[0]
    assert moved[0, 0] == pytest.approx(120.5, abs=0.12)
    assert moved[0, 1] == pytest.approx(60.0, abs=0.05)
    # Without glare the global crossing is already right and stays put.
    clean = _edge_image(0.0)
    moved, ok = whycon_tilt.local_level_edges(clean, np.array([[120.0, 60.0], [40.0, 60.0]]))
    assert ok.all()
    np.testing.assert_allclose(moved, [[120.5, 60.0], [39.5, 60.0]], atol=0.1)


def test_local_level_edges_drop_washed_out_points():
    img = _edge_image(0.0)
    img[:, 130:] = 0.8  # nothing to cross beyond x = 130: a flat profile
    pts = np.array([[120.0, 60.0], [40.0, 60.0], [80.0, 45.0], [140.0, 20.0]])
    _, ok = whycon_tilt.local_level_edges(img, pts)
    assert ok.tolist() == [True, True, True, False]
    moved, ok = whycon_tilt.local_level_edges(img, np.zeros((0, 2)))
    assert moved.shape == (0, 2) and ok.shape == (0,)
