"""The descent schedule on intermittent fixes: speeds from height, fix rate, uncertainty, age."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.control.descent import DescentSchedule, FixRate
from dynmarker.control.landing import LandingConfig, LandingController, LandingState, PoseInput
from dynmarker.geometry.transforms import make_T

S = DescentSchedule()


def speed(**kw):
    args = dict(
        height_m=10.0, fix_rate_hz=30.0, sigma_xy_m=0.01, accept_radius_m=0.54, fix_age_s=0.1
    )
    args.update(kw)
    return S.speed(**args)


def test_constant_time_to_contact_clamped():
    assert S.nominal_speed_mps(10.0) == pytest.approx(1.0)
    assert S.nominal_speed_mps(5.0) == pytest.approx(0.5)
    # near the screen the old constant 0.25 m/s
    assert S.nominal_speed_mps(2.5) == pytest.approx(0.25)
    assert S.nominal_speed_mps(0.3) == pytest.approx(0.25)
    assert S.nominal_speed_mps(40.0) == pytest.approx(1.0)


def test_fix_rate_scales_the_speed_linearly_between_the_bounds():
    assert speed(fix_rate_hz=0.4).speed_mps == 0.0
    assert speed(fix_rate_hz=0.4).reason == "too few fixes"
    # halfway between 0.5 and 6 Hz: half the nominal 1 m/s at 10 m
    assert speed(fix_rate_hz=3.25).speed_mps == pytest.approx(0.5)
    assert speed(fix_rate_hz=6.0).speed_mps == pytest.approx(1.0)
    assert speed(fix_rate_hz=30.0).speed_mps == pytest.approx(1.0)


def test_uncertainty_against_the_acceptance_radius():
    r = 0.54
    # 2 sigma at half the radius: still full speed; at the radius: none
    assert speed(sigma_xy_m=0.25 * r).speed_mps == pytest.approx(1.0)
    assert speed(sigma_xy_m=0.375 * r).speed_mps == pytest.approx(0.5)
    v = speed(sigma_xy_m=0.5 * r)
    assert v.speed_mps == 0.0 and v.reason == "estimate too uncertain"
    assert speed(accept_radius_m=0.0).speed_mps == 0.0


def test_no_descent_on_an_old_fix_and_the_bound_grows_with_height():
    assert S.max_fix_age_s(2.5) == pytest.approx(0.35)
    assert S.max_fix_age_s(10.0) == pytest.approx(0.8)
    assert speed(height_m=10.0, fix_age_s=0.79).speed_mps > 0
    v = speed(height_m=10.0, fix_age_s=0.81)
    assert v.speed_mps == 0.0 and v.reason == "newest fix too old"
    assert speed(height_m=2.5, fix_age_s=0.4, accept_radius_m=0.165).speed_mps == 0.0


def test_bad_settings_and_inputs_are_refused():
    with pytest.raises(ValueError, match="min_speed_mps"):
        DescentSchedule(min_speed_mps=2.0, max_speed_mps=1.0)
    with pytest.raises(ValueError, match="full_fix_rate_hz"):
        DescentSchedule(min_fix_rate_hz=6.0, full_fix_rate_hz=6.0)
    with pytest.raises(ValueError, match="sigma_xy_m"):
        speed(sigma_xy_m=math.nan)


def test_fix_rate_window():
    r = FixRate(1.0)
    for i in range(10):
        r.on_fix(i * 0.1)
    assert r.rate_hz(0.95) == pytest.approx(10.0)
    assert r.rate_hz(1.45) == pytest.approx(5.0)  # fixes at 0.5 .. 0.9 remain
    assert r.rate_hz(5.0) == 0.0


def _pose(h, t_fix, rate, sigma):
    # camera straight above the marker at h (camera z down onto the screen)
    return PoseInput(make_T(np.eye(3), np.array([0.0, 0.0, h])), t_fix, True, False, rate, sigma)


def _controller(schedule=S):
    c = LandingController(
        LandingConfig(hover_height_m=10.0, auto_land=True, schedule=schedule, lost_timeout_s=1.5)
    )
    return c


def _vz_down(out):
    # descent is along the optical axis (camera z): positive = towards the screen
    return float(out.twist.v_cam_mps[2])


def test_the_landing_logic_descends_on_predicted_poses_at_the_scheduled_speed():
    c = _controller()
    out = c.step(0.1, _pose(10.0, 0.0, 30.0, 0.01))
    assert out.state == LandingState.DESCEND and out.reason == "descending"
    assert _vz_down(out) == pytest.approx(1.0, abs=0.05)
    # 3.25 fixes/s: half speed
    out = c.step(0.2, _pose(10.0, 0.1, 3.25, 0.01))
    assert _vz_down(out) == pytest.approx(0.5, abs=0.05)
    # a prediction 0.9 s after its fix: centred on, not descended on
    out = c.step(1.0, _pose(10.0, 0.1, 3.25, 0.01))
    assert out.state == LandingState.DESCEND
    assert out.reason == "holding height: newest fix too old" and abs(_vz_down(out)) < 1e-9
    # no fix for the lost timeout: lost, holding (above the climb ceiling: no climb)
    c.step(1.7, None)
    out = c.step(5.0, None)
    assert out.state == LandingState.LOST and abs(_vz_down(out)) < 1e-9
    assert "no climb" in out.reason


def test_without_a_schedule_a_prediction_is_not_flown_on_once_stale():
    c = LandingController(LandingConfig(hover_height_m=2.0, auto_land=True))
    out = c.step(0.1, PoseInput(make_T(np.eye(3), np.array([0.0, 0.0, 2.0])), 0.0))
    assert out.reason == "descending" and _vz_down(out) == pytest.approx(0.25)
    out = c.step(0.9, PoseInput(make_T(np.eye(3), np.array([0.0, 0.0, 2.0])), 0.0))
    assert out.reason.startswith("holding") and abs(_vz_down(out)) < 1e-9


def test_lost_before_any_descent_holds_instead_of_climbing():
    # tracking at 2 m, the landing not requested: the marker goes; climbing from the
    # hover height would only make it smaller, so the vehicle holds
    c = LandingController(LandingConfig(hover_height_m=2.0, lost_timeout_s=1.0, hold_s=0.5))
    c.step(0.0, PoseInput(make_T(np.eye(3), np.array([0.0, 0.0, 2.0])), 0.0))
    for k in range(1, 100):
        out = c.step(0.05 * k, None)
    assert out.state == LandingState.LOST
    assert out.reason == "lost: no climb from here (ceiling), holding"
    assert np.allclose(out.twist.v_cam_mps, 0)


def test_final_approach_goes_on_down_where_the_uncertainty_factor_would_hold():
    # At 0.25 m the acceptance radius is ~6 cm: 2 sigma of 4 cm zeroes the factor.
    c = _controller()
    c.step(0.1, _pose(10.0, 0.0, 30.0, 0.01))  # into DESCEND
    out = c.step(0.2, _pose(0.25, 0.15, 13.0, 0.04))
    assert out.reason == "descending: final approach"
    assert _vz_down(out) == pytest.approx(S.min_speed_mps, abs=0.02)
    # higher up the same uncertainty still holds the vehicle
    c = _controller()
    c.step(0.1, _pose(10.0, 0.0, 30.0, 0.01))
    out = c.step(0.2, _pose(0.6, 0.15, 13.0, 0.05))
    assert out.reason == "holding height: estimate too uncertain"
    assert abs(_vz_down(out)) < 1e-9
