"""The world's imperfect display, network and calibration (issue 12)."""

from __future__ import annotations

import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.markers.specs import WhyCon
from dynmarker.protocol.events import ShowRequested
from dynmarker.sim.calibration_error import station_camera
from dynmarker.sim.scenarios import scenario
from dynmarker.sim.virtual_clock import VirtualClock
from dynmarker.sim.virtual_net import Link, LinkParams
from dynmarker.sim.world import DisplayHistory, VirtualDisplay


def make_display(**kw):
    clock = VirtualClock()
    screen = screen_preset("laptop").geometry()
    history = DisplayHistory(screen, keep_s=1e9)
    disp = VirtualDisplay(clock, screen, history, lambda text: None, **kw)
    reported: list[tuple[int, float]] = []
    disp.session.presented = lambda seq, t: reported.append((seq, t))
    return clock, disp, history, reported


def show_many(clock, disp, n: int, every_s: float = 0.25):
    spec = WhyCon(outer_diameter_mm=100.0, inner_diameter_mm=50.0)
    for k in range(n):
        ev = ShowRequested(seq=k, config_id=k, spec=spec, t_sent_station_s=0.0, t_received_s=0.0)
        clock.call_at(0.1 + k * every_s, lambda ev=ev: disp._on_show(ev))
    clock.run_until(0.2 + n * every_s)


def true_times(history: DisplayHistory) -> list[float]:
    frames = history.frames_between(-1e9, 1e9)
    return [f.t_presented_s for _, _, f in frames if f.config_id is not None]


def test_reported_presentation_times_are_sometimes_one_refresh_off_history_is_true():
    clock, disp, history, reported = make_display(
        refresh_hz=60.0, timestamp_error_prob=0.3, rng=np.random.default_rng(1)
    )
    show_many(clock, disp, 60)
    truth = true_times(history)
    assert len(truth) == len(reported) == 60
    err = np.array([t for _, t in reported]) - np.array(truth)
    off = np.abs(err) > 1e-9
    assert disp.n_timestamp_errors == int(off.sum())
    assert 8 <= off.sum() <= 30  # about 30 %
    assert np.allclose(np.abs(err[off]), 1 / 60)
    assert (err[off] > 0).any() and (err[off] < 0).any()  # early and late
    # The truth is on the display's vsync grid (plus the compositor's delay).
    phase = (np.array(truth) - 0.005) * 60
    assert np.allclose(phase, np.round(phase), atol=1e-6)


def test_display_clock_drifts_and_steps_once():
    clock, disp, history, reported = make_display(
        refresh_hz=60.0, clock_drift_ppm=40.0, clock_step_s=0.05, clock_step_at_s=5.0
    )
    show_many(clock, disp, 40)
    truth = np.array(true_times(history))
    rep = np.array([t for _, t in reported])
    d = rep - truth
    before, after = truth < 5.0, truth >= 5.0
    assert np.allclose(d[before], truth[before] * 40e-6, atol=1e-9)
    assert np.allclose(d[after], truth[after] * 40e-6 + 0.05, atol=1e-9)


def test_links_are_asymmetric_and_drift():
    clock = VirtualClock()
    got: list[float] = []
    p = LinkParams(delay_s=0.003, jitter_s=0.0, drift_s=0.004, drift_period_s=2.0)
    link = Link(clock, lambda text: got.append(clock.now_s), p, np.random.default_rng(0))
    for k in range(200):
        clock.call_at(k * 0.02, lambda: link.send("x"))
    clock.run_until(10.0)
    delays = np.array(link.stats.delays_s)
    assert delays.min() >= 0.003 - 1e-12 and delays.max() <= 0.007 + 1e-12
    assert delays.max() - delays.min() > 0.0035  # it wanders over the whole range
    sc = scenario("default")
    assert sc.net_delay_up_s != sc.net_delay_s
    s1, s2 = sc.sample(1), sc.sample(2)
    assert s1.net_delay_up_s != s2.net_delay_up_s
    assert s1.display_clock_drift_ppm != 0.0 and abs(s1.display_clock_drift_ppm) <= 50.0


@pytest.mark.parametrize("level,focal,pp", [("careful", 0.015, 4.0), ("bad", 0.05, 15.0)])
def test_station_calibration_differs_from_the_lens_by_its_level(level, focal, pp):
    lens = preset("640x480")
    errs = []
    for seed in range(20):
        cam = station_camera(lens, level, seed)
        assert cam is not lens
        df = abs(cam.fx / lens.fx - 1), abs(cam.fy / lens.fy - 1)
        dp = abs(cam.cx - lens.cx), abs(cam.cy - lens.cy)
        dk = abs(cam.dist[0] / lens.dist[0] - 1)
        assert max(df) <= focal and max(dp) <= pp
        errs.append((max(df), max(dp), dk))
    e = np.array(errs)
    # Of the size the level says, not vanishing.
    assert e[:, 0].max() > 0.6 * focal and e[:, 1].max() > 0.6 * pp and e[:, 2].max() > 0.05
    assert station_camera(lens, level, 3).K.tolist() == station_camera(lens, level, 3).K.tolist()


def test_no_calibration_error_and_bad_names():
    lens = preset("640x480")
    assert station_camera(lens, "none", 1) is lens
    with pytest.raises(ValueError, match="calibration error"):
        station_camera(lens, "sloppy", 1)
    with pytest.raises(ValueError, match="calibration_error"):
        scenario("default").with_overrides(calibration_error="sloppy")
