"""Deterministic procedural ground textures for the synthetic camera.

The texture is periodic (it tiles without seams), so the synthetic camera can
wrap it over an unbounded ground plane, and so its mip pyramid can be built
with wrap-around borders. Radiance is linear, float32, in [0, 1].
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def _fractal_noise(rng: np.random.Generator, size_px: int, beta: float) -> np.ndarray:
    """Periodic 1/f^beta noise, zero mean, unit std: white noise shaped in Fourier space."""
    white = rng.standard_normal((size_px, size_px))
    f = np.fft.fftfreq(size_px)
    fr = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    fr[0, 0] = 1.0
    amp = fr ** (-beta / 2.0)
    amp[0, 0] = 0.0
    # The highest octave is left in: real ground has texture down to the texel.
    # amp is even in both frequencies, so the filtered spectrum of the real
    # white noise is Hermitian and the half spectrum (rfft2) holds all of it:
    # the same noise as the full complex transform to float64 rounding (the
    # float32 textures come out bit-identical, tested) at half the cost.
    half = size_px // 2 + 1
    noise = np.fft.irfft2(np.fft.rfft2(white) * amp[:, :half], s=white.shape)
    return (noise - noise.mean()) / (noise.std() + 1e-12)


def _draw_periodic(img: np.ndarray, draw) -> None:
    """Draw a shape at all nine wrap-around offsets so the tile stays seamless."""
    n = img.shape[0]
    for oy in (-n, 0, n):
        for ox in (-n, 0, n):
            draw(img, ox, oy)


def ground_texture(seed: int = 0, size_px: int = 1024, *, mean: float = 0.35) -> np.ndarray:
    """A seamless ground texture (size_px, size_px), float32 linear radiance in [0, 1].

    Fractal noise (soil, grass) plus scattered stones, leaves, cracks and a
    few straight-edged patches (paving, litter): edges and blobs of every
    size, so a detector tested on it meets corners and dark disks that are
    not markers. ``size_px`` must be a power of two (for the mip pyramid).
    """
    if size_px < 64 or size_px & (size_px - 1):
        raise ValueError(f"size_px must be a power of two >= 64, got {size_px}")
    rng = np.random.default_rng(seed)
    base = 0.6 * _fractal_noise(rng, size_px, 2.2) + 0.4 * _fractal_noise(rng, size_px, 1.2)
    img = (mean + 0.11 * base).astype(np.float32)
    scale = size_px / 1024.0

    def ellipses(count: int, r_lo: float, r_hi: float, lo: float, hi: float) -> None:
        for _ in range(count):
            cx, cy = rng.uniform(0, size_px, 2)
            a = rng.uniform(r_lo, r_hi) * scale
            b = a * rng.uniform(0.4, 1.0)
            ang = rng.uniform(0, 180)
            val = float(rng.uniform(lo, hi))

            def draw(im, ox, oy, cx=cx, cy=cy, a=a, b=b, ang=ang, val=val):
                cv2.ellipse(
                    im,
                    (int(cx + ox) * 16, int(cy + oy) * 16),
                    (max(1, int(a * 16)), max(1, int(b * 16))),
                    ang,
                    0,
                    360,
                    val,
                    -1,
                    cv2.LINE_AA,
                    4,
                )

            _draw_periodic(img, draw)

    def polys(count: int, lo: float, hi: float) -> None:
        for _ in range(count):
            cx, cy = rng.uniform(0, size_px, 2)
            w, h = rng.uniform(10, 60, 2) * scale
            ang = rng.uniform(0, math.pi)
            c, s = math.cos(ang), math.sin(ang)
            pts = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2 @ np.array([[c, s], [-s, c]])
            val = float(rng.uniform(lo, hi))

            def draw(im, ox, oy, pts=pts, cx=cx, cy=cy, val=val):
                p = np.round((pts + [cx + ox, cy + oy]) * 16).astype(np.int32)
                cv2.fillPoly(im, [p], val, cv2.LINE_AA, 4)

            _draw_periodic(img, draw)

    def cracks(count: int) -> None:
        for _ in range(count):
            p = rng.uniform(0, size_px, 2)
            pts = [p.copy()]
            heading = rng.uniform(0, 2 * math.pi)
            for _ in range(int(rng.integers(4, 12))):
                heading += rng.normal(0, 0.5)
                p = p + 12 * scale * np.array([math.cos(heading), math.sin(heading)])
                pts.append(p.copy())
            arr = np.array(pts)
            val = float(rng.uniform(0.08, 0.2))
            th = max(1, int(round(rng.uniform(1, 3) * scale)))

            def draw(im, ox, oy, arr=arr, val=val, th=th):
                q = np.round((arr + [ox, oy]) * 16).astype(np.int32)
                cv2.polylines(im, [q], False, val, th, cv2.LINE_AA, 4)

            _draw_periodic(img, draw)

    ellipses(int(160 * scale * scale), 2, 9, 0.1, 0.75)  # pebbles, dark and light
    ellipses(int(60 * scale * scale), 8, 25, 0.15, 0.6)  # leaves, stones, puddles
    polys(int(25 * scale * scale), 0.1, 0.8)  # paving slabs, paper, litter
    cracks(int(30 * scale * scale))
    np.clip(img, 0.0, 1.0, out=img)
    return img
