"""The opt-in beacon state of the marker controller."""

import pytest

from dynmarker.control.marker_controller import (
    MarkerController,
    MarkerControllerConfig,
    MarkerState,
)
from dynmarker.geometry.camera import preset
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.markers.specs import Beacon, WhyCon

CAM = preset("640x480")
SCREEN = screen_preset("laptop").geometry()


def test_default_controller_never_shows_the_beacon():
    ctl = MarkerController(CAM, SCREEN)
    cmd = ctl.update(None, 0.0)
    assert isinstance(cmd.model_spec, WhyCon) and ctl.state == MarkerState.WHYCON
    for k in range(1, 40):
        c = ctl.update(None, 0.1 * k)
        assert c is None or not isinstance(c.model_spec, Beacon)


def test_beacon_first_then_whycon_when_close_and_back_when_lost():
    ctl = MarkerController(CAM, SCREEN, MarkerControllerConfig(beacon_acquire=True))
    cmd = ctl.update(None, 0.0)
    assert isinstance(cmd.model_spec, Beacon) and cmd.bank is None
    w, h = SCREEN.size_mm
    assert cmd.model_spec.width_mm <= w and cmd.model_spec.width_mm > 0.99 * w
    exit_m = ctl.beacon_exit_m
    # Far estimates (beacon fixes at 20 m) keep the beacon.
    t = 0.0
    for _ in range(30):
        t += 0.1
        assert ctl.update(20.0, t) is None
    # Close ones hand over to WhyCon after the confirmation time.
    got = None
    for _ in range(30):
        t += 0.1
        got = got or ctl.update(0.8 * exit_m, t)
    assert got is not None and isinstance(got.model_spec, WhyCon)
    assert ctl.state == MarkerState.WHYCON
    # Nothing seen for the lost timeout: back to the beacon.
    back = None
    for _ in range(30):
        t += 0.1
        back = back or ctl.update(None, t)
    assert back is not None and isinstance(back.model_spec, Beacon)


def _feed(ctl, t, n, distance_m, height_m):
    """``n`` updates 0.1 s apart; the first command they give (or None) and the time."""
    got = None
    for _ in range(n):
        t += 0.1
        got = got or ctl.update(distance_m, t, height_m=height_m)
    return got, t


def test_auto_shows_the_beacon_only_from_where_whycon_cannot_be_resolved():
    # The default ("auto"): a reported height above beacon_enter_m starts with the beacon.
    ctl = MarkerController(CAM, SCREEN)
    assert ctl.config.beacon_acquire == "auto"
    enter = ctl.beacon_enter_m
    # Where the largest WhyCon spans beacon_enter_px (10 px) on this camera.
    assert enter == pytest.approx(CAM.fx * ctl.max_whycon_outer_mm / 1000 / 10.0)
    assert isinstance(ctl.update(None, 0.0, height_m=2.0 * enter).model_spec, Beacon)
    # From low enough (the 2.5 m demo) it starts with WhyCon and, lost, stays on it.
    low = MarkerController(CAM, SCREEN)
    assert isinstance(low.update(None, 0.0, height_m=2.5).model_spec, WhyCon)
    got, t = _feed(low, 0.0, 40, None, 2.5)
    assert got is None and low.state == MarkerState.WHYCON
    # Lost from high up (the height report says so): the beacon.
    got, t = _feed(low, t, 20, None, 1.5 * enter)
    assert isinstance(got.model_spec, Beacon) and got.reason.startswith("lost")


def test_auto_without_a_height_report_never_shows_the_beacon():
    ctl = MarkerController(CAM, SCREEN)
    ctl.update(None, 0.0)
    got, _ = _feed(ctl, 0.0, 40, None, None)
    assert got is None and ctl.state == MarkerState.WHYCON
    # Far WhyCon estimates do not bring it either without a height.
    got, _ = _feed(ctl, 5.0, 30, 2.0 * ctl.beacon_enter_m, None)
    assert got is None and ctl.state == MarkerState.WHYCON


def test_whycon_seen_but_too_far_hands_over_to_the_beacon():
    ctl = MarkerController(CAM, SCREEN)
    ctl.update(None, 0.0, height_m=3.0)
    far = 1.5 * ctl.beacon_enter_m
    got, t = _feed(ctl, 0.0, 30, far, far)
    assert isinstance(got.model_spec, Beacon) and got.reason.startswith("far")
    # And back to WhyCon once the beacon's distance is below the exit distance.
    got, t = _feed(ctl, t, 30, 0.8 * ctl.beacon_exit_m, 0.8 * ctl.beacon_exit_m)
    assert isinstance(got.model_spec, WhyCon) and ctl.state == MarkerState.WHYCON
    assert ctl.beacon_exit_m < ctl.beacon_enter_m  # hysteresis: no flapping between


def test_beacon_acquire_must_be_a_known_value():
    with pytest.raises(ValueError, match="beacon_acquire"):
        MarkerControllerConfig(beacon_acquire="sometimes")
    with pytest.raises(ValueError, match="beacon_enter_px"):
        MarkerControllerConfig(beacon_enter_px=0.0)
