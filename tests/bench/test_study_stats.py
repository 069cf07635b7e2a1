"""dynmarker-bench study's table: Wilson intervals against known values, per-condition counts."""

from __future__ import annotations

import csv
import io

import pytest
from scipy.stats import binomtest

from dynmarker.bench.study_stats import condition_table, table_csv, table_markdown, wilson_interval


@pytest.mark.parametrize(
    "k, n, lo, hi",
    [
        # Worked by hand from Wilson's formula (and the usual tables): 8/10, 0/10, 3/3, 1/2.
        (8, 10, 0.4901625, 0.9433178),
        (0, 10, 0.0, 0.2775328),
        (3, 3, 0.4385030, 1.0),
        (1, 2, 0.0945312, 0.9054688),
        (50, 100, 0.4038315, 0.5961685),
    ],
)
def test_wilson_interval_known_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got[0] == pytest.approx(lo, abs=1e-6)
    assert got[1] == pytest.approx(hi, abs=1e-6)


@pytest.mark.parametrize("k, n", [(0, 1), (1, 1), (7, 20), (199, 200), (13, 37)])
def test_wilson_interval_matches_scipy(k, n):
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    got = wilson_interval(k, n)
    assert got == pytest.approx((ref.low, ref.high), abs=1e-9)


def test_wilson_interval_refuses_impossible_counts():
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(4, 3)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def row(cond: dict, seed: int, landed: bool, err: float, **kw) -> dict:
    r = {
        "condition": cond,
        "seed": seed,
        "landed": landed,
        "final_error_m": err,
        "yaw_error_deg": 2.0,
        "duration_s": 12.0,
        "marker_changes": 2,
        "wrong_model_poses": 0,
        "invalidated_frames": 1,
        "frames_with_pose": 100,
        "never_acquired": False,
        "first_aruco_pose_height_m": 1.8,
        "max_tilt_deg": 5.0,
    }
    r.update(kw)
    return r


def test_condition_table_counts_successes_errors_and_intervals():
    a, b = {"start_height_m": 2.5}, {"start_height_m": 6.0}
    rows = [
        row(a, 0, True, 0.02),
        row(a, 1, True, 0.04, wrong_model_poses=2),
        row(a, 2, True, 0.30),  # landed off the screen: not a success
        row(a, 3, False, 1.2),
        {"condition": a, "seed": 4, "error": "ZeroDivisionError: float division by zero"},
        row(b, 0, True, 0.05),
    ]
    table = condition_table([a, b, {"start_height_m": 10.0}], rows, success_radius_m=0.10)
    ta, tb, tc = table
    assert ta["start_height_m"] == 2.5
    assert (ta["runs"], ta["successes"], ta["errors"]) == (4, 2, 1)
    assert ta["success_rate"] == 0.5
    assert ta["success_ci95"] == [round(x, 4) for x in wilson_interval(2, 4)]
    assert ta["final_error_m_mean"] == pytest.approx(0.12, abs=1e-4)  # the landed runs
    assert ta["wrong_model_poses"] == 2
    assert ta["landed_rate"] == 0.75
    assert (tb["runs"], tb["successes"], tb["success_rate"]) == (1, 1, 1.0)
    # A condition without rows yet: no runs, the whole interval.
    assert (tc["runs"], tc["success_rate"], tc["success_ci95"]) == (0, None, [0.0, 1.0])

    text = table_csv(table, ["start_height_m"])
    parsed = list(csv.DictReader(io.StringIO(text)))
    assert parsed[0]["start_height_m"] == "2.5" and parsed[0]["successes"] == "2"
    assert parsed[0]["success_ci95_lo"] == str(ta["success_ci95"][0])
    assert parsed[0]["success_ci95_hi"] == str(ta["success_ci95"][1])
    md = table_markdown(table, ["start_height_m"])
    assert md.splitlines()[0].startswith("| start_height_m | runs | success | 95 % CI")
    assert "| 2.5 | 4 | 50 % |" in md
