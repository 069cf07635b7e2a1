"""Tiny WhyCon rings found by their hole: seeds for the model fit where segmentation fails.

A ring of ~7-9 px (the largest ring a laptop holds, seen from 8-9 m) keeps
a hole brighter than its band, but the band, blurred into the bezel or the
ground a pixel beyond the screen's edge, joins them into one dark component
whose centroid is not in the hole: the segmentation of ``whycon`` rejects it
at every threshold. Here the candidates are the peaks of a ring filter (a
disk's mean grey less an annulus's, at a few ring sizes; no global threshold,
which the frame's statistics could not place: the screen is 0.05 % of the
pixels). Each peak is kept if, along 12 rays from it, a band darker than the
hole by the contrast closes it in every direction, at about the same radius
all round, with the screen's white beyond the band in enough directions.
Each seed is a centre and an outer radius for ``whycon_fit``; the fit (the
screen's surround modelled) and the detector's checks decide.

Pure numpy and OpenCV, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

#: Directions the band is looked for in (a band must close the hole in all of them).
_N_DIRECTIONS = 12
#: The least share of directions in which the screen's white lies beyond the band. The
#: largest ring a 16:9 screen holds has white beyond it in 8-9 of 12 (all but toward the
#: near edges); specks of ground texture, ringed by more texture, in 0-2 of 12
#: (measured on the default rig's ground). Each seed costs a model fit (~0.1-0.4 s
#: of CPU), so this is also what keeps a frame of bare ground cheap.
MIN_WHITE_AROUND = 0.3


@dataclass(frozen=True)
class HoleSeed:
    """A hole that a ring's band encloses: its centre (frame px) and the ring's radius."""

    center_px: tuple[float, float]
    outer_radius_px: float
    contrast_grey: float  # the hole's peak over the darkest direction's band, grey levels
    roundness: float  # the band radius's spread over its mean (0: round)
    white_around: float  # the share of directions as bright as the hole beyond the band


def hole_seeds(
    img: np.ndarray,
    ratios: list[float],
    *,
    max_outer_px: float,
    min_outer_px: float,
    min_contrast: float,
    max_seeds: int,
    max_peaks: int = 24,
) -> list[HoleSeed]:
    """Seeds for rings from ``min_outer_px`` to ``max_outer_px``, best first, at most
    ``max_seeds``.

    No global threshold: a ring this small on a screen this small in the frame
    has no cut that the frame's own statistics would find (its white is
    0.05 % of the pixels). Candidates are the peaks of a ring filter (the mean
    grey of a disk less that of an annulus around it, at a few ring sizes),
    then each is checked along rays from its centre.
    """
    if not ratios:
        return []
    k_lo, k_hi = min(ratios), max(ratios)
    H, W = img.shape
    img_f = img.astype(np.float32)
    resp = None
    r_o = max(0.5 * min_outer_px, 2.0)
    while r_o <= 0.5 * max_outer_px + 1e-9:
        r = _ring_filter(img_f, r_o, k_lo)
        resp = r if resp is None else np.maximum(resp, r)
        r_o *= 1.35
    if resp is None:
        return []
    peaks = (resp >= cv2.dilate(resp, np.ones((5, 5), np.uint8))) & (resp > 0.5 * min_contrast)
    ys, xs = np.nonzero(peaks)
    if xs.size > max_peaks:
        top = np.argpartition(-resp[ys, xs], max_peaks)[:max_peaks]
        ys, xs = ys[top], xs[top]
    seeds: list[HoleSeed] = []
    for px, py in zip(xs, ys, strict=True):
        cx, cy = _peak_centre(img_f, int(px), int(py))
        sd = _seed_at(img_f, cx, cy, k_lo, k_hi, max_outer_px, min_outer_px, min_contrast, 1.0)
        if sd is not None:
            seeds.append(sd)
    seeds.sort(key=lambda s: -s.contrast_grey * (1.0 - s.roundness) * (0.25 + s.white_around))
    return seeds[:max_seeds]


def _first_minima(prof: np.ndarray, darker_than: float) -> tuple[np.ndarray, np.ndarray]:
    """Per direction (row), the first local minimum of the profile below ``darker_than``
    (the band; the darkest point further out may be the bezel or the ground beyond the
    screen, not the ring), and whether the direction has one."""
    nxt = np.concatenate([prof[:, 1:], prof[:, -1:]], axis=1)
    is_min = (prof <= nxt) & (prof < darker_than)
    return np.argmax(is_min, axis=1), is_min.any(axis=1)


def _ring_filter(img_f: np.ndarray, r_o: float, k: float) -> np.ndarray:
    """Mean grey of the hole's disk less the mean of the band's annulus, for rings of
    outer radius ``r_o`` px and inner/outer ratio ``k`` (grey levels; > 0 on a ring).
    (A difference of Gaussians is cheaper but ranks the ring lower among specks of
    texture: at 9 m it left the ring out of the peaks in a third more frames.)"""
    n = int(math.ceil(r_o)) + 1
    yy, xx = np.mgrid[-n : n + 1, -n : n + 1].astype(np.float32)
    rr = np.hypot(xx, yy)
    disk = (rr <= max(0.75 * k * r_o, 0.75)).astype(np.float32)
    mid = 0.5 * (1.0 + k) * r_o
    band = ((rr >= mid - 0.5) & (rr <= mid + 0.5)).astype(np.float32)
    kern = disk / disk.sum() - band / band.sum()
    return cv2.filter2D(img_f, cv2.CV_32F, kern, borderType=cv2.BORDER_REPLICATE)


def _peak_centre(img_f: np.ndarray, x: int, y: int) -> tuple[float, float]:
    """The hole's centre near a filter peak: the brightness-weighted centroid of the 3x3
    around it, above its darkest pixel."""
    H, W = img_f.shape
    x0, y0 = max(x - 1, 0), max(y - 1, 0)
    p = img_f[y0 : min(y + 2, H), x0 : min(x + 2, W)]
    w = p - p.min()
    if w.sum() <= 0:
        return float(x), float(y)
    yy, xx = np.mgrid[0 : p.shape[0], 0 : p.shape[1]]
    return float(x0 + (w * xx).sum() / w.sum()), float(y0 + (w * yy).sum() / w.sum())


def ring_at(
    img: np.ndarray,
    center_px: tuple[float, float],
    ratios: list[float],
    *,
    max_outer_px: float,
    min_outer_px: float,
    min_contrast: float,
    min_closed: float = 0.75,
) -> HoleSeed | None:
    """The ray test of ``hole_seeds`` at a given centre, the band closing the hole in
    ``min_closed`` of the directions (a tracked ring may be broken by a streak or a
    leg): a ring's hole, band and white beyond there, or None. For a ring fitted from a
    prior alone (the tracked fit): a model fit can explain other edges (a beacon's
    dark-to-bright boundary under rolling shutter was read as a 5 px ring), but a
    straight edge darkens only the directions on its one side."""
    if not ratios:
        return None
    return _seed_at(
        img.astype(np.float32),
        float(center_px[0]),
        float(center_px[1]),
        min(ratios),
        max(ratios),
        max_outer_px,
        min_outer_px,
        min_contrast,
        min_closed,
    )


def _seed_at(
    img_f: np.ndarray,
    cx: float,
    cy: float,
    k_lo: float,
    k_hi: float,
    max_outer_px: float,
    min_outer_px: float,
    min_contrast: float,
    min_closed: float,
) -> HoleSeed | None:
    """The rays from (cx, cy): a seed when a band closes the hole in ``min_closed`` of
    the directions at about one radius, with the screen's white beyond it in enough."""
    H, W = img_f.shape
    r_max = 0.5 * max_outer_px + 1.5
    if cx - r_max < 0 or cy - r_max < 0 or cx + r_max > W - 1 or cy + r_max > H - 1:
        return None
    radii = np.arange(0.5, r_max + 1e-9, 0.5)
    ang = np.linspace(0.0, 2 * math.pi, _N_DIRECTIONS, endpoint=False)
    # Grey along each direction (bilinear), shape (directions, radii).
    mx = (cx + np.outer(np.cos(ang), radii)).astype(np.float32)
    my = (cy + np.outer(np.sin(ang), radii)).astype(np.float32)
    prof = cv2.remap(img_f, mx, my, cv2.INTER_LINEAR)
    peak = float(cv2.getRectSubPix(img_f, (1, 1), (cx, cy))[0, 0])
    peak = max(peak, float(prof[:, 0].max()))
    k_band, closed = _first_minima(prof, peak - min_contrast)
    # Directions with no band darker than the hole by the contrast: the ring is open there.
    if closed.mean() < min_closed - 1e-9:
        return None
    band = prof[np.flatnonzero(closed), k_band[closed]]
    contrast = peak - float(band.max())  # the weakest closed direction's band
    r_band = radii[k_band[closed]]
    mean_r = float(r_band.mean())
    if mean_r <= 0.5:  # the darkest grey at the centre: no hole
        return None
    spread = float(r_band.std()) / mean_r
    if spread > 0.35:
        return None
    # The band's middle lies at (1 + k) / 2 of the outer radius.
    r_out = 2.0 * mean_r / (1.0 + 0.5 * (k_lo + k_hi))
    if not 0.5 * min_outer_px <= r_out <= 0.5 * max_outer_px:
        return None
    # Beyond the band, the screen's white: as bright as the hole (but for where the
    # bezel comes close). Specks of texture are mostly ringed by more texture.
    k_out = min(int(round((1.3 * r_out + 0.5) / 0.5)) - 1, radii.size - 1)
    white_around = float(np.mean(prof[:, k_out] >= peak - 0.5 * contrast))
    if white_around < MIN_WHITE_AROUND:
        return None
    return HoleSeed((cx, cy), r_out, contrast, spread, white_around)
