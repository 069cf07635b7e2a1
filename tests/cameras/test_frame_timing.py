"""Per-frame lateness from arrival spacing (explicit times, no clock)."""

from __future__ import annotations

import pytest

from dynmarker.cameras.frame_timing import ArrivalBacklog

T = 1 / 30


def test_regular_frames_are_not_late():
    b = ArrivalBacklog(T)
    for k in range(40):
        assert b.on_arrival(1.0 + k * T) == pytest.approx(0.0, abs=1e-12)
    assert b.capture_error_s() == pytest.approx(0.0, abs=1e-12)


def test_a_stall_and_its_burst_are_measured_frame_by_frame():
    b = ArrivalBacklog(T, forget_s=1e9)  # no forgetting: exact bookkeeping
    t = 0.0
    for k in range(10):
        t = k * T
        b.on_arrival(t)
    # Frames 10..15 were held by a 200 ms stall and arrive 1 ms apart at its end.
    t_release = 9 * T + 0.200
    for i in range(6):
        late_true = (t_release + 0.001 * i) - (10 + i) * T
        assert b.on_arrival(t_release + 0.001 * i) == pytest.approx(late_true, abs=1e-9)
    # Afterwards, on time again.
    assert b.on_arrival(16 * T) == pytest.approx(0.0, abs=1e-9)


def test_a_lost_frame_is_forgotten():
    b = ArrivalBacklog(T, forget_s=0.1)
    for k in range(10):
        b.on_arrival(k * T)
    assert b.on_arrival(11 * T) == pytest.approx(T)  # frame 10 lost: looks one period late
    for k in range(12, 30):
        last = b.on_arrival(k * T)
    assert last < 0.001


def test_spread_needs_frames_and_bad_input_is_refused():
    b = ArrivalBacklog(T, min_frames=5)
    for k in range(4):
        b.on_arrival(k * T)
    assert b.capture_error_s() is None
    with pytest.raises(ValueError, match="backwards"):
        b.on_arrival(0.0)
    with pytest.raises(ValueError, match="finite"):
        b.on_arrival(float("nan"))
    with pytest.raises(ValueError, match="frame_period_s"):
        ArrivalBacklog(0.0)
