"""Outlier-tolerant ellipse fitting for partly occluded WhyCon rings (pure numpy + OpenCV fit).

A glare patch breaks the ring open, a landing leg or a shadow merges it with
a dark area: the pixel-count tests of the ordinary verification (closed
hole, area ratios, fill of the bounding box) then fail although most of the
ring's boundary is still there. These helpers fit the ellipses to the
boundary points that remain, robustly, and check the ring on the fitted
ellipses instead:

* :func:`ransac_ellipse`: RANSAC over 5-point conics (samples spread over
  angular sectors of a prior centre), Sampson distance for the inliers, then
  a least-squares refit on the inliers (twice);
* :func:`angular_coverage`: which fraction of the ellipse's outline the
  inliers cover (a fit to a short arc is not trusted);
* :func:`region_fractions`: the fractions of dark pixels in the band
  between the two fitted ellipses and of bright ones inside the inner one,
  the ring's appearance judged on its fitted geometry.

Deterministic: the RANSAC draws come from a generator seeded per call.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from dynmarker.geometry.circle_pose import conic_from_ellipse, sampson_distances

Ellipse = tuple[tuple[float, float], tuple[float, float], float]  # centre, semi-axes, angle rad


def fit_ellipse(pts: np.ndarray) -> Ellipse | None:
    """Direct least-squares ellipse through points (N >= 5, 2), or None if degenerate."""
    if len(pts) < 5:
        return None
    (cx, cy), (w, h), ang = cv2.fitEllipseDirect(pts.astype(np.float32))
    if not (w > 0 and h > 0 and math.isfinite(w) and math.isfinite(h)):
        return None
    return (float(cx), float(cy)), (w / 2.0, h / 2.0), math.radians(ang)


def _conic_through(p5: np.ndarray) -> np.ndarray | None:
    """The conic (3, 3) through five points (5, 2), if it is an ellipse."""
    x, y = p5[:, 0], p5[:, 1]
    A = np.column_stack([x * x, x * y, y * y, x, y, np.ones(5)])
    _, _, vt = np.linalg.svd(A)
    a, b, c, d, e, f = vt[-1]
    if b * b - 4 * a * c >= 0:
        return None
    return np.array([[a, b / 2, d / 2], [b / 2, c, e / 2], [d / 2, e / 2, f]])


def _sample_indices(
    rng: np.random.Generator, n: int, by_sector: list[np.ndarray], filled: list[int], n_iter: int
) -> np.ndarray:
    """The five point indices of every RANSAC sample (n_iter, 5), drawn in the same
    order as one sample per iteration would draw them (the draws never depend on a fit)."""
    out = np.empty((n_iter, 5), dtype=np.intp)
    sizes = np.array([b.size for b in by_sector])
    # Every sector's indices in a row: by_sector[s][k] is flat[start[s] + k].
    flat = np.concatenate(by_sector)
    start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    for i in range(n_iter):
        if len(filled) >= 5:
            secs = rng.choice(filled, 5, replace=False)
            # One draw of five bounded integers takes the same values from the
            # stream as five scalar draws in a row (tested against that loop).
            out[i] = flat[start[secs] + rng.integers(sizes[secs])]
        else:
            out[i] = rng.choice(n, 5, replace=False)
    return out


def _inlier_counts(
    pts: np.ndarray, samples: np.ndarray, inlier_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Inlier counts (k,) of each sample's 5-point conic among ``pts`` (N, 2), -1 where
    the sample gives no ellipse (or a non-finite conic), and the inlier masks (k, N).

    All samples at once: numpy's stacked SVD runs the same LAPACK routine per
    matrix as one call each, and the Sampson distances are the same element-wise
    operations as ``sampson_distances`` on every conic, so the counts equal the
    one-sample-at-a-time loop's (tested against it) at a fraction of the
    per-call overhead (48 SVDs and distance passes on ~100 points each).
    """
    p5 = pts[samples]  # (k, 5, 2)
    x, y = p5[..., 0], p5[..., 1]
    # float64 ones, as np.ones(5) in _conic_through: the stack is float64 whatever pts is.
    A = np.stack([x * x, x * y, y * y, x, y, np.ones(x.shape)], axis=-1)  # (k, 5, 6)
    _, _, vt = np.linalg.svd(A)
    a, b, c, d, e, f = (vt[:, -1, j][:, None] for j in range(6))
    ok = (b * b - 4 * a * c < 0)[:, 0]
    # The conic matrix as _conic_through builds it, symmetrised as _check_conic does
    # ((m + m) * 0.5 is m exactly): entries a, b/2, c, d/2, e/2, f.
    b2, d2, e2 = b / 2, d / 2, e / 2
    ok &= np.isfinite(np.hstack([a, b2, c, d2, e2, f])).all(axis=1)
    p = np.asarray(pts, dtype=np.float64)  # as sampson_distances converts them
    px, py = p[:, 0][None, :], p[:, 1][None, :]
    with np.errstate(all="ignore"):
        gx = a * px + b2 * py + d2
        gy = b2 * px + c * py + e2
        alg = px * gx + py * gy + d2 * px + e2 * py + f
        dist = np.abs(alg / np.maximum(2.0 * np.hypot(gx, gy), 1e-300))
    counts = np.count_nonzero(dist < inlier_px, axis=1)
    return np.where(ok, counts, -1), dist < inlier_px


def ransac_ellipse(
    pts: np.ndarray,
    center_prior: tuple[float, float],
    *,
    inlier_px: float,
    n_iter: int = 48,
    seed: int = 0,
) -> tuple[np.ndarray, Ellipse] | None:
    """Inlier mask (N,) and ellipse of the largest consensus set among ``pts`` (N, 2).

    The five points of each sample come from five different angular sectors
    around ``center_prior`` (an ellipse is best pinned by points spread
    around it). None if no sample gives an ellipse.
    """
    n = len(pts)
    if n < 8:
        return None
    rng = np.random.default_rng(seed)
    ang = np.arctan2(pts[:, 1] - center_prior[1], pts[:, 0] - center_prior[0])
    sector = ((ang + math.pi) / (2 * math.pi) * 10).astype(int) % 10
    by_sector = [np.flatnonzero(sector == s) for s in range(10)]
    filled = [s for s in range(10) if by_sector[s].size]
    counts, inliers = _inlier_counts(
        pts, _sample_indices(rng, n, by_sector, filled, n_iter), inlier_px
    )
    # The first sample with the most inliers (the loop kept a new best only when
    # strictly larger), and none if no sample had any.
    i_best = int(np.argmax(counts))
    best_n = int(counts[i_best])
    best = inliers[i_best] if best_n > 0 else None
    if best is None or best_n < 6:
        return None
    inl = best
    ell = None
    for _ in range(2):  # refit on the consensus, re-select, refit
        ell = fit_ellipse(pts[inl])
        if ell is None:
            return None
        C = conic_from_ellipse(*ell)
        inl = np.abs(sampson_distances(C, pts)) < inlier_px
        if np.count_nonzero(inl) < 6:
            return None
    ell = fit_ellipse(pts[inl])
    if ell is None:
        return None
    return inl, ell


def angular_coverage(pts: np.ndarray, ell: Ellipse, n_bins: int = 36) -> float:
    """Fraction of the ellipse's outline (in its own parametric angle) with points near it."""
    if len(pts) == 0:
        return 0.0
    (cx, cy), (a, b), th = ell
    c, s = math.cos(th), math.sin(th)
    dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
    u = (c * dx + s * dy) / max(a, 1e-9)
    v = (-s * dx + c * dy) / max(b, 1e-9)
    t = np.arctan2(v, u)
    bins = ((t + math.pi) / (2 * math.pi) * n_bins).astype(int) % n_bins
    return float(np.unique(bins).size) / n_bins


def elliptical_radius_map(shape: tuple[int, int], ell: Ellipse) -> np.ndarray:
    """Normalised elliptical radius of every pixel centre of an (h, w) window."""
    h, w = shape
    (cx, cy), (a, b), th = ell
    c, s = math.cos(th), math.sin(th)
    x = np.arange(w, dtype=np.float32)[None, :] - cx
    y = np.arange(h, dtype=np.float32)[:, None] - cy
    u = (c * x + s * y) / max(a, 1e-9)
    v = (-s * x + c * y) / max(b, 1e-9)
    return np.sqrt(u * u + v * v)


def region_fractions(
    dark: np.ndarray, outer: Ellipse, inner: Ellipse, margin_px: float = 1.0
) -> tuple[float, float, float]:
    """(dark fraction of the band, bright fraction inside the inner ellipse, its pixel count).

    ``dark`` (h, w) bool in the same pixel coordinates as the ellipses. The
    band is the ring between the ellipses, ``margin_px`` clear of both
    (blurred edges are neither dark nor bright); the inner region likewise.
    """
    ro = elliptical_radius_map(dark.shape, outer)
    ri = elliptical_radius_map(dark.shape, inner)
    mo = margin_px / max(min(outer[1]), 1.0)
    mi = margin_px / max(min(inner[1]), 1.0)
    band = (ro < 1.0 - mo) & (ri > 1.0 + mi)
    hole = ri < 1.0 - mi
    nb, nh = int(np.count_nonzero(band)), int(np.count_nonzero(hole))
    if nb == 0 or nh == 0:
        return 0.0, 0.0, 0
    return (
        float(np.count_nonzero(dark & band)) / nb,
        float(np.count_nonzero(~dark & hole)) / nh,
        nh,
    )


def normalised_radius(pts: np.ndarray, ell: Ellipse) -> np.ndarray:
    """Each point's (N, 2) normalised elliptical radius with respect to ``ell``."""
    (cx, cy), (a, b), th = ell
    c, s = math.cos(th), math.sin(th)
    dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
    u = (c * dx + s * dy) / max(a, 1e-9)
    v = (-s * dx + c * dy) / max(b, 1e-9)
    return np.sqrt(u * u + v * v)
