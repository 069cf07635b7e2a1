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


def test_packaged_table_drives_the_controller_in_accuracy_mode():
    from dynmarker.control.family_choice import packaged_table
    from dynmarker.control.marker_controller import MarkerController, MarkerControllerConfig
    from dynmarker.geometry.camera import preset
    from dynmarker.markers.screen_presets import screen_preset

    table = packaged_table()
    assert "accuracy_table" in table["command"]
    assert {"whycon", "aruco_board", "beacon"} <= set(table["families"])
    ctl = MarkerController(
        preset("640x480"),
        screen_preset("laptop").geometry(),
        MarkerControllerConfig(choice="accuracy", beacon_acquire=True),
    )
    fams = {d: ctl.expected_choice(d).candidate.family for d in (0.5, 6.0, 15.0)}
    assert fams == {0.5: "aruco_board", 6.0: "whycon", 15.0: "beacon"}
    with pytest.raises(ValueError, match="choice"):
        MarkerControllerConfig(choice="nearest")
