"""Closed-loop landings in fast mode (virtual clock, real protocol sessions over a virtual net)."""

from __future__ import annotations

import pytest

from dynmarker.sim.scenarios import scenario
from dynmarker.station.pipeline import PipelineConfig
from dynmarker.station.runlog import read_log
from dynmarker.station.sim_fast import SimOptions, run_fast


def short(seed: int, **over):
    """A Monte Carlo instance of the default rig, started lower so the test stays short."""
    sc = scenario("default").sample(seed)
    base = {"start_height_m": 1.6, "hover_height_m": 1.5, "max_time_s": 30.0}
    base.update(over)
    return sc.with_overrides(**base)


@pytest.mark.parametrize("seed", [3, 17])
def test_dynamic_marker_lands_switches_and_aligns_yaw(seed, tmp_path):
    res = run_fast(short(seed), SimOptions(run_dir=tmp_path))
    s = res.summary
    assert s["landed"], s
    assert s["final_error_m"] < 0.06
    assert s["yaw_error_deg"] < 3.0
    assert s["wrong_model_poses"] == 0
    # The station estimated its latency (issue 12): a belief, close to but not the truth.
    assert 0 < s["latency_est_error_ms_p95"] < 40
    assert s["capture_time_error_ms_p95"] > 0
    assert s["calibration_error"] == "careful"
    # WhyCon first, then the ArUco board (and its rescaling) as it came down.
    assert s["marker_changes"] >= 2
    fams = [f.family_paired for f in res.metrics.frames if f.family_paired]
    assert fams[0] == "whycon" and fams[-1] == "aruco_board"
    # The run folder holds every frame and every change.
    log = read_log(tmp_path)
    frames = [r for r in log if r["type"] == "frame"]
    changes = [r for r in log if r["type"] == "change"]
    assert len(frames) == s["frames"]
    assert len(changes) == s["marker_changes"]
    assert log[-1]["type"] == "summary"


def test_whycon_only_baseline_lands_with_yaw_uncorrected():
    sc = short(5, start_yaw_deg=25.0)
    s = run_fast(sc, SimOptions(pipeline=PipelineConfig(strategy="static_whycon"))).summary
    assert s["landed"]
    assert s["final_error_m"] < 0.08
    # WhyCon has no yaw: the 25° start offset is still there at touchdown.
    assert s["yaw_error_deg"] == pytest.approx(25.0, abs=1.0)
    assert s["marker_changes"] == 1


def test_same_seed_same_landing():
    # The small camera keeps this quick; the code path is the same.
    a = run_fast(short(11, camera="320x240")).summary
    b = run_fast(short(11, camera="320x240")).summary
    c = run_fast(short(12, camera="320x240")).summary
    for s in (a, b, c):
        for k in ("wall_s", "speedup_vs_realtime"):
            s.pop(k)
    assert a == b
    assert a != c
