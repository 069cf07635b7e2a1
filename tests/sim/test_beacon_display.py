"""The simulated display blinks a beacon on its own refreshes."""

import numpy as np
import pytest

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Beacon, WhyCon
from dynmarker.sim.world import DisplayHistory

SCREEN = ScreenGeometry(width_px=200, height_px=100, px_per_mm=2.0)
BEACON = Beacon(width_mm=50, height_mm=20)


def test_frames_between_splits_a_beacon_at_its_flips():
    h = DisplayHistory(SCREEN)
    h.refresh_hz = 60.0
    h.add(1.0, 3, BEACON)
    parts = h.frames_between(1.05, 1.30)
    # Chips 0 (dark), 1 (light), 2 (light): flips at +8 and +15 refreshes.
    assert [round(a, 4) for a, _, _ in parts] == [1.05, round(1 + 8 / 60, 4), 1.25]
    dark = [bool((f.framebuffer == 0).any()) for _, _, f in parts]
    assert dark == [True, False, False]
    assert all(f.config_id == 3 for _, _, f in parts)
    assert parts[-1][1] == pytest.approx(1.30)


def test_other_specs_are_not_split():
    h = DisplayHistory(SCREEN)
    h.add(1.0, 1, WhyCon(outer_diameter_mm=40, inner_diameter_mm=20))
    parts = h.frames_between(1.05, 1.30)
    assert len(parts) == 1 and np.array_equal(parts[0][2].framebuffer, h.latest.framebuffer)


def test_at_gives_the_state_on_screen():
    h = DisplayHistory(SCREEN)
    h.refresh_hz = 60.0
    h.add(1.0, 3, BEACON)
    # Code 1001011: dark, light (from +8 refreshes), light, dark (from +23 refreshes).
    states = [bool((h.at(t).framebuffer == 0).any()) for t in (1.01, 1.14, 1.30, 1.40)]
    assert states == [True, False, False, True]
