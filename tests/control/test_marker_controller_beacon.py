"""The opt-in beacon state of the marker controller."""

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
