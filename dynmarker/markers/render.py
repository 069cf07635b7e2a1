"""Render a marker spec into the exact 8-bit image a display shows.

The rasterisation rule is deliberately simple so the browser display
(``display_web/render.js``) reproduces it pixel for pixel with IEEE doubles:
every device pixel is sampled once at its centre, mapped into the drawing's
own frame, and coloured black (0) or white (255). No anti-aliasing: a marker
pixel is one device pixel. Operations are done in the same order here and in
JavaScript, so the same floating-point values decide every pixel.

For a pixel centre (px, py) = (x + 0.5, y + 0.5) in screen pixels:

* centre of the drawing: cx = W / 2 + off_x * ppmm, cy = H / 2 + off_y * ppmm;
* dx = px - cx, dy = py - cy;
* WhyCon: r2 = dx*dx + dy*dy; black when ri*ri <= r2 < ro*ro with radii in px;
* beacon: black inside the patch, |dx| < w/2 and |dy| < h/2 with w, h in px,
  when the chip shows "1" (``render`` draws chip 0; ``render_beacon`` either state);
* ArUco board: board coordinates u = c*dx + s*dy, v = -s*dx + c*dy (the
  inverse of a rotation by rotation_deg; c, s exactly 1/0/-1 for multiples of
  90 degrees), then u += bw/2, v += bh/2; the marker is found by pitch and
  the cell by floor(local * cells / L).

This module needs cv2 only for the ArUco dictionaries' bits, not for drawing.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from dynmarker.markers.dictionaries import custom_dictionary
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard, Beacon, Blank, MarkerSpec, WhyCon


class SpecDoesNotFitError(ValueError):
    """The spec with its quiet zone is larger than the screen."""


@lru_cache(maxsize=64)
def aruco_bits(dictionary: str, marker_id: int) -> np.ndarray:
    """The marker's cells including the black border: shape (cells, cells), 1 = white."""
    custom = custom_dictionary(dictionary)
    if custom is not None:
        bits = np.pad(custom.bits[int(marker_id)], 1, constant_values=0)
        bits.setflags(write=False)
        return bits
    import cv2  # only the dictionary tables; detection lives in dynmarker.vision

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = d.markerSize + 2
    img = cv2.aruco.generateImageMarker(d, int(marker_id), cells, borderBits=1)
    bits = (img > 127).astype(np.uint8)
    bits.setflags(write=False)
    return bits


def rotation_cos_sin(rotation_deg: float) -> tuple[float, float]:
    """cos and sin of the rotation, exact for multiples of 90 degrees (as in render.js)."""
    q = rotation_deg / 90.0
    if q == math.floor(q):
        k = int(q) % 4
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[k]
    a = rotation_deg * math.pi / 180.0
    return (math.cos(a), math.sin(a))


def check_fits(spec: MarkerSpec, screen: ScreenGeometry) -> None:
    """Raise SpecDoesNotFitError, naming the sizes, if the spec does not fit the screen."""
    if isinstance(spec, Blank):
        return
    w_mm, h_mm = spec.extent_mm()
    ox, oy = spec.center_offset_mm
    need_w = w_mm + 2 * abs(ox)
    need_h = h_mm + 2 * abs(oy)
    sw, sh = screen.size_mm
    # A hair of tolerance: a spec sized to the screen by the controller must fit.
    tol = 1e-6
    if need_w > sw + tol or need_h > sh + tol:
        raise SpecDoesNotFitError(
            f"{spec.kind} needs {need_w:.1f} x {need_h:.1f} mm (with quiet zone and offset) "
            f"but the screen is {sw:.1f} x {sh:.1f} mm "
            f"({screen.width_px} x {screen.height_px} px at {screen.px_per_mm:g} px/mm)"
        )


def _window(spec: MarkerSpec, screen: ScreenGeometry) -> tuple[slice, slice]:
    """Rows and columns that can hold a black pixel: the drawing's extent plus a guard.

    Only a speed-up: pixels outside are white whatever the rule says, because
    the extent bounds every black pixel.
    """
    ppmm = screen.px_per_mm
    w_mm, h_mm = spec.extent_mm()
    cx = screen.width_px / 2 + spec.center_offset_mm[0] * ppmm
    cy = screen.height_px / 2 + spec.center_offset_mm[1] * ppmm
    hw, hh = w_mm * ppmm / 2 + 2, h_mm * ppmm / 2 + 2
    x0 = max(0, math.floor(cx - hw))
    x1 = min(screen.width_px, math.ceil(cx + hw))
    y0 = max(0, math.floor(cy - hh))
    y1 = min(screen.height_px, math.ceil(cy + hh))
    return slice(y0, y1), slice(x0, x1)


def _pixel_offsets(
    spec: MarkerSpec, screen: ScreenGeometry, rows: slice, cols: slice
) -> tuple[np.ndarray, np.ndarray]:
    """dx, dy of the window's pixel centres from the drawing's centre, px: (1, w), (h, 1)."""
    ppmm = screen.px_per_mm
    cx = screen.width_px / 2 + spec.center_offset_mm[0] * ppmm
    cy = screen.height_px / 2 + spec.center_offset_mm[1] * ppmm
    dx = (np.arange(cols.start, cols.stop, dtype=np.float64) + 0.5) - cx
    dy = (np.arange(rows.start, rows.stop, dtype=np.float64) + 0.5) - cy
    return dx[None, :], dy[:, None]


def _render_whycon(spec: WhyCon, screen: ScreenGeometry, rows: slice, cols: slice) -> np.ndarray:
    dx, dy = _pixel_offsets(spec, screen, rows, cols)
    ro = spec.outer_diameter_mm * screen.px_per_mm / 2
    ri = spec.inner_diameter_mm * screen.px_per_mm / 2
    r2 = dx * dx + dy * dy
    black = (r2 >= ri * ri) & (r2 < ro * ro)
    return np.where(black, 0, 255).astype(np.uint8)


def _board_table(spec: ArucoBoard) -> np.ndarray:
    """Every marker's cells stacked: shape (n_markers, cells, cells), 1 = white."""
    return np.stack([aruco_bits(spec.dictionary, i) for i in spec.ids])


def _render_board_general(
    spec: ArucoBoard, screen: ScreenGeometry, rows: slice, cols: slice
) -> np.ndarray:
    """The rasterisation rule applied pixel by pixel: any rotation."""
    ppmm = screen.px_per_mm
    dx, dy = _pixel_offsets(spec, screen, rows, cols)
    c, s = rotation_cos_sin(spec.rotation_deg)
    bw_mm, bh_mm = spec.board_size_mm()
    u = c * dx + s * dy + bw_mm * ppmm / 2
    v = -s * dx + c * dy + bh_mm * ppmm / 2
    L = spec.marker_length_mm * ppmm
    pitch = (spec.marker_length_mm + spec.separation_mm) * ppmm
    cells = spec.cells
    col = np.floor(u / pitch)
    row = np.floor(v / pitch)
    lu = u - col * pitch
    lv = v - row * pitch
    inside = (col >= 0) & (col < spec.cols) & (row >= 0) & (row < spec.rows)
    inside &= (lu >= 0) & (lu < L) & (lv >= 0) & (lv < L)
    cu = np.clip(np.floor(lu * cells / L), 0, cells - 1).astype(np.int64)
    cv_ = np.clip(np.floor(lv * cells / L), 0, cells - 1).astype(np.int64)
    idx = np.clip(row, 0, spec.rows - 1).astype(np.int64) * spec.cols + np.clip(
        col, 0, spec.cols - 1
    ).astype(np.int64)
    white = _board_table(spec)[idx, cv_, cu].astype(bool)
    out = np.full(inside.shape, 255, dtype=np.uint8)
    out[inside & ~white] = 0
    return out


def _axis_cells(w: np.ndarray, n: int, pitch: float, L: float, cells: int) -> np.ndarray:
    """Board-wide cell index along one axis for 1-D board coordinates w; -1 off the markers.

    The same operations as the general rule, on one axis: for rotations by
    multiples of 90 degrees each board coordinate depends on x or on y only.
    """
    m = np.floor(w / pitch)
    lw = w - m * pitch
    inside = (m >= 0) & (m < n) & (lw >= 0) & (lw < L)
    cell = np.clip(np.floor(lw * cells / L), 0, cells - 1)
    return np.where(inside, m * cells + cell, -1).astype(np.int64)


def _render_board_axis_aligned(
    spec: ArucoBoard, screen: ScreenGeometry, rows: slice, cols: slice
) -> np.ndarray:
    """The same pixels as the general rule for multiples of 90 degrees, by two 1-D gathers.

    A speed-up only (the headless agent renders every show): a 1080p board
    takes a few ms instead of tens. tests/markers checks both paths agree.
    """
    ppmm = screen.px_per_mm
    dx, dy = _pixel_offsets(spec, screen, rows, cols)
    dx, dy = dx[0], dy[:, 0]
    c, s = rotation_cos_sin(spec.rotation_deg)
    bw_mm, bh_mm = spec.board_size_mm()
    hw = bw_mm * ppmm / 2
    hh = bh_mm * ppmm / 2
    L = spec.marker_length_mm * ppmm
    pitch = (spec.marker_length_mm + spec.separation_mm) * ppmm
    cells = spec.cells
    # Board-wide bit grid with one white row and column at the end, picked by index -1.
    table = _board_table(spec)
    grid = np.ones((spec.rows * cells + 1, spec.cols * cells + 1), dtype=np.uint8)
    for k in range(len(spec.ids)):
        r, q = divmod(k, spec.cols)
        grid[r * cells : (r + 1) * cells, q * cells : (q + 1) * cells] = table[k]
    if s == 0.0:  # 0 or 180 degrees: u from x, v from y
        gu = _axis_cells(c * dx + hw, spec.cols, pitch, L, cells)
        gv = _axis_cells(c * dy + hh, spec.rows, pitch, L, cells)
        white = grid[gv][:, gu]
    else:  # 90 or 270 degrees: u from y, v from x
        gu = _axis_cells(s * dy + hw, spec.cols, pitch, L, cells)
        gv = _axis_cells(-s * dx + hh, spec.rows, pitch, L, cells)
        white = grid[:, gu][gv].T
    return np.where(white.astype(bool), 255, 0).astype(np.uint8)


def _render_board(spec: ArucoBoard, screen: ScreenGeometry, rows: slice, cols: slice) -> np.ndarray:
    c, s = rotation_cos_sin(spec.rotation_deg)
    if c == 0.0 or s == 0.0:
        return _render_board_axis_aligned(spec, screen, rows, cols)
    return _render_board_general(spec, screen, rows, cols)


def _render_beacon(
    spec: Beacon, screen: ScreenGeometry, rows: slice, cols: slice, dark: bool
) -> np.ndarray:
    dx, dy = _pixel_offsets(spec, screen, rows, cols)
    hw = spec.width_mm * screen.px_per_mm / 2
    hh = spec.height_mm * screen.px_per_mm / 2
    black = (np.abs(dx) < hw) & (np.abs(dy) < hh) & dark
    return np.where(black, 0, 255).astype(np.uint8)


def render_beacon(spec: Beacon, screen: ScreenGeometry, dark: bool) -> np.ndarray:
    """The framebuffer of a beacon in one state: the patch black (``dark``) or all white."""
    check_fits(spec, screen)
    out = np.full((screen.height_px, screen.width_px), 255, dtype=np.uint8)
    rows, cols = _window(spec, screen)
    out[rows, cols] = _render_beacon(spec, screen, rows, cols, dark)
    return out


def render(spec: MarkerSpec, screen: ScreenGeometry) -> np.ndarray:
    """The framebuffer a display shows for ``spec``: shape (height_px, width_px), uint8.

    White background; the drawing centred at the screen centre plus the
    spec's offset. Raises SpecDoesNotFitError when it does not fit.
    """
    check_fits(spec, screen)
    out = np.full((screen.height_px, screen.width_px), 255, dtype=np.uint8)
    if isinstance(spec, Blank):
        return out
    if isinstance(spec, Beacon):
        return render_beacon(spec, screen, dark=spec.code[0] == "1")
    rows, cols = _window(spec, screen)
    if isinstance(spec, WhyCon):
        out[rows, cols] = _render_whycon(spec, screen, rows, cols)
    elif isinstance(spec, ArucoBoard):
        out[rows, cols] = _render_board(spec, screen, rows, cols)
    else:
        raise TypeError(f"unknown marker spec {type(spec).__name__}")
    return out
