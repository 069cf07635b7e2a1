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


def test_telemetry_lost_mid_flight_falls_back_and_still_lands():
    opt = SimOptions(telemetry=replace(TelemetryParams(), stop_after_s=3.0), log_frames=False)
    s = run_fast(short(3), opt).summary
    # The ArUco board levels with its own normal from 3 s on: counted, and it lands.
    assert s["attitude_fallback_frames"] > 30
    assert s["landed"], s
    assert s["final_error_m"] < 0.06
