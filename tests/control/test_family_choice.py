"""Marker choice by expected accuracy."""

import pytest

from dynmarker.control.family_choice import Candidate, best_marker, expected_error_m

TABLE = {
    "families": {
        "whycon": [
            {"size_px": 10, "rate": 0.5, "rel_err_median": 0.03},
            {"size_px": 20, "rate": 1.0, "rel_err_median": 0.01},
            {"size_px": 80, "rate": 1.0, "rel_err_median": 0.004},
        ],
        "aruco_board": [
            {"size_px": 14, "rate": 0.2, "rel_err_median": 0.02},
            {"size_px": 30, "rate": 1.0, "rel_err_median": 0.003},
            {"size_px": 110, "rate": 1.0, "rel_err_median": 0.001},
        ],
        "beacon": {"bearing_err_px_median": 1.0},
    }
}
FX = 554.0


def test_expected_error_interpolates_and_penalises_misses():
    err, px = expected_error_m(Candidate("whycon", 0.15), 0.15 * FX / 20, FX, TABLE)
    assert px == pytest.approx(20.0)
    assert err == pytest.approx(0.15 * FX / 20 * 0.01)
    # Below the smallest measured size: never seen, the miss cost (the distance).
    err, _ = expected_error_m(Candidate("aruco_board", 0.05), 10.0, FX, TABLE)
    assert err == pytest.approx(10.0)
    # Beacon: pixel error over fx plus the height's error, when it spans >= 5 px.
    err, _ = expected_error_m(Candidate("beacon", 0.165), 15.0, FX, TABLE, height_rel_err=0.02)
    assert err == pytest.approx(15.0 * (1.0 / FX + 0.02))
    err, _ = expected_error_m(Candidate("beacon", 0.165), 40.0, FX, TABLE)
    assert err == pytest.approx(40.0)
    with pytest.raises(ValueError, match="unknown family"):
        expected_error_m(Candidate("qr", 0.1), 1.0, FX, TABLE)


def test_best_family_by_distance():
    cands = [
        Candidate("whycon", 0.15),
        Candidate("aruco_board", 0.12),
        Candidate("beacon", 0.165),
    ]
    # Close: the board is the most accurate; middle: WhyCon; far: only the beacon.
    assert best_marker(cands, 1.0, FX, TABLE).candidate.family == "aruco_board"
    assert best_marker(cands, 4.0, FX, TABLE).candidate.family == "whycon"
    assert best_marker(cands, 15.0, FX, TABLE).candidate.family == "beacon"
    with pytest.raises(ValueError):
        best_marker([], 1.0, FX, TABLE)
