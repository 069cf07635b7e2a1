import math

import pytest

from dynmarker.control.id_banks import IdBanks
from dynmarker.control.marker_controller import (
    TRANSITIONS,
    MarkerController,
    MarkerControllerConfig,
    MarkerState,
)
from dynmarker.geometry.camera import preset
from dynmarker.geometry.size_rule import marker_size_m
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard, WhyCon

TABLET = ScreenGeometry(width_px=2048, height_px=1536, px_per_mm=2048 / 197.0)
CAM = preset("640x480")


def _controller(**kw) -> MarkerController:
    cfg = MarkerControllerConfig(**kw)
    return MarkerController(CAM, TABLET, cfg)


def _feed(ctrl, distances, t0=0.0, dt=0.05):
    """Feed distances at a fixed rate; return (commands, end time)."""
    cmds, t = [], t0
    for d in distances:
        c = ctrl.update(d, t)
        if c is not None:
            cmds.append((t, c))
        t += dt
    return cmds, t


def test_starts_with_whycon_even_when_close():
    ctrl = _controller()
    cmd = ctrl.update(0.3, 0.0)
    assert cmd is not None and cmd.state == MarkerState.WHYCON
    assert isinstance(cmd.model_spec, WhyCon)
    assert cmd.displayed_spec == cmd.model_spec
    assert cmd.config_id == 0


def test_derived_switch_distance_uses_camera_and_screen():
    ctrl = _controller()
    # largest 4x4 marker on a 147.6 mm tall screen with one cell of quiet zone each side
    assert ctrl.max_marker_mm == pytest.approx(0.999 * TABLET.height_mm * 6 / 8)
    expected = CAM.fx * ctrl.max_marker_mm / 1000.0 / (14.0 * 2.0)
    assert ctrl.switch_distance_m == pytest.approx(expected)
    assert ctrl.exit_distance_m == pytest.approx(expected * 1.15)


def test_switch_distance_can_be_set_explicitly():
    ctrl = _controller(switch_distance_m=1.2)
    assert ctrl.switch_distance_m == 1.2


def test_one_noisy_estimate_never_flips_the_family():
    ctrl = _controller(switch_distance_m=1.2)
    far = [3.0] * 40
    noisy = far[:20] + [0.5] + far[21:]  # one outlier well below the switch distance
    cmds, _ = _feed(ctrl, noisy)
    assert [c.state for _, c in cmds] == [MarkerState.WHYCON]


def test_sustained_near_switches_after_confirm_and_dwell():
    ctrl = _controller(switch_distance_m=1.2, confirm_s=0.3, min_dwell_s=1.0)
    cmds, t = _feed(ctrl, [3.0] * 30)  # 1.5 s of far
    assert len(cmds) == 1
    cmds, _ = _feed(ctrl, [1.0] * 20, t0=t)
    assert len(cmds) == 1
    t_switch, cmd = cmds[0]
    assert cmd.state == MarkerState.ARUCO and isinstance(cmd.model_spec, ArucoBoard)
    # the condition started at t and must hold confirm_s before it fires
    assert t_switch >= t + 0.3 - 1e-9
    assert t_switch < t + 0.3 + 0.05 + 1e-9


def test_dwell_blocks_an_early_switch_back():
    ctrl = _controller(
        switch_distance_m=1.2, confirm_s=0.1, min_dwell_s=2.0, min_change_interval_s=0.0
    )
    # near from the start: the first switch waits for the dwell in WHYCON
    cmds, t = _feed(ctrl, [1.0] * 60)
    states = [(round(tt, 2), c.state) for tt, c in cmds]
    assert states[0] == (0.0, MarkerState.WHYCON)
    assert states[1][1] == MarkerState.ARUCO and states[1][0] >= 2.0 - 1e-9
    t_aruco = states[1][0]
    cmds, _ = _feed(ctrl, [3.0] * 60, t0=t)
    back = [(tt, c) for tt, c in cmds if c.state == MarkerState.WHYCON]
    assert back and back[0][0] >= t_aruco + 2.0 - 1e-9


def test_hysteresis_band_keeps_aruco():
    ctrl = _controller(switch_distance_m=1.2, hysteresis_frac=0.2, min_dwell_s=0.0)
    _feed(ctrl, [1.0] * 20)
    assert ctrl.state == MarkerState.ARUCO
    # between 1.2 and 1.44 m: inside the band, stays ArUco
    _feed(ctrl, [1.35, 1.43, 1.25, 1.4] * 20, t0=1.0)
    assert ctrl.state == MarkerState.ARUCO
    _feed(ctrl, [1.5] * 20, t0=5.0)
    assert ctrl.state == MarkerState.WHYCON


def test_lost_marker_goes_back_to_whycon_after_timeout():
    ctrl = _controller(switch_distance_m=1.2, min_dwell_s=0.0, lost_timeout_s=1.0)
    _feed(ctrl, [1.0] * 20)
    assert ctrl.state == MarkerState.ARUCO
    cmds, _ = _feed(ctrl, [None] * 15, t0=1.0)  # 0.75 s: not yet
    assert ctrl.state == MarkerState.ARUCO and not cmds
    cmds, _ = _feed(ctrl, [None] * 10, t0=1.75)
    assert ctrl.state == MarkerState.WHYCON
    assert cmds[-1][1].reason.startswith("lost")


def test_aruco_size_follows_the_rule_quantised_and_rate_limited():
    ctrl = _controller(switch_distance_m=1.2, min_dwell_s=0.0, min_change_interval_s=0.5)
    # a slow descent 1.0 m -> 0.05 m over 40 s
    n = 800
    dists = [1.0 - 0.95 * i / (n - 1) for i in range(n)]
    cmds, _ = _feed(ctrl, dists)
    aruco = [(t, c) for t, c in cmds if c.state == MarkerState.ARUCO]
    assert len(aruco) >= 5
    times = [t for t, _ in cmds]
    assert min(b - a for a, b in zip(times, times[1:], strict=False)) >= 0.5 - 1e-9
    ratio = 1.125
    for t, c in aruco:
        L = c.model_spec.marker_length_mm
        # a ladder size: max_marker / ratio**n for an integer n
        n_f = math.log(ctrl.max_marker_mm / L) / math.log(ratio)
        assert abs(n_f - round(n_f)) < 1e-3
        d = dists[round(t / 0.05)]
        rule_mm = 1000 * marker_size_m(d, CAM.half_fov_min_rad, 0.5)
        if rule_mm < ctrl.max_marker_mm:
            # at or below the rule (the marker fits the reduced view), within one step + hysteresis
            assert L <= rule_mm * ratio**0.3 + 1e-6
            assert L >= rule_mm / ratio ** (1.3) - 1e-6
    sizes = [c.model_spec.marker_length_mm for _, c in aruco]
    assert sizes == sorted(sizes, reverse=True)  # descending: never grows back


def test_noise_around_a_ladder_step_does_not_flap():
    ctrl = _controller(switch_distance_m=1.2, min_dwell_s=0.0, min_change_interval_s=0.0)
    _feed(ctrl, [0.15] * 20)
    before = ctrl.current.config_id
    # +-3 % noise around one distance: at most one resize
    noisy = [0.15 * (1 + 0.03 * math.sin(i * 1.7)) for i in range(200)]
    _feed(ctrl, noisy, t0=1.0)
    assert ctrl.current.config_id - before <= 1


def test_small_marker_fills_the_screen_with_one_board():
    ctrl = _controller(switch_distance_m=1.2, min_dwell_s=0.0, min_change_interval_s=0.0)
    _feed(ctrl, [1.0] * 20)
    big = ctrl.current.model_spec
    assert (big.cols, big.rows) == (1, 1)  # the largest marker fills the screen alone
    _feed(ctrl, [0.04] * 20, t0=1.0)
    board = ctrl.current.model_spec
    assert isinstance(board, ArucoBoard)
    assert board.cols > 1 and board.rows > 1
    assert board.cols % 2 == 1 and board.rows % 2 == 1
    w, h = board.extent_mm()
    assert w <= TABLET.width_mm and h <= TABLET.height_mm
    # no more markers of this size would fit in width (next odd count)
    L, sep = board.marker_length_mm, board.separation_mm
    wider = (board.cols + 2) * L + (board.cols + 1) * sep + 2 * L / 6
    assert wider > TABLET.width_mm or board.cols + 2 > 7
    # one coordinate frame: a marker sits at the board centre
    model = board.model_3d()
    centre_id = board.ids[(board.rows // 2) * board.cols + board.cols // 2]
    assert abs(model.corners_marker_m[centre_id][:, :2].mean(axis=0)).max() < 1e-9


def test_consecutive_configs_name_themselves():
    banks = IdBanks()
    ctrl = MarkerController(
        CAM, TABLET, MarkerControllerConfig(switch_distance_m=1.2, min_dwell_s=0.0), banks
    )
    dists = [3.0] * 30 + [1.0 - 0.9 * i / 399 for i in range(400)] + [3.0] * 40
    cmds, _ = _feed(ctrl, dists)
    assert len(cmds) >= 4
    for (_, a), (_, b) in zip(cmds, cmds[1:], strict=False):
        assert a.bank != b.bank
        assert banks.key_of_spec(a.model_spec) == a.bank
        if isinstance(a.model_spec, ArucoBoard) and isinstance(b.model_spec, ArucoBoard):
            assert not set(a.model_spec.ids) & set(b.model_spec.ids)
        if isinstance(a.model_spec, WhyCon) and isinstance(b.model_spec, WhyCon):
            assert a.model_spec.diameter_ratio != pytest.approx(b.model_spec.diameter_ratio)


def test_unilateral_steering_is_opt_in_and_changes_only_the_display():
    ctrl = _controller(switch_distance_m=1.2, min_dwell_s=0.0, min_change_interval_s=0.0)
    with pytest.raises(ValueError, match="unilateral steering is off"):
        ctrl.set_steering(rotation_deg=20.0)
    ctrl = _controller(
        switch_distance_m=1.2,
        min_dwell_s=0.0,
        min_change_interval_s=0.0,
        allow_unilateral_steering=True,
    )
    _feed(ctrl, [0.5] * 20)
    ctrl.set_steering(rotation_deg=20.0, offset_mm=(5.0, 0.0))
    cmd = ctrl.update(0.5, 2.0)
    assert cmd is not None and cmd.reason == "steering changed"
    assert cmd.displayed_spec.rotation_deg == 20.0
    assert cmd.displayed_spec.center_offset_mm == (5.0, 0.0)
    assert cmd.model_spec.rotation_deg == 0.0 and cmd.model_spec.center_offset_mm == (0.0, 0.0)
    assert cmd.model_spec.marker_length_mm == cmd.displayed_spec.marker_length_mm
    w, h = cmd.displayed_spec.extent_mm()
    assert w + 10.0 <= TABLET.width_mm and h <= TABLET.height_mm


def test_transition_table_is_the_only_family_logic():
    assert TRANSITIONS[(MarkerState.WHYCON, "near")] == MarkerState.ARUCO
    assert (MarkerState.WHYCON, "far") not in TRANSITIONS
    assert set(TRANSITIONS.values()) == {MarkerState.ARUCO, MarkerState.WHYCON}


def test_bad_inputs_give_clear_errors():
    with pytest.raises(ValueError, match="aruco_s"):
        MarkerControllerConfig(aruco_s=1.5)
    ctrl = _controller()
    with pytest.raises(ValueError, match="distance_m"):
        ctrl.update(-1.0, 0.0)
    tiny = ScreenGeometry(width_px=16, height_px=16, px_per_mm=1.0)
    with pytest.raises(ValueError, match="legible"):
        MarkerController(CAM, tiny, MarkerControllerConfig(min_cell_screen_px=5.0))


def test_without_id_banks_configs_of_a_family_reuse_ids_and_ratio():
    # No banks: a frame paired with the wrong config of a family is measured with the
    # wrong size (a wrong pose), which the wrong-model counter must be able to catch.
    banks = IdBanks()
    cfg = MarkerControllerConfig(switch_distance_m=1.2, min_dwell_s=0.0, id_banks=False)
    ctrl = MarkerController(CAM, TABLET, cfg, banks)
    dists = [3.0] * 30 + [1.0 - 0.9 * i / 399 for i in range(400)] + [3.0] * 40
    cmds, _ = _feed(ctrl, dists)
    boards = [c.model_spec for _, c in cmds if isinstance(c.model_spec, ArucoBoard)]
    rings = [c.model_spec for _, c in cmds if isinstance(c.model_spec, WhyCon)]
    assert len(boards) >= 3 and len(rings) >= 2
    assert all(c.bank is None for _, c in cmds)
    for a, b in zip(boards, boards[1:], strict=False):
        assert a != b  # a resize: another model ...
        n = min(len(a.ids), len(b.ids))
        assert a.ids[:n] == b.ids[:n]  # ... with the same ids
        assert banks.key_of_spec(a) == banks.key_of_spec(b)
    for r in rings:
        assert r.diameter_ratio == pytest.approx(banks.whycon_ratios[0], abs=1e-3)
