"""The height report at a capture time: interpolated, held briefly, refused when bad."""

import math

import pytest

from dynmarker.control.altitude import (
    HeightConfig,
    HeightTracker,
    RangeSample,
    height_from_range,
)
from dynmarker.control.attitude import AutopilotClock


def _tracker(offset_s=100.0):
    """A tracker whose clock is mapped by arrivals: autopilot = station + offset_s."""
    return HeightTracker(AutopilotClock()), offset_s


def test_interpolates_between_readings_in_station_time():
    h, off = _tracker()
    h.on_sample(RangeSample(off + 1.00, 5.00, 0.1, 40.0), 1.00)
    h.on_sample(RangeSample(off + 1.05, 5.10, 0.1, 40.0), 1.05)
    look = h.lookup(1.025)
    assert look.status == "ok" and look.range_m == pytest.approx(5.05)
    assert h.lookup(1.0).range_m == pytest.approx(5.0)
    # Before the first reading there is nothing.
    assert h.lookup(0.9).status == "missing"
    assert HeightTracker(AutopilotClock()).lookup(1.0).status == "missing"


def test_newest_held_briefly_then_stale():
    h, off = _tracker()
    h.on_sample(RangeSample(off + 2.0, 8.0, 0.1, 40.0), 2.0)
    assert h.lookup(2.2).status == "ok" and h.lookup(2.2).range_m == 8.0
    stale = h.lookup(2.0 + HeightConfig().max_hold_s + 0.01)
    assert stale.status == "stale" and stale.range_m is None and not stale.usable


def test_a_gap_in_the_readings_is_stale():
    h, off = _tracker()
    h.on_sample(RangeSample(off + 1.0, 4.0, 0.1, 40.0), 1.0)
    h.on_sample(RangeSample(off + 2.0, 3.0, 0.1, 40.0), 2.0)
    assert h.lookup(1.5).status == "stale"


def test_out_of_range_and_invalid_readings_are_refused_and_counted():
    h, off = _tracker()
    h.on_sample(RangeSample(off + 1.0, 9.0, 0.1, 40.0), 1.0)
    # "No return": the sensor's max + 1 cm ends what the last good reading said.
    h.on_sample(RangeSample(off + 1.05, 40.01, 0.1, 40.0), 1.05)
    assert h.n_invalid == 1
    assert h.lookup(1.06).status == "out_of_range"
    assert h.lookup(1.03).status == "out_of_range"  # between a good and a bad one
    h.on_sample(RangeSample(off + 1.10, math.nan, 0.1, 40.0), 1.10)
    h.on_sample(RangeSample(math.inf, 5.0, 0.1, 40.0), 1.12)
    assert h.n_invalid == 3
    assert h.lookup(1.11).status == "out_of_range"
    # A reordered or repeated reading is ignored, and counted.
    h.on_sample(RangeSample(off + 1.0, 9.0, 0.1, 40.0), 1.2)
    assert h.n_out_of_order == 1


def test_height_from_slant_range():
    assert height_from_range(10.0, 0.0, 0.0) == pytest.approx(10.0)
    r = 10.0 / math.cos(math.radians(20))
    assert height_from_range(r, math.radians(20), 0.0) == pytest.approx(10.0)
    r = 10.0 / (math.cos(0.1) * math.cos(0.2))
    assert height_from_range(r, 0.1, 0.2) == pytest.approx(10.0)


def test_bad_config():
    with pytest.raises(ValueError, match="max_hold_s"):
        HeightConfig(max_hold_s=-1.0)
