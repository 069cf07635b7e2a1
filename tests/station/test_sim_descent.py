"""Descent on intermittent fixes, closed loop in fast mode: bounded on a stale estimate.

The lens blinded for 1.5 s in the middle of the descent (frames arrive, showing
nothing): no fix comes, the predictor
carries the pose. The default schedule stops the descent once the newest fix is
older than its bound (0.35 s near the screen) and lands with no unsafe descent;
an over-aggressive schedule (descend on a fix up to 5 s old, whatever the fix
rate and the uncertainty) keeps coming down on the prediction and the scorer's
unsafe-descent counter fires.
"""

from __future__ import annotations

from dataclasses import replace

from dynmarker.control.descent import DescentSchedule
from dynmarker.sim.faults import Faults
from dynmarker.sim.scenarios import scenario
from dynmarker.station.pipeline import LandingOptions, PipelineConfig
from dynmarker.station.sim_fast import SimOptions, run_fast

RECKLESS = DescentSchedule(
    fix_age_min_s=5.0,
    min_fix_rate_hz=0.0,
    full_fix_rate_hz=0.01,
    sigma_full_frac=100.0,
    sigma_zero_frac=1000.0,
)


def blind_landing(schedule: DescentSchedule):
    sc = scenario("clean").sample(3)
    sc = replace(sc, max_time_s=40.0)
    landing = LandingOptions(schedule=schedule, lost_timeout_s=3.0)
    opt = SimOptions(
        pipeline=PipelineConfig(landing=landing),
        faults=Faults(camera_blind_at_s=9.0, camera_blind_for_s=1.5),
        log_frames=False,
    )
    return run_fast(sc, opt)


def test_an_over_aggressive_schedule_descends_on_a_stale_estimate_and_is_counted():
    res = blind_landing(RECKLESS)
    s = res.summary
    assert s["unsafe_descents"] > 0, s
    # the unsafe steps are descents while blind, on a fix older than the bound
    unsafe = [f for f in res.metrics.frames if f.unsafe_descent]
    assert all(f.descending for f in unsafe)
    assert all(9.0 <= f.t_capture_s <= 10.6 + 0.5 for f in unsafe)


def test_the_default_schedule_holds_while_blind_and_lands_safely():
    res = blind_landing(DescentSchedule())
    s = res.summary
    assert s["landed"] and s["final_error_m"] < 0.05, s
    assert s["unsafe_descents"] == 0 and s["wrong_model_poses"] == 0
    # it did descend between fixes elsewhere (the predictor is flown on), and held here
    held = [f for f in res.metrics.frames if 9.3 <= f.t_capture_s <= 10.4]
    assert held and not any(f.descending for f in held)
