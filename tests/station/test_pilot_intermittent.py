"""The LandingPilot on intermittent fixes (predictor between fixes) and its search hand-over."""

from __future__ import annotations

import numpy as np

from dynmarker.control.search import SearchConfig
from dynmarker.geometry.transforms import make_T
from dynmarker.sim.vehicle import VehicleParams
from dynmarker.station.pipeline import LandingOptions, LandingPilot, PipelineConfig, StepResult
from dynmarker.vision.results import Detection

T_BODY_CAM = VehicleParams().T_body_cam


def whycon_at(h_m: float, t_s: float) -> Detection:
    # the marker straight below the camera, h_m away along the optical axis
    return Detection(t_s, "whycon", make_T(np.eye(3), np.array([0.0, 0.0, h_m])), 0, False)


def pilot(**landing) -> LandingPilot:
    opts = LandingOptions(hover_height_m=8.0, land_after_centred_s=0.0, **landing)
    return LandingPilot(T_BODY_CAM, PipelineConfig(attitude="none", landing=opts))


def run(p: LandingPilot, every: int, n: int = 90, h_m: float = 8.0):
    """30 fps frames, a fix in every ``every``-th one; returns the step results."""
    out = []
    for i in range(n):
        t = i / 30
        now = t + 0.12
        res = StepResult(t_capture_s=t, t_s=now)
        det = whycon_at(h_m, t) if i % every == 0 else None
        p.control(res, det, now, descent_allowed=True)
        out.append(res)
    return out


def test_descends_between_fixes_at_a_fraction_of_the_frame_rate():
    res = run(pilot(), every=5)  # 6 fixes per second
    late = res[45:]
    assert all(r.phase == "descend" for r in late)
    between = [r for i, r in enumerate(late, 45) if i % 5 != 0]
    # frames without a fix descend too, on the prediction
    assert between and sum(r.descending for r in between) > 0.8 * len(between)
    assert all(r.fix_rate_hz is not None and 5.0 <= r.fix_rate_hz <= 7.0 for r in late)


def test_too_few_fixes_hold_the_height():
    res = run(pilot(), every=90, n=90)  # one fix, then nothing
    assert not any(r.descending for r in res)


def test_without_a_schedule_only_fresh_measured_poses_are_descended_on():
    res = run(pilot(schedule=None), every=5)
    late = res[45:]
    assert not any(r.descending for i, r in enumerate(late, 45) if i % 5 != 0)


def test_nothing_seen_starts_the_search_a_fix_ends_it():
    p = pilot(search=SearchConfig(climb_m=1.0), search_after_s=3.0)
    res = []
    for i in range(200):
        t = i / 30
        r = StepResult(t_capture_s=t, t_s=t + 0.12)
        det = whycon_at(4.0, t) if i >= 150 else None
        p.control(r, det, t + 0.12, descent_allowed=True)
        res.append(r)
    assert res[60].phase == "acquire"
    assert res[100].phase == "search_climb" and res[100].v_body_mps[2] > 0  # up (FLU)
    assert res[160].phase in ("track", "descend")
    assert p.search_summary()["outcome"] == "search_found"


def test_high_up_a_short_reading_depth_still_gets_the_landing_signal():
    # hover at 8 m (above the climb ceiling: tracking never climbs); the far WhyCon's
    # depth reads 6.5 m: the vehicle cannot climb to "reach" 8 m, so it must not wait
    p = pilot()
    res = run(p, every=2, n=90, h_m=6.5)
    assert p.landing.land_requested
    assert any(r.phase == "descend" for r in res)
