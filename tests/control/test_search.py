"""The search: pattern geometry (footprint overlap, radius) and the policy state machine."""

from __future__ import annotations

import math

import pytest

from dynmarker.control.search import (
    SearchConfig,
    SearchController,
    SearchPhase,
    expanding_square_m,
    leg_spacing_m,
)


def test_leg_spacing_makes_footprints_overlap():
    half = math.radians(27.5)
    d = leg_spacing_m(5.0, half, 0.3)
    footprint = 2 * 5.0 * math.tan(half)
    assert d == pytest.approx(0.7 * footprint)
    # neighbouring legs share 30 % of a footprint
    assert footprint - d == pytest.approx(0.3 * footprint)
    with pytest.raises(ValueError, match="height_m"):
        leg_spacing_m(0.0, half, 0.3)


def test_expanding_square_legs_and_radius():
    w = expanding_square_m(1.0, 2.5)
    assert w == [(1, 0), (1, 1), (-1, 1), (-1, -1), (2, -1), (2, 2), (-2, 2), (-2, -2)]
    # legs grow 1, 1, 2, 2, 3, 3, 4, 4 spacings; the next (5 to x = 3) would leave
    legs = [math.dist(a, b) for a, b in zip([(0.0, 0.0)] + w[:-1], w, strict=True)]
    assert legs == [1, 1, 2, 2, 3, 3, 4, 4]
    # a radius below one spacing: the first leg only
    assert expanding_square_m(1.0, 0.5) == [(1.0, 0.0)]
    assert all(max(abs(x), abs(y)) <= 2.5 for x, y in w)
    # every point of the square is within half a spacing of some leg: parallel legs
    # are one spacing apart, so footprints wider than a spacing cover it
    pts = [(0.0, 0.0)] + w
    ys = sorted({a[1] for a, b in zip(pts, pts[1:], strict=False) if a[1] == b[1]})
    assert ys == [-1, 0, 1, 2]  # the x-legs: one spacing apart
    assert all(b - a == 1 for a, b in zip(ys, ys[1:], strict=False))
    with pytest.raises(ValueError, match="spacing_m"):
        expanding_square_m(0.0, 1.0)


def fly(ctrl, t0, t1, dt=0.05, fix_at=None):
    t = t0
    out = None
    while t <= t1:
        out = ctrl.step(t, fix=fix_at is not None and t >= fix_at)
        t += dt
    return out


def test_climbs_then_flies_the_pattern_by_dead_reckoning():
    # at the assumed 5 m and a 27 deg half view the legs are 3.57 m apart
    cfg = SearchConfig(climb_m=1.0, climb_speed_mps=0.5, radius_m=8.0, timeout_s=300.0)
    c = SearchController(cfg)
    c.start(0.0)
    out = fly(c, 0.0, 1.0)
    assert out.phase == SearchPhase.CLIMB and out.v_mps == (0.0, 0.0, 0.5)
    out = fly(c, 1.05, 2.5)
    assert c.p_m[2] == pytest.approx(1.0, abs=0.05)
    assert out.phase == SearchPhase.PATTERN and out.v_mps[2] == 0.0
    assert math.hypot(out.v_mps[0], out.v_mps[1]) == pytest.approx(0.6)
    # the whole pattern: back to the centre, never beyond the radius
    seen = []
    t = 2.55
    while c.n_patterns == 0 and t < 300:
        c.step(t, fix=False)
        seen.append(tuple(c.p_m[:2]))
        t += 0.05
    assert c.n_patterns == 1
    assert max(max(abs(x), abs(y)) for x, y in seen) <= 8.0 + 0.05
    assert max(max(abs(x), abs(y)) for x, y in seen) > 7.0  # it went out that far


def test_a_fix_ends_the_search():
    c = SearchController(SearchConfig(timeout_s=100.0))
    c.start(0.0)
    out = fly(c, 0.0, 10.0, fix_at=8.0)
    assert out.phase == SearchPhase.FOUND and not c.active and out.v_mps == (0.0, 0.0, 0.0)
    assert c.t_end_s == pytest.approx(8.0, abs=0.06)


@pytest.mark.parametrize(
    ("policy", "phase", "land"),
    [
        ("fallback", SearchPhase.FALLBACK_LAND, True),
        ("abort", SearchPhase.ABORTED, False),
        ("strict", SearchPhase.PATTERN, False),
    ],
)
def test_timeout_policies(policy, phase, land):
    c = SearchController(SearchConfig(policy=policy, timeout_s=20.0, climb_m=0.5))
    c.start(0.0)
    out = fly(c, 0.0, 19.9)
    assert out.phase == SearchPhase.PATTERN
    out = fly(c, 20.0, 25.0)
    assert out.phase == phase and out.land is land
    if policy == "strict":
        # searching on (moving), the next deadline later
        assert math.hypot(out.v_mps[0], out.v_mps[1]) > 0 and c.active


def test_bad_policy_and_step_before_start():
    with pytest.raises(ValueError, match="policy must be one of strict, fallback, abort"):
        SearchConfig(policy="maybe")
    with pytest.raises(ValueError, match="before start"):
        SearchController().step(0.0, fix=False)
