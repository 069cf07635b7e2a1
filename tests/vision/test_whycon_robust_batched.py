"""The batched RANSAC of ``whycon_robust.ransac_ellipse`` against the plain loop it replaced."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.geometry.circle_pose import conic_from_ellipse, sampson_distances
from dynmarker.vision import whycon_robust as robust


def _reference_ransac(pts, center_prior, *, inlier_px, n_iter=48, seed=0):
    """The one-sample-per-iteration RANSAC, as it was before batching (kept verbatim)."""
    n = len(pts)
    if n < 8:
        return None
    rng = np.random.default_rng(seed)
    ang = np.arctan2(pts[:, 1] - center_prior[1], pts[:, 0] - center_prior[0])
    sector = ((ang + math.pi) / (2 * math.pi) * 10).astype(int) % 10
    by_sector = [np.flatnonzero(sector == s) for s in range(10)]
    filled = [s for s in range(10) if by_sector[s].size]
    best, best_n = None, 0
    for _ in range(n_iter):
        if len(filled) >= 5:
            secs = rng.choice(filled, 5, replace=False)
            idx = np.array([by_sector[s][rng.integers(by_sector[s].size)] for s in secs])
        else:
            idx = rng.choice(n, 5, replace=False)
        C = robust._conic_through(pts[idx])
        if C is None:
            continue
        try:
            d = np.abs(sampson_distances(C, pts))
        except (ValueError, FloatingPointError):
            continue
        inl = d < inlier_px
        k = int(np.count_nonzero(inl))
        if k > best_n:
            best, best_n = inl, k
    if best is None or best_n < 6:
        return None
    inl = best
    for _ in range(2):
        ell = robust.fit_ellipse(pts[inl])
        if ell is None:
            return None
        inl = np.abs(sampson_distances(conic_from_ellipse(*ell), pts)) < inlier_px
        if np.count_nonzero(inl) < 6:
            return None
    ell = robust.fit_ellipse(pts[inl])
    if ell is None:
        return None
    return inl, ell


def _ring_points(rng, n, arc_deg, outliers, noise_px):
    """Points on part of an ellipse (an occluded ring's edge) plus scattered outliers."""
    cx, cy = rng.uniform(20, 60, 2)
    a, b = rng.uniform(5, 30), rng.uniform(4, 25)
    th = rng.uniform(0, math.pi)
    t = np.radians(rng.uniform(0, 360) + rng.uniform(0, arc_deg, n))
    u, v = a * np.cos(t), b * np.sin(t)
    x = cx + u * math.cos(th) - v * math.sin(th)
    y = cy + u * math.sin(th) + v * math.cos(th)
    pts = np.column_stack([x, y]) + rng.normal(0, noise_px, (n, 2))
    junk = np.column_stack([cx, cy]) + rng.uniform(-a, a, (outliers, 2))
    return np.vstack([pts, junk]), (float(cx), float(cy)), max(a, b)


@pytest.mark.parametrize("arc_deg", [360.0, 220.0, 90.0])
def test_batched_ransac_equals_the_plain_loop(arc_deg):
    rng = np.random.default_rng(int(arc_deg))
    fitted = 0
    for case in range(40):
        n = int(rng.integers(8, 160))
        pts, c0, a_max = _ring_points(rng, n, arc_deg, int(rng.integers(0, 40)), 0.3)
        inl_px = 0.45 + 0.01 * a_max
        got = robust.ransac_ellipse(pts, c0, inlier_px=inl_px, seed=case)
        want = _reference_ransac(pts, c0, inlier_px=inl_px, seed=case)
        assert (got is None) == (want is None)
        if want is not None:
            fitted += 1
            np.testing.assert_array_equal(got[0], want[0])
            assert got[1] == want[1]  # the same floats, not merely close
    assert fitted >= 20  # most cases do fit: the comparison is not only of Nones


def test_batched_ransac_with_few_sectors_and_degenerate_samples():
    # A short arc fills fewer than 5 sectors (the plain draw path); collinear and
    # repeated points give degenerate 5-point conics, skipped the same way.
    rng = np.random.default_rng(3)
    pts, c0, a_max = _ring_points(rng, 30, 25.0, 0, 0.1)
    line = np.column_stack([np.linspace(0, 10, 12), np.full(12, 5.0)])
    for p in (pts, line, np.vstack([pts[:4]] * 3)):
        for seed in range(10):
            got = robust.ransac_ellipse(p, c0, inlier_px=0.6, seed=seed)
            want = _reference_ransac(p, c0, inlier_px=0.6, seed=seed)
            assert (got is None) == (want is None)
            if want is not None:
                np.testing.assert_array_equal(got[0], want[0])
                assert got[1] == want[1]
