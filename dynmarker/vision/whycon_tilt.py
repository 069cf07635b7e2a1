"""Does a steeply tilted, partly broken WhyCon ring's inner edge agree with its outer ellipse?

Seen 60-75 deg off its normal, a ring's band is a few pixels wide along the
minor axis, and a glare spot on the band breaks it open. The cold
occlusion-tolerant fit (``WhyConDetector._verify_occluded`` from a convex-hull
prior) still finds the outer ellipse well (its outline is long and mostly
intact: ~0.2-0.4 px RMS from the truth on the perception harness's 70 deg
scenes), but a free fit of the short inner outline is pulled ~1 px by the glare
that sits on it. The free inner and outer ellipses then agree on no plane,
and the concentric-centre test rejects rings whose range is within 2 %.

The test here asks the inner edge a narrower question, which the glare-biased
part of it cannot fake: the outer ellipse alone gives two circle poses (two
normals); for each, and for each model's inner/outer ratio, the inner circle's
image is fully determined. The ring is accepted when one of those predicted
inner ellipses has the support of most of the measured inner edge points,
spread around its outline (the glared arc is a minority of outliers). A
wrong outer ellipse (a biased range) predicts an inner ellipse the points do
not follow; a ground blob's inner edge follows no model's ratio.

Pure numpy on undistorted pixel coordinates; ``K`` maps normalised to pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from dynmarker.geometry.circle_pose import (
    candidate_normals,
    conic_from_circle,
    plane_cuts,
    sampson_distances,
)


@dataclass(frozen=True)
class InnerSupport:
    """The best-supported (normal, ratio) hypothesis for the inner edge.

    ``normal_index``: which of ``candidate_normals(C_outer)`` (0 or 1);
    ``ratio_index``: which of the ratios given; ``inlier_frac``: inner edge
    points within the tolerance of the predicted inner ellipse; ``coverage``:
    fraction of that ellipse's outline (36 bins of its parametric angle) with
    an inlier; ``runner_up_ratio_frac``: the best inlier fraction of any other
    ratio (1.0 when the ratios cannot be told apart, 0.0 with one ratio);
    ``normal_fracs``: the inlier fraction of each normal's prediction at that
    ratio (the two poses' inner ellipses differ by up to ~1 px at 60 px and 70
    deg: which normal is the true one).
    """

    normal_index: int
    ratio_index: int
    inlier_frac: float
    coverage: float
    runner_up_ratio_frac: float
    normal_fracs: tuple[float, float] = (0.0, 0.0)  # each normal's, at ``ratio_index``


def predicted_inner_conics_px(
    C_outer_n: np.ndarray, ratios: list[float], K: np.ndarray
) -> list[list[np.ndarray]]:
    """Image conics (undistorted pixels) of the inner circle: [normal][ratio] -> (3, 3).

    ``C_outer_n``: the outer ellipse's conic in normalised camera coordinates.
    The circle of each normal's plane cut (at unit plane distance; the scale
    does not change the image) is shrunk about its centre by each ratio and
    projected. Raises ValueError if the conic gives no circle pose.
    """
    N, rays, radii = plane_cuts(C_outer_n, candidate_normals(C_outer_n))
    K_inv = np.linalg.inv(np.asarray(K, dtype=np.float64))
    out: list[list[np.ndarray]] = []
    for n, ray, r in zip(N, rays, radii, strict=True):
        centre = ray / float(n @ ray)  # on the plane n . x = 1
        row = []
        for rho in ratios:
            if not 0.0 < rho < 1.0:
                raise ValueError(f"inner/outer ratio must be in (0, 1), got {rho}")
            C_n = conic_from_circle(centre, n, float(r) * rho)
            C_px = K_inv.T @ C_n @ K_inv
            row.append(C_px / np.linalg.norm(C_px))
        out.append(row)
    return out


def _coverage(C_px: np.ndarray, pts_px: np.ndarray, n_bins: int = 36) -> float:
    """Fraction of the ellipse ``C_px``'s outline (parametric angle bins) near ``pts_px``."""
    if len(pts_px) == 0:
        return 0.0
    A = C_px[:2, :2]
    centre = np.linalg.solve(A, -C_px[:2, 2])
    w, V = np.linalg.eigh(A)
    d = pts_px - centre
    u = d @ V[:, 0] * math.sqrt(abs(w[0]))
    v = d @ V[:, 1] * math.sqrt(abs(w[1]))
    t = np.arctan2(v, u)
    bins = ((t + math.pi) / (2 * math.pi) * n_bins).astype(int) % n_bins
    return float(np.unique(bins).size) / n_bins


def inner_support(
    C_outer_n: np.ndarray,
    inner_pts_px: np.ndarray,
    ratios: list[float],
    K: np.ndarray,
    *,
    tol_px: float,
) -> InnerSupport | None:
    """The hypothesis (normal, ratio) whose predicted inner ellipse most inner points follow.

    ``inner_pts_px`` (M, 2): sub-pixel inner edge points, undistorted pixels.
    None if there are fewer than 6 points or the outer conic gives no pose.
    """
    pts = np.asarray(inner_pts_px, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 6:
        return None
    if tol_px <= 0:
        raise ValueError(f"tol_px must be positive, got {tol_px}")
    try:
        conics = predicted_inner_conics_px(C_outer_n, ratios, K)
    except (ValueError, np.linalg.LinAlgError):
        return None
    frac = np.zeros((len(conics), len(ratios)))
    masks: dict[tuple[int, int], np.ndarray] = {}
    for k, row in enumerate(conics):
        for j, C in enumerate(row):
            m = np.abs(sampson_distances(C, pts)) < tol_px
            masks[k, j] = m
            frac[k, j] = np.count_nonzero(m) / len(pts)
    k, j = np.unravel_index(int(np.argmax(frac)), frac.shape)
    others = [frac[:, i].max() for i in range(len(ratios)) if i != j]
    return InnerSupport(
        normal_index=int(k),
        ratio_index=int(j),
        inlier_frac=float(frac[k, j]),
        coverage=_coverage(conics[k][j], pts[masks[k, j]]),
        runner_up_ratio_frac=float(max(others)) if others else 0.0,
        normal_fracs=(float(frac[0, j]), float(frac[1, j])),
    )


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``img`` (float32) sampled at (x, y) of any shape, bilinear, border replicated."""
    shape = x.shape
    out = cv2.remap(
        img,
        x.reshape(-1, 1).astype(np.float32),
        y.reshape(-1, 1).astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return out.reshape(shape).astype(np.float64)


def local_level_edges(
    L: np.ndarray, pts: np.ndarray, reach_px: float = 3.0, step_px: float = 0.25
) -> tuple[np.ndarray, np.ndarray]:
    """Edge points (N, 2) moved to the half-way crossing of their own profile's levels.

    Along the image gradient at each point, ``L`` (h, w, linear light) is
    sampled from ``-reach_px`` to ``+reach_px``; the dark side's minimum and
    the bright side's maximum are the edge's own black and white, and the
    point moves to where the profile crosses half-way between them (the
    crossing nearest the point). A glare spot adds light to both sides of
    the edges under it, so a crossing of one global level there is pulled
    toward the dark side; the local level follows the added light.

    Returns the moved points and a mask (N,) of those with a crossing and an
    edge rise of at least half the median rise (the rest are washed out).
    """
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    n = len(p)
    if n == 0:
        return p.copy(), np.zeros(0, bool)
    Lf = np.ascontiguousarray(L, dtype=np.float32)
    gx = cv2.Sobel(Lf, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(Lf, cv2.CV_32F, 0, 1, ksize=3)
    g = np.stack([_bilinear(gx, p[:, 0], p[:, 1]), _bilinear(gy, p[:, 0], p[:, 1])], axis=1)
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    s = np.arange(-reach_px, reach_px + 1e-9, step_px)
    xs = p[:, 0:1] + s[None, :] * g[:, 0:1]
    ys = p[:, 1:2] + s[None, :] * g[:, 1:2]
    v = _bilinear(Lf, xs, ys)  # (N, S), rising with s
    i0 = int(np.argmin(np.abs(s)))
    lo = v[:, : i0 + 1].min(axis=1)
    hi = v[:, i0:].max(axis=1)
    mid = 0.5 * (lo + hi)
    above = v >= mid[:, None]
    # Crossings between samples k and k + 1 (below, then at or above).
    cross = ~above[:, :-1] & above[:, 1:]
    k_idx = np.arange(len(s) - 1)[None, :]
    dist = np.where(cross, np.abs(k_idx + 0.5 - i0), np.inf)
    k = np.argmin(dist, axis=1)
    ok = np.isfinite(dist[np.arange(n), k])
    va, vb = v[np.arange(n), k], v[np.arange(n), k + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(vb > va, (mid - va) / (vb - va), 0.5)
    s_cross = s[k] + np.clip(t, 0.0, 1.0) * step_px
    moved = p + s_cross[:, None] * g
    rise = hi - lo
    ok &= rise >= 0.5 * float(np.median(rise))
    return moved, ok
