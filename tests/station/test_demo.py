"""The demo: comparison lines from run records, the three-track figure, the demo's start."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import pytest

from dynmarker.station import demo
from dynmarker.station.demo import (
    DEMO_START,
    DemoStart,
    Outcome,
    format_outcome,
    outcome_from_records,
    track_from_records,
    verdict,
)
from dynmarker.station.plot import HeightTrack, comparison_figure, write_comparison_figure
from dynmarker.station.runlog import read_log


def _frame(t_s, z_m, *, paired=None, family=None, on_screen="whycon", est_yaw=None, yaw=-30.0):
    return {
        "type": "frame",
        "t_s": t_s + 0.05,
        "t_capture_s": t_s,
        "paired": paired,
        "detected_family": family,
        "family_on_screen": on_screen,
        "p_world_m": [0.1, 0.0, z_m],
        "est_yaw_deg": est_yaw,
        "yaw_deg": yaw,
    }


def _summary(landed, err_cm, yaw_deg, duration_s, **extra):
    return {
        "type": "summary",
        "t_s": duration_s,
        "landed": landed,
        "final_error_cm": err_cm,
        "yaw_error_deg": yaw_deg,
        "duration_s": duration_s,
        **extra,
    }


def test_never_acquired_when_no_frame_was_paired():
    recs = [_frame(0.1 * i, 2.5, family="aruco_board") for i in range(150)]
    # Detected-but-unpaired frames are not an acquisition either.
    recs.append(_summary(False, 40.4, 30.0, 15.0, never_acquired=True))
    o = outcome_from_records("static_aruco", recs)
    assert (o.landed, o.final_error_cm, o.yaw_error_deg) == (False, 40.4, 30.0)
    assert o.why == "never acquired (no pose in 150 frames; gave up after 15 s)"
    assert not o.on_target


def test_never_acquired_until_the_time_ran_out():
    recs = [_frame(0.5 * i, 2.5) for i in range(4)] + [_summary(False, 40.0, 30.0, 80.0)]
    assert outcome_from_records("static_aruco", recs).why == (
        "never acquired (no pose in 4 frames, 80 s)"
    )


def test_yaw_left_when_landed_without_a_yaw_measurement():
    recs = [_frame(0.1 * i, 2.5 - 0.02 * i, paired=1, family="whycon") for i in range(100)]
    recs.append(_summary(True, 1.9, 29.6, 12.9))
    o = outcome_from_records("static_whycon", recs)
    assert o.landed and o.why == "yaw left at 30 deg (no pose showed the yaw)"
    assert not o.on_target  # on target, but the yaw is not aligned


def test_yaw_left_even_though_some_pose_measured_the_yaw():
    recs = [_frame(0.1, 2.0, paired=1, family="aruco_board", est_yaw=12.0)]
    recs.append(_summary(True, 2.0, 12.0, 10.0))
    assert outcome_from_records("dynamic", recs).why == "yaw left at 12 deg"


def test_touched_down_off_target():
    recs = [_frame(0.1, 2.0, paired=1, family="whycon"), _summary(True, 23.4, 1.0, 10.0)]
    o = outcome_from_records("dynamic", recs)
    assert o.why == "touched down 23 cm off" and not o.on_target


def test_lost_track_when_the_poses_stopped_before_the_end():
    recs = [_frame(0.1 * i, 2.5, paired=1, family="whycon") for i in range(50)]  # to 4.9 s
    recs += [_frame(5.0 + 0.1 * i, 2.6) for i in range(150)]  # 15 s without a pose
    recs.append(_summary(False, 60.0, 30.0, 20.0))
    o = outcome_from_records("static_whycon", recs)
    assert o.why == "lost track at 4.9 s, 2.5 m up (no pose for the last 15 s)"


def test_timeout_when_still_tracking_at_the_end():
    recs = [_frame(0.1 * i, 1.2, paired=1, family="whycon") for i in range(800)]
    recs.append(_summary(False, 3.0, 30.0, 80.0))
    assert outcome_from_records("static_whycon", recs).why == (
        "timeout after 80 s, still tracking 1.2 m up"
    )


def test_good_landing_says_which_family_was_acquired_where():
    recs = [_frame(0.1, 2.5)]  # not yet paired
    recs += [_frame(0.2 + 0.1 * i, 2.5 - 0.1 * i, paired=1, family="whycon") for i in range(16)]
    recs += [_frame(2.0, 0.9, paired=2, family="aruco_board", on_screen="aruco_board", est_yaw=1)]
    recs.append(_summary(True, 1.7, 0.4, 12.9))
    o = outcome_from_records("dynamic", recs)
    assert o.why == "WhyCon from 2.5 m, ArUco board from 0.9 m"
    assert o.on_target
    line = format_outcome(o)
    assert "dynamic marker" in line and "LANDED" in line and "1.7 cm" in line
    assert "0.4 deg" in line


def test_verdict_comes_from_the_outcomes():
    dyn = Outcome("dynamic", True, 1.7, 0.4, "")
    aruco = Outcome("static_aruco", False, 40.0, 30.0, "never acquired")
    whycon = Outcome("static_whycon", True, 1.9, 30.0, "yaw left at 30 deg")
    assert verdict([dyn, aruco, whycon]).startswith("Only the dynamic marker")
    good_aruco = replace(aruco, landed=True, final_error_cm=1.0, yaw_error_deg=0.5)
    assert verdict([dyn, good_aruco, whycon]) == (
        "Landed on target with the yaw aligned: dynamic marker and static ArUco board."
    )
    assert verdict([replace(dyn, landed=False), aruco, whycon]).startswith("No strategy")


def test_records_without_a_summary_are_a_clear_error():
    with pytest.raises(ValueError, match="no summary"):
        outcome_from_records("dynamic", [_frame(0.0, 2.5)])


def _three_tracks():
    dyn = [_frame(0.1 * i, 2.5 - 0.2 * i, on_screen="whycon") for i in range(8)]
    dyn += [_frame(0.8 + 0.1 * i, 0.9 - 0.1 * i, on_screen="aruco_board") for i in range(9)]
    aruco = [_frame(0.1 * i, 2.5, on_screen="aruco_board") for i in range(20)]
    whycon = [_frame(0.1 * i, 2.5 - 0.15 * i, on_screen="whycon") for i in range(17)]
    return [
        track_from_records("dynamic", dyn, "landed"),
        track_from_records("static_aruco", aruco, "never acquired"),
        track_from_records("static_whycon", whycon, "yaw left at 30 deg"),
    ]


def test_comparison_figure_has_one_line_per_strategy_and_shades_the_dynamic_one(tmp_path):
    import matplotlib.pyplot as plt

    tracks = _three_tracks()
    fig = comparison_figure(tracks)
    ax, ax_yaw = fig.axes
    assert len(ax.lines) == 3
    assert [ln.get_label() for ln in ax.lines] == [
        "dynamic marker: landed",
        "static ArUco board: never acquired",
        "static WhyCon: yaw left at 30 deg",
    ]
    assert list(ax.lines[1].get_ydata()) == [2.5] * 20
    assert ax.lines[0].get_xdata()[-1] == pytest.approx(1.6)
    assert ax.lines[0].get_ydata()[-1] == pytest.approx(0.1)
    assert ax.lines[2].get_linestyle() == "--"  # WhyCon's descent would hide the dynamic one
    # The yaw panel: the same three tracks, as the error's magnitude.
    assert len(ax_yaw.lines) == 3 and list(ax_yaw.lines[1].get_ydata()) == [30.0] * 20
    # Two spans of the dynamic track (WhyCon, then the board) per panel; no static shaded.
    assert len(ax.patches) == 2 and len(ax_yaw.patches) == 2
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[3:] == [
        "WhyCon on screen (dynamic marker)",
        "ArUco board on screen (dynamic marker)",
    ]
    plt.close(fig)
    out = write_comparison_figure(tmp_path / "comparison.png", tracks)
    assert out.exists() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_comparison_figure_rejects_bad_tracks():
    with pytest.raises(ValueError, match="at least one"):
        comparison_figure([])
    with pytest.raises(ValueError, match="must match"):
        comparison_figure([HeightTrack("x", [0.0, 1.0], [2.0])])
    with pytest.raises(ValueError, match="family_on_screen"):
        comparison_figure([HeightTrack("x", [0.0, 1.0], [2.0, 1.0], family_on_screen=["whycon"])])
    with pytest.raises(ValueError, match="yaw_error_deg"):
        comparison_figure([HeightTrack("x", [0.0, 1.0], [2.0, 1.0], yaw_error_deg=[3.0])])


def test_demo_start_bad_values_are_clear_errors(capsys):
    with pytest.raises(ValueError, match="start-height-m"):
        DemoStart("paper", -1.0, 0.4, 30.0).build()
    with pytest.raises(ValueError, match="unknown scenario"):
        DemoStart("moon", 2.5, 0.4, 30.0).build()
    args = argparse.Namespace(
        mode="fast",
        scenario="paper",
        start_height_m=2.5,
        start_offset_m=-3.0,
        start_yaw_deg=30.0,
        seed=None,
        out=None,
        quiet=True,
    )
    assert demo.run(args) == 2
    assert "start-offset-m" in capsys.readouterr().err


def test_demo_start_is_the_start_the_sim_command_gives():
    sc = DEMO_START.build()
    assert sc.name == DEMO_START.scenario
    assert (sc.start_height_m, sc.start_offset_m, sc.start_yaw_deg) == (
        DEMO_START.start_height_m,
        DEMO_START.start_offset_m,
        DEMO_START.start_yaw_deg,
    )
    assert sc.hover_height_m == DEMO_START.start_height_m
    cmd = DEMO_START.sim_command("static_aruco")
    assert f"--scenario {DEMO_START.scenario}" in cmd and "--strategy static_aruco" in cmd


def test_static_aruco_never_acquires_from_the_demo_start(tmp_path):
    """Fast mode, real rendering and detection: the board is too small to read from there."""
    run_dir = demo.run_static(DEMO_START.build(), "static_aruco", str(tmp_path / "aruco"))
    records = read_log(run_dir)
    s = json.loads((tmp_path / "aruco" / "summary.json").read_text())
    assert s["frames_with_pose"] == 0 and s["never_acquired"] is True and not s["landed"]
    # The board was on screen (from the first config's presentation on) in rendered
    # frames, and the detector read nothing in any of them.
    frames = [r for r in records if r["type"] == "frame"]
    on_screen = [f["family_on_screen"] for f in frames if f["family_on_screen"] is not None]
    assert len(frames) > 100 and len(on_screen) >= len(frames) - 3
    assert set(on_screen) == {"aruco_board"}
    assert not any(f["detected"] for f in frames)
    o = outcome_from_records("static_aruco", records)
    assert o.why.startswith("never acquired") and not o.landed


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--start-height-m", "inf"], "--start-height-m must be a finite number"),
        (["--start-height-m", "0"], "--start-height-m must be > 0"),
        (["--start-yaw-deg", "nan"], "--start-yaw-deg must be a finite number"),
        (["--start-offset-m", "50"], "--start-offset-m must be in"),
        (["--scenario", "moon"], "--scenario"),
        (["--mode", "slow"], "--mode"),
    ],
)
def test_demo_cli_bad_options_are_one_line_errors(argv, message, capsys, tmp_path):
    from dynmarker.station.cli import station_main

    try:
        code = station_main(["demo", "--out", str(tmp_path / "run"), *argv])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()  # nothing ran


def test_demo_in_fast_mode_prints_the_lines_its_runs_recorded(tmp_path, capsys):
    """The whole demo, all three landings in fast mode: what it prints is what the logs say."""
    args = argparse.Namespace(
        mode="fast",
        scenario=DEMO_START.scenario,
        start_height_m=DEMO_START.start_height_m,
        start_offset_m=DEMO_START.start_offset_m,
        start_yaw_deg=DEMO_START.start_yaw_deg,
        seed=DEMO_START.seed,
        out=tmp_path,
        quiet=True,
    )
    code = demo.run(args)
    out = capsys.readouterr().out
    outcomes = {s: outcome_from_records(s, read_log(tmp_path / s)) for s in demo.STRATEGIES}
    for o in outcomes.values():
        assert format_outcome(o) in out.splitlines()
    assert outcomes["dynamic"].on_target and code == 0
    assert outcomes["static_aruco"].why.startswith("never acquired")
    assert outcomes["static_whycon"].why.startswith("yaw left at")
    assert "Only the dynamic marker landed on target" in out
    assert (tmp_path / "comparison.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "comparison.json").read_text())
    assert [o["strategy"] for o in saved["outcomes"]] == list(demo.STRATEGIES)
    assert saved["start"]["start_height_m"] == DEMO_START.start_height_m
