"""dynmarker-bench landing: the statistics it reports, and its argument checks."""

from __future__ import annotations

import argparse
import json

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
    assert a["beacon_used_rate"] == 0.0  # none of these flew on the beacon
    runs[0]["beacon_fixes_flown"] = 120
    assert bench.aggregate(runs, success_radius_m=0.10)["beacon_used_rate"] == 0.25


def test_bad_arguments_are_refused(capsys):
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    assert bench.run(p.parse_args(["--runs", "0"])) == 2
    assert bench.run(p.parse_args(["--strategies", "dynamic,magic"])) == 2
    assert "magic" in capsys.readouterr().err


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    return p.parse_args(list(argv))


def test_every_task_carries_the_camera_and_its_variant_settings():
    args = parse("--runs", "2", "--camera", "320x240", "--timing", "paper-safe")
    tasks = bench.make_tasks(
        args, ["dynamic", "static_aruco"], ["banks-off", "timing-none", "naive"]
    )
    assert len(tasks) == 2 * 2 + 3 * 2
    assert {t[5] for t in tasks} == {"320x240"}
    by_variant = {t[6]: (t[2], t[3], t[4]) for t in tasks}
    assert by_variant == {
        "main": ("static_aruco", "paper-safe", True),
        "banks-off": ("dynamic", "paper-safe", False),
        "timing-none": ("dynamic", "none", True),
        "naive": ("dynamic", "none", False),
    }


def test_no_attitude_reaches_every_task():
    assert {t[7] for t in bench.make_tasks(parse("--runs", "2"), ["dynamic"], [])} == {"telemetry"}
    tasks = bench.make_tasks(parse("--runs", "2", "--no-attitude"), ["dynamic"], ["naive"])
    assert len(tasks) == 4 and {t[7] for t in tasks} == {"none"}


def test_unknown_variant_is_refused(capsys):
    assert bench.run(parse("--variants", "banks-off,lucky")) == 2
    assert "lucky" in capsys.readouterr().err


def test_one_command_flies_the_camera_asked_for_and_the_naive_variant(capsys):
    # One real landing per row: the small camera must reach the runs (it used to be
    # reported but left out of the tasks), and the naive station's wrong poses counted.
    args = parse(
        "--runs", "1", "--strategies", "static_whycon", "--variants", "naive",
        "--camera", "320x240", "--no-range", "--jobs", "1", "--json", "--per-run",
    )  # fmt: skip
    assert bench.run(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["camera"] == "320x240"
    assert out["per_run"]["static_whycon"][0]["camera"] == "320x240"
    naive_run = out["per_run"]["dynamic/naive"][0]
    assert naive_run["camera"] == "320x240"
    assert (naive_run["timing"], naive_run["id_banks"]) == ("none", False)
    naive = out["variants"]["naive"]
    assert naive["wrong_model_poses"] > 0
    assert naive["wrong_model_per_1000_paired"] == pytest.approx(
        1000 * naive["wrong_model_poses"] / naive["poses_paired"], abs=1e-3
    )
    assert out["static_whycon"]["wrong_model_poses"] == 0
    assert out["speedup_per_process"] > 0
    assert out["speedup_total"] == out["speedup_vs_realtime"] > 0


def test_start_height_and_offset_are_jittered_per_seed_around_the_asked_values():
    from dynmarker.sim.scenarios import scenario

    base = bench.start_scenario(scenario("default"), 10.0, 2.0)
    assert base.start_height_m == 10.0 and base.hover_height_m == 10.0
    drawn = [base.sample(seed) for seed in range(20)]
    hs = [sc.start_height_m for sc in drawn]
    offs = [sc.start_offset_m for sc in drawn]
    assert all(9.9 <= h <= 10.2 for h in hs) and len(set(hs)) == 20
    assert all(0.8 <= o <= 4.0 for o in offs) and max(offs) > 2.5 and min(offs) < 1.5
    assert all(sc.hover_height_m == 10.0 for sc in drawn)
    # nothing asked: the scenario's own start
    assert bench.start_scenario(scenario("default"), None, None) == scenario("default")


def test_start_options_reach_every_task_and_bad_ones_are_refused(capsys):
    args = parse("--runs", "2", "--start-height-m", "10", "--search-policy", "strict")
    tasks = bench.make_tasks(args, ["dynamic", "static_aruco"], ["naive"])
    assert {t[8] for t in tasks} == {(10.0, None)}
    assert {t[9] for t in tasks} == {"strict"}
    assert bench.run(parse("--start-height-m", "-3")) == 2
    assert "--start-height-m must be in" in capsys.readouterr().err
    assert bench.run(parse("--start-offset-m", "nan")) == 2
    assert "--start-offset-m must be in" in capsys.readouterr().err


def test_every_task_binds_to_one_landing_by_position():
    # The pool calls one_landing(*task): a parameter added in the middle of its
    # signature once shifted the start into ``overrides`` (a merge of two branches).
    import inspect

    args = parse("--runs", "1", "--start-height-m", "10", "--start-offset-m", "1.5")
    sig = inspect.signature(bench.one_landing)
    for task in bench.make_tasks(args, ["dynamic"], ["naive"]):
        bound = sig.bind(*task)
        assert bound.arguments["start"] == (10.0, 1.5)
        assert bound.arguments["search_policy"] == "fallback"
        assert "overrides" not in bound.arguments
