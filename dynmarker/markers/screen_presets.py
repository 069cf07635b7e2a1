"""Screen presets: real-ish devices with their panel sizes, as ScreenGeometry.

The pixel pitch follows from the diagonal and the resolution (square
pixels): px_per_mm = hypot(w_px, h_px) / (diagonal_in * 25.4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dynmarker.markers.screen import ScreenGeometry

MM_PER_INCH = 25.4


@dataclass(frozen=True)
class ScreenPreset:
    name: str
    description: str
    width_px: int
    height_px: int
    diagonal_in: float
    #: Largest marker the rig may show, mm (None: whatever fits the screen).
    max_marker_mm: float | None = None

    @property
    def px_per_mm(self) -> float:
        return math.hypot(self.width_px, self.height_px) / (self.diagonal_in * MM_PER_INCH)

    def geometry(self) -> ScreenGeometry:
        return ScreenGeometry(
            width_px=self.width_px, height_px=self.height_px, px_per_mm=self.px_per_mm
        )


SCREEN_PRESETS: dict[str, ScreenPreset] = {
    # A 13.3" full-HD laptop panel: 294 x 166 mm, 6.5 px/mm.
    "laptop": ScreenPreset("laptop", '13.3" 1920x1080 laptop', 1920, 1080, 13.3),
    # A 9.7" iPad-class tablet: 197 x 148 mm, 10.4 px/mm.
    "tablet": ScreenPreset("tablet", '9.7" 2048x1536 tablet', 2048, 1536, 9.7),
    # A 6" phone, 19.5:9: 138 x 64 mm, 16.9 px/mm.
    "phone": ScreenPreset("phone", '6" 2340x1080 phone', 2340, 1080, 6.0),
    # The paper's foldable 13.1" OLED laptop: 290 x 163 mm; its largest marker was 15 cm.
    "paper-13.1": ScreenPreset(
        "paper-13.1", '13.1" 1920x1080 OLED (paper)', 1920, 1080, 13.1, max_marker_mm=150.0
    ),
}


def screen_preset(name: str) -> ScreenPreset:
    try:
        return SCREEN_PRESETS[name]
    except KeyError:
        raise ValueError(
            f"unknown screen preset {name!r}; known: {', '.join(SCREEN_PRESETS)}"
        ) from None
