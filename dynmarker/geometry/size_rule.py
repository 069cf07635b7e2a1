"""The paper's marker size rule and the ArUco/WhyCon switch distance, pure math.

The paper (section III.A.1) writes the size rule as m_size = 2·h·tan(φ_max·s),
0 < s ≤ 1, "s = 1 gives the maximum marker for the field of view", and then
the camera's freedom angle as θ_max = φ_max/2 − atan(m_size / (2·h)). Those two
only agree if φ in the size rule is the **half** field of view: a marker of
size m at distance h subtends a half angle atan(m / (2·h)), so filling the view
(s = 1) means atan(m / (2·h)) = φ_half. We use that consistent form throughout:

    m_size = 2 · h · tan(s · φ_half),          0 < s ≤ 1
    θ_max  = φ_half − atan(m_size / (2 · h))   (= (1 − s) · φ_half)

with φ_half = ``CameraModel.half_fov_min_rad`` (half of the narrower view, so
the marker fits both ways).
"""

from __future__ import annotations

import math


def _check_positive(name: str, value: float) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _check_half_fov(half_fov_rad: float) -> float:
    half_fov_rad = _check_positive("half_fov_rad", half_fov_rad)
    if half_fov_rad >= math.pi / 2:
        raise ValueError(f"half_fov_rad must be below π/2, got {half_fov_rad}")
    return half_fov_rad


def marker_size_m(distance_m: float, half_fov_rad: float, s: float) -> float:
    """m_size = 2·h·tan(s·φ_half): the marker side that fills a fraction s of the half view.

    ``distance_m`` is the camera-to-marker distance h, ``half_fov_rad`` φ_half,
    ``s`` in (0, 1].
    """
    h = _check_positive("distance_m", distance_m)
    phi = _check_half_fov(half_fov_rad)
    if not (isinstance(s, int | float) and 0.0 < s <= 1.0):
        raise ValueError(f"scale factor s must be in (0, 1], got {s!r}")
    return 2.0 * h * math.tan(s * phi)


def freedom_angle_rad(distance_m: float, half_fov_rad: float, marker_m: float) -> float:
    """θ_max = φ_half − atan(m / (2·h)): how far the camera may tilt before the marker leaves view.

    Negative when the marker is larger than the view.
    """
    h = _check_positive("distance_m", distance_m)
    phi = _check_half_fov(half_fov_rad)
    m = _check_positive("marker_m", marker_m)
    return phi - math.atan(m / (2.0 * h))


def apparent_side_px(marker_m: float, distance_m: float, fx_px: float) -> float:
    """Side in image pixels of a fronto-parallel marker of side ``marker_m`` at ``distance_m``."""
    m = _check_positive("marker_m", marker_m)
    h = _check_positive("distance_m", distance_m)
    f = _check_positive("fx_px", fx_px)
    return f * m / h


def distance_for_side_px(marker_m: float, side_px: float, fx_px: float) -> float:
    """Distance at which a fronto-parallel marker of side ``marker_m`` spans ``side_px`` pixels."""
    m = _check_positive("marker_m", marker_m)
    p = _check_positive("side_px", side_px)
    f = _check_positive("fx_px", fx_px)
    return f * m / p


def largest_square_marker_mm(
    screen_width_mm: float, screen_height_mm: float, cells: int, quiet_cells: float = 1.0
) -> float:
    """Largest ArUco marker side (mm) that fits the screen with a quiet zone of
    ``quiet_cells`` marker cells on every side; ``cells`` counts the marker's
    cells per side including its black border (6 for 4x4)."""
    w = _check_positive("screen_width_mm", screen_width_mm)
    hgt = _check_positive("screen_height_mm", screen_height_mm)
    if cells < 3:
        raise ValueError(f"cells must be at least 3, got {cells}")
    if quiet_cells < 0:
        raise ValueError(f"quiet_cells must be >= 0, got {quiet_cells}")
    return min(w, hgt) / (1.0 + 2.0 * quiet_cells / cells)


def switch_distance_m(
    fx_px: float, largest_marker_m: float, min_side_px: float, margin: float = 2.0
) -> float:
    """Distance below which the ArUco board is used instead of WhyCon.

    It is where the largest board marker that fits the screen still spans
    ``margin × min_side_px`` image pixels: ``min_side_px`` is the smallest side
    the detector reads reliably (about 14 px for 4x4, from the perception
    figures), ``margin`` ≥ 1 the safety factor. With the paper's setup (15 cm
    marker, ArUco range 1.5 m, switch at 1.2 m) the implied margin was 1.25.
    """
    if not (isinstance(margin, int | float) and margin >= 1.0 and math.isfinite(margin)):
        raise ValueError(f"margin must be >= 1, got {margin!r}")
    return distance_for_side_px(largest_marker_m, min_side_px * margin, fx_px)
