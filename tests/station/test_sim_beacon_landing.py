"""Landing from where WhyCon cannot be resolved: the beacon's fixes (a bearing placed with
the autopilot's height report) bring the vehicle down until WhyCon, then the board, take
over; a height report that is missing, stale or wrong makes the station hold, never descend.

Fast-mode landings with the real renderer and detectors (``dynmarker.station.sim_fast``).
"""

from __future__ import annotations

import json

from dynmarker.sim.rangefinder import RangefinderParams
from dynmarker.sim.scenarios import scenario
from dynmarker.sim.telemetry import TelemetryParams
from dynmarker.station.pipeline import PipelineConfig
from dynmarker.station.search_options import landing_options
from dynmarker.station.sim_fast import FastSim, SimOptions


def _run(tmp_path, name: str, height_m: float, max_time_s: float, rangefinder=None):
    sc = scenario(name).with_overrides(
        start_height_m=height_m, hover_height_m=height_m, max_time_s=max_time_s
    )
    opts = SimOptions(
        pipeline=PipelineConfig(landing=landing_options("off")),
        run_dir=tmp_path,
        telemetry=TelemetryParams(rangefinder=rangefinder or RangefinderParams()),
    )
    sim = FastSim(sc, opts)
    result = sim.run()
    lines = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    frames = [x for x in lines if x["type"] == "frame"]
    shows = [x for x in lines if x["type"] == "show"]
    return sim, result.summary, frames, shows


def test_the_beacon_lands_the_paper_rig_from_6_m(tmp_path):
    # 320x240 camera, 15 cm marker: WhyCon spans about 6 px at 6 m (never acquired there).
    sim, s, frames, shows = _run(tmp_path, "paper", 6.0, 60.0)
    assert s["landed"] and s["final_error_cm"] < 5.0
    assert s["unsafe_descents"] == 0 and s["wrong_model_poses"] == 0
    b = s["beacon"]
    assert b["fixes_flown"] > 200 and b["height_inconsistent"] < 0.2 * b["fixes"]
    assert b["height_reports"] > 400
    kinds = [x["spec"]["kind"] for x in shows]
    assert kinds[:3] == ["whycon", "beacon", "whycon"] and "aruco_board" in kinds
    # The beacon alone brought it from 6 m to below 2 m: it descended on beacon fixes.
    on_beacon = [f for f in frames if f["beacon_flown"]]
    assert max(f["p_world_m"][2] for f in on_beacon) > 5.5
    assert min(f["p_world_m"][2] for f in on_beacon) < 2.0
    assert sum(f["descending"] for f in on_beacon) > 200
    # ... and WhyCon took over only low down, where it is resolved.
    first_paired = next(f for f in frames if f["paired"] is not None and f["t_capture_s"] > 3)
    assert first_paired["p_world_m"][2] < 2.0
    # The height it flew on is the report, close to the truth.
    errs = [abs(f["height_report_m"] - f["p_world_m"][2]) for f in on_beacon]
    assert max(errs) < 0.25


def test_a_height_report_too_high_holds_instead_of_descending(tmp_path):
    # The rangefinder reads twice the height: the beacon's apparent size disagrees.
    # From 8 m: above where the default rig's largest WhyCon spans 10 px (6.3 m).
    bad = RangefinderParams(scale=2.0)
    sim, s, frames, shows = _run(tmp_path, "default", 8.0, 12.0, bad)
    b = s["beacon"]
    t_beacon = next(x["t_s"] for x in shows if x["spec"]["kind"] == "beacon")
    # Nearly every fix refused (from 8 m a few pass the one-sided size check); none of
    # them may bring the vehicle down.
    assert b["height_inconsistent"] > 50 and b["fixes_flown"] < 0.05 * b["height_inconsistent"]
    after = [f for f in frames if f["t_capture_s"] > t_beacon + 0.5]
    assert len(after) > 100 and not any(f["descending"] for f in after)
    assert min(f["p_world_m"][2] for f in after) > 7.3 and not s["landed"]


def test_a_height_report_gone_stale_stops_the_beacon_descent(tmp_path):
    dead = RangefinderParams(stop_after_s=9.0)
    sim, s, frames, shows = _run(tmp_path, "paper", 6.0, 15.0, dead)
    b = s["beacon"]
    assert b["fixes_flown"] > 30 and b["fixes_unplaced"] > 50
    before = [f for f in frames if 3.0 < f["t_capture_s"] < 9.0]
    assert sum(f["descending"] and f["beacon_flown"] for f in before) > 20
    # Once the report is stale no beacon fix is flown and nothing descends on it.
    late = [f for f in frames if f["t_capture_s"] > 9.6]
    assert len(late) > 100
    assert not any(f["beacon_flown"] or f["descending"] for f in late)
    assert {f["height_status"] for f in late} == {"stale"}
    z = [f["p_world_m"][2] for f in late]
    assert max(z) - min(z) < 0.15 and not s["landed"]
