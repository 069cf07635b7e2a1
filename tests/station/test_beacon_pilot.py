"""The landing pilot on beacon fixes alone: fused with their own noise, gated against
the prediction, a slewed horizontal command, and a floor it never descends below."""

from __future__ import annotations

import numpy as np
import pytest

from dynmarker.sim.vehicle import VehicleParams
from dynmarker.station.beacon_observer import BeaconObservation
from dynmarker.station.pipeline import LandingOptions, LandingPilot, PipelineConfig, StepResult
from dynmarker.vision.beacon import BeaconFix

T_BODY_CAM = VehicleParams().T_body_cam


def _obs(p_lcam_m, t_s: float) -> BeaconObservation:
    p = np.asarray(p_lcam_m, dtype=np.float64)
    ray = p / np.linalg.norm(p)
    fix = BeaconFix(t_s, 320.0, 240.0, 0.0, 0.0, ray, 100, 0.5, 9.0, 8)
    return BeaconObservation(3, fix, p, float(np.linalg.norm(p)))


def _pilot(**landing) -> LandingPilot:
    lo = LandingOptions(hover_height_m=10.0, **landing)
    cfg = PipelineConfig(landing=lo, attitude="none")
    pilot = LandingPilot(T_BODY_CAM, cfg, fx_px=457.0)
    pilot.beacon_floor_m = 1.6
    return pilot


def _step(pilot, p_lcam_m, t_s: float) -> StepResult:
    res = StepResult(t_capture_s=t_s - 0.1, t_s=t_s)
    res.beacon = None if p_lcam_m is None else _obs(p_lcam_m, t_s - 0.1)
    pilot.control(res, None, t_s, descent_allowed=True)
    return res


def test_beacon_fixes_are_flown_and_the_command_is_slewed():
    pilot = _pilot()
    t = 1.0
    res = _step(pilot, [1.5, 0.0, 10.0], t)
    assert res.beacon_flown and res.phase == "track"
    # The landing logic wants the full speed towards the screen; the slew gives
    # 0.6 m/s^2 x one frame (1/30 s) from rest.
    assert np.hypot(*res.v_body_mps[:2]) == pytest.approx(0.6 / 30.0, rel=1e-6)
    for _ in range(30):
        t += 1.0 / 30.0
        res = _step(pilot, [1.5, 0.0, 10.0], t)
    assert np.hypot(*res.v_body_mps[:2]) == pytest.approx(0.6 * (1.0 + 1.0 / 30.0), rel=0.02)
    assert pilot.n_beacon_fixes_flown == 31 and pilot.n_beacon_fixes_gated == 0


def test_a_fix_far_from_the_prediction_is_gated_unless_they_keep_coming():
    pilot = _pilot(beacon_accel_mps2=100.0)
    t = 1.0
    for _ in range(20):
        _step(pilot, [0.2, 0.1, 10.0], t)
        t += 1.0 / 30.0
    res = _step(pilot, [4.0, 0.1, 10.0], t)  # 3.8 m off in one frame: refused
    assert not res.beacon_flown and pilot.n_beacon_fixes_gated == 1
    assert res.phase == "track"  # it flies on the prediction meanwhile
    flown = []
    for _ in range(12):
        t += 1.0 / 30.0
        flown.append(_step(pilot, [4.0, 0.1, 10.0], t).beacon_flown)
    # At most beacon_gate_max (8) refused in a row: then the estimate starts again there.
    assert pilot.n_beacon_fixes_gated == 8 and flown == [False] * 7 + [True] * 5
    x_cam_in_marker = pilot.predictor.predict(t).p_marker_cam_m[0]
    # The camera sits at -(4 m - the lens offset) in the marker frame (x), as the fixes say.
    assert x_cam_in_marker == pytest.approx(-(4.0 - pilot._d_cam_vcam[0]), abs=0.3)


def test_beacon_alone_never_descends_below_its_floor():
    pilot = _pilot(beacon_accel_mps2=100.0)
    pilot.landing.request_landing()
    t = 1.0
    res = None
    for _ in range(10):
        res = _step(pilot, [0.0, 0.0, 1.2], t)  # centred, below the 1.6 m floor
        t += 1.0 / 30.0
    assert res.beacon_flown and pilot.n_beacon_floor_holds == 10
    assert res.v_body_mps[2] >= 0.0 and not res.descending
    assert res.control_reason in (
        "descent held: beacon floor, waiting for WhyCon",
        "tracking at hover height",
    )
    # Above the floor the same fixes bring it down.
    down = _pilot(beacon_accel_mps2=100.0)
    down.landing.request_landing()
    for _ in range(40):
        res = _step(down, [0.0, 0.0, 3.0], t)
        t += 1.0 / 30.0
    assert res.descending and res.v_body_mps[2] < -0.2 and down.n_beacon_floor_holds == 0
