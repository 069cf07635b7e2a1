"""Tiny-ring seeds (``whycon_holes``): a drawn 8 px ring on a white screen patch is a seed
with about its radius; the same ring on mid-grey ground (no white beyond the band), a
ring broken open on one side, and a plain dark blob are not."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dynmarker.vision.whycon_holes import hole_seeds

RATIOS = [0.45, 0.60]


def _scene(surround: int, *, broken: bool = False, hole: bool = True) -> np.ndarray:
    """An 8 px ring (ratio 0.45) at (40.3, 30.6), drawn at 8x and area-averaged, blurred."""
    s = 8
    big = np.full((60 * s, 80 * s), 120, np.uint8)  # ground
    cx, cy = int(40.3 * s), int(30.6 * s)
    cv2.rectangle(big, (cx - 12 * s, cy - 6 * s), (cx + 12 * s, cy + 6 * s), surround, -1)
    cv2.circle(big, (cx, cy), 4 * s, 40, -1)
    if hole:
        cv2.circle(big, (cx, cy), int(0.45 * 4 * s), 230, -1)
    if broken:
        cv2.rectangle(big, (cx, cy - 2 * s), (cx + 5 * s, cy + 2 * s), surround, -1)
    img = cv2.resize(big, (80, 60), interpolation=cv2.INTER_AREA)
    return cv2.GaussianBlur(img, (0, 0), 0.7)


def _seeds(img):
    return hole_seeds(img, RATIOS, max_outer_px=12, min_outer_px=5, min_contrast=20, max_seeds=5)


def test_a_ring_on_a_white_screen_is_a_seed_with_its_radius():
    seeds = _seeds(_scene(230))
    assert len(seeds) == 1
    s = seeds[0]
    assert s.center_px == pytest.approx((40.3, 30.6), abs=0.7)
    assert s.outer_radius_px == pytest.approx(4.0, rel=0.25)
    assert s.white_around >= 0.9


@pytest.mark.parametrize(
    "kw",
    [
        {"surround": 120},  # on the ground: nothing white beyond the band
        {"surround": 230, "broken": True},  # the band open on one side (a quarter of it)
        {"surround": 230, "hole": False},  # a dark blob, no hole
    ],
)
def test_what_is_not_a_ring_is_no_seed(kw):
    assert _seeds(_scene(**kw)) == []


def test_no_ratios_no_seeds():
    assert hole_seeds(_scene(230), [], max_outer_px=12, min_outer_px=5, min_contrast=20,
                      max_seeds=5) == []  # fmt: skip
