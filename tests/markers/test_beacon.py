"""The beacon spec, its schedule and its rendering."""

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from dynmarker.markers.beacon import chip_label, chips_between, flip_time_s, state_of_chip
from dynmarker.markers.render import render, render_beacon
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Beacon, MarkerSpec

SCREEN = ScreenGeometry(width_px=200, height_px=100, px_per_mm=2.0)


def test_spec_parses_by_kind_and_validates():
    spec = TypeAdapter(MarkerSpec).validate_python(
        {"kind": "beacon", "width_mm": 50, "height_mm": 20}
    )
    assert isinstance(spec, Beacon) and spec.code == "1001011" and spec.chip_ms == 125.0
    with pytest.raises(ValidationError, match="both 0 and 1"):
        Beacon(width_mm=10, height_mm=10, code="1111")
    with pytest.raises(ValidationError):
        Beacon(width_mm=10, height_mm=10, code="10x1")
    with pytest.raises(ValidationError):
        Beacon(width_mm=10, height_mm=10, chip_ms=5.0)


def test_render_states():
    spec = Beacon(width_mm=50, height_mm=20, center_offset_mm=(10.0, 0.0))
    dark = render_beacon(spec, SCREEN, dark=True)
    light = render_beacon(spec, SCREEN, dark=False)
    assert (light == 255).all()
    assert (dark == 0).sum() == 100 * 40  # 50 x 20 mm at 2 px/mm
    ys, xs = np.nonzero(dark == 0)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (70, 169, 30, 69)
    # render() draws chip 0: code "1..." starts dark.
    assert np.array_equal(render(spec, SCREEN), dark)


def test_schedule_flips_on_refreshes():
    # 125 ms chips on a 60 Hz panel: 7.5 refreshes, so a flip comes on the next refresh.
    assert flip_time_s(1.0, 0.125, 60.0, 1) == pytest.approx(1.0 + 8 / 60)
    assert flip_time_s(1.0, 0.125, 60.0, 2) == pytest.approx(1.0 + 15 / 60)
    chips = chips_between(1.0, 0.125, 60.0, 1.0, 1.3)
    assert [k for _, _, k in chips] == [0, 1, 2]
    assert chips[1][0] == pytest.approx(1.0 + 8 / 60) and chips[1][1] == pytest.approx(1.25)
    assert [state_of_chip("1001011", k) for k in range(8)] == [1, -1, -1, 1, -1, 1, 1, 1]


def test_chip_label_marks_windows_near_flips_unknown():
    def label(t_from):
        t = np.array(t_from)
        return chip_label("1001011", 0.125, t, t + 0.012, 0.005, 1 / 60).tolist()

    # Clear inside chip 0 (dark) and chip 1 (light).
    assert label([0.030, 0.170]) == [1, -1]
    # Ends within the timing error of the flip; starts within a refresh after it (the
    # display flips on its next refresh); starts before the beacon was presented.
    assert label([0.110, 0.130, -0.004]) == [0, 0, 0]
    # 5 ms further from the flip is sure again.
    assert label([0.100]) == [1]
