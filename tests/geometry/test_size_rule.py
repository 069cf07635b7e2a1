import math

import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.size_rule import (
    apparent_side_px,
    distance_for_side_px,
    freedom_angle_rad,
    largest_square_marker_mm,
    marker_size_m,
    switch_distance_m,
)


def test_size_rule_matches_hand_computed_values():
    # 2 * 2 m * tan(0.5 * 30 deg) = 4 * 0.267949 = 1.071797
    assert marker_size_m(2.0, math.radians(30), 0.5) == pytest.approx(1.071797, abs=1e-6)
    # s = 1 fills the half view: 2 * 2 * tan(30 deg) = 2.309401
    assert marker_size_m(2.0, math.radians(30), 1.0) == pytest.approx(2.309401, abs=1e-6)
    # 2 * 1.2 * tan(0.25 * 25 deg) = 2.4 * 0.109518 = 0.262843
    assert marker_size_m(1.2, math.radians(25), 0.25) == pytest.approx(0.262843, abs=1e-6)


def test_freedom_angle_is_the_unused_part_of_the_half_view():
    phi = math.radians(28)
    for s in (0.2, 0.5, 0.9, 1.0):
        m = marker_size_m(1.5, phi, s)
        assert freedom_angle_rad(1.5, phi, m) == pytest.approx((1 - s) * phi, abs=1e-12)


def test_pixels_and_distance_are_inverse():
    assert apparent_side_px(0.15, 1.5, 256.0) == pytest.approx(25.6)
    assert distance_for_side_px(0.15, 25.6, 256.0) == pytest.approx(1.5)


def test_largest_marker_keeps_one_cell_of_quiet_zone():
    # 4x4 marker: 6 cells; 148 mm / (1 + 2/6) = 111 mm
    assert largest_square_marker_mm(197.0, 148.0, 6) == pytest.approx(111.0)


def test_switch_distance_reproduces_the_paper_and_our_default():
    cam = preset("320x240")  # the paper's camera class, fx ~ 256 px
    # The paper: 15 cm marker detected to 1.5 m, i.e. min side = fx*0.15/1.5 px;
    # its switch at 1.2 m is a margin of 1.5/1.2 = 1.25 on that.
    min_side = cam.fx * 0.15 / 1.5
    assert switch_distance_m(cam.fx, 0.15, min_side, 1.25) == pytest.approx(1.2)
    # Ours: 14 px minimum side, margin 2 -> fx * 0.15 / 28
    assert switch_distance_m(cam.fx, 0.15, 14.0, 2.0) == pytest.approx(cam.fx * 0.15 / 28)


@pytest.mark.parametrize("s", [0.0, -0.1, 1.01, float("nan")])
def test_bad_scale_factor_is_rejected(s):
    with pytest.raises(ValueError, match="scale factor"):
        marker_size_m(1.0, 0.5, s)


def test_bad_inputs_are_rejected():
    with pytest.raises(ValueError, match="distance_m"):
        marker_size_m(0.0, 0.5, 0.5)
    with pytest.raises(ValueError, match="half_fov_rad"):
        marker_size_m(1.0, math.pi / 2, 0.5)
    with pytest.raises(ValueError, match="margin"):
        switch_distance_m(256.0, 0.15, 14.0, 0.5)
