"""Fast-mode landings with a tilting vehicle: the station levels with the telemetry, and
falls back when the autopilot's stream dies mid-flight."""

from __future__ import annotations

from dataclasses import replace

from dynmarker.sim.scenarios import scenario
from dynmarker.sim.telemetry import TelemetryParams
from dynmarker.station.sim_fast import SimOptions, run_fast


def short(seed: int):
    sc = scenario("default").sample(seed)
    return sc.with_overrides(start_height_m=1.6, hover_height_m=1.5, max_time_s=30.0)


def test_landing_tilts_and_is_levelled_with_telemetry():
    s = run_fast(short(3), SimOptions(log_frames=False)).summary
    assert s["landed"], s
    assert s["attitude"] == "telemetry"
    assert s["max_tilt_deg"] >= 3.0
    assert s["attitude_fallback_frames"] == 0
    assert s["final_error_m"] < 0.04


def test_telemetry_lost_mid_flight_falls_back_and_holds_the_descent():
    sc = short(3).with_overrides(max_time_s=8.0)
    opt = SimOptions(telemetry=replace(TelemetryParams(), stop_after_s=3.0))
    res = run_fast(sc, opt)
    s = res.summary
    # From 3 s on every paired frame is levelled without telemetry: counted, and the
    # vehicle stops coming down (it does not land on a stale attitude).
    assert s["attitude_fallback_frames"] > 30
    assert not s["landed"]
    frames = [r for r in res.log.records if r.get("type") == "frame"]
    late = [r for r in frames if r["t_capture_s"] > 3.5 and r["paired"] is not None]
    assert late and all(r["attitude"] == "stale" for r in late)
    assert {r["levelled_by"] for r in late} == {"marker"}
    assert not any(r["descending"] for r in late)
    z_at_loss = min(r["p_world_m"][2] for r in frames if r["t_capture_s"] <= 3.2)
    assert frames[-1]["p_world_m"][2] > z_at_loss - 0.1
