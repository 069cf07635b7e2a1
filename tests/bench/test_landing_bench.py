"""dynmarker-bench landing: the statistics it reports, and its argument checks."""

from __future__ import annotations

import argparse

import pytest

from dynmarker.bench import landing as bench


def run_record(landed: bool, err: float, yaw: float, t: float, never: bool = False) -> dict:
    return {
        "landed": landed,
        "final_error_m": err,
        "yaw_error_deg": yaw,
        "duration_s": t,
        "marker_changes": 3,
        "wrong_model_poses": 0,
        "invalidated_frames": 1,
        "never_acquired": never,
        "first_aruco_pose_height_m": 1.5 if landed else None,
    }


def test_aggregate_counts_success_within_the_radius_and_averages_landed_runs():
    runs = [
        run_record(True, 0.02, 1.0, 12.0),
        run_record(True, 0.04, 3.0, 14.0),
        run_record(True, 0.30, 0.5, 13.0),  # landed, but off the screen: not a success
        run_record(False, 0.9, 40.0, 80.0, never=True),
    ]
    a = bench.aggregate(runs, success_radius_m=0.10)
    assert a["runs"] == 4
    assert a["success_rate"] == 0.5
    assert a["landed_rate"] == 0.75
    assert a["never_acquired_rate"] == 0.25
    assert a["final_error_m_mean"] == pytest.approx((0.02 + 0.04 + 0.30) / 3, abs=1e-4)
    assert a["yaw_error_deg_mean"] == pytest.approx(1.5, abs=1e-4)
    assert a["time_to_land_s_mean"] == pytest.approx(13.0, abs=1e-4)
    assert a["final_error_m_p95"] > 0.25


def test_bad_arguments_are_refused(capsys):
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    assert bench.run(p.parse_args(["--runs", "0"])) == 2
    assert bench.run(p.parse_args(["--strategies", "dynamic,magic"])) == 2
    assert "magic" in capsys.readouterr().err
