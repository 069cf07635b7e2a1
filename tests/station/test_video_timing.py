"""The station's video-timing beliefs (explicit times) and what a wrong belief costs."""

from __future__ import annotations

import numpy as np
import pytest

from dynmarker.control.delays import timeline_margin_s
from dynmarker.control.timeline import MarkerTimeline
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import WhyCon
from dynmarker.protocol.events import DisplayConnected, ShowDisplayed
from dynmarker.sim.metrics import FrameTruth, Metrics
from dynmarker.sim.video_link import VideoLink, VideoLinkParams
from dynmarker.station.video_timing import NOMINAL_VIDEO_LATENCY_S, VideoTiming

T = 1 / 30


def displayed(config_id: int, tb_s: float, rtt_s: float = 0.006) -> ShowDisplayed:
    return ShowDisplayed(
        seq=config_id,
        config_id=config_id,
        t0_s=tb_s - 0.02,
        t_received_s=tb_s - 0.015,
        tb_s=tb_s,
        tc_s=tb_s + 0.004,
        d_ms_s=0.02,
        d_mu_s=0.024,
        clock_offset_s=1.0,
        clock_rtt_s=rtt_s,
        retransmits=0,
    )


def test_latency_is_learned_from_changes_and_stalls_are_seen_through():
    """A 30 fps stream over a link with 137 ms latency, jitter, spikes and stalls; a
    change every second; the first frame after each change names it."""
    vt = VideoTiming(T)
    screen = ScreenGeometry(width_px=1280, height_px=720, px_per_mm=4.0)
    vt.on_display_event(DisplayConnected("d", "agent", screen, 60.0, None, 0.0))
    link = VideoLink(VideoLinkParams(latency_s=0.137, jitter_s=0.006), np.random.default_rng(7))
    tb = {k: 1.0 + k + 0.011 for k in range(20)}
    frames = []
    for i in range(int(20.5 / T)):
        t_cap = i * T
        a = link.arrival_s(t_cap)
        if a is not None:
            frames.append((t_cap, a))
    assert link.stalls
    errors = []
    shown = -1
    for t_cap, a in frames:
        for k, t in tb.items():
            if k > shown and t <= a - 0.05:  # the ack came well before the frame
                vt.on_display_event(displayed(k, t))
                shown = k
        stamp = vt.stamp(a)
        on_screen = max((k for k, t in tb.items() if t <= t_cap), default=None)
        vt.on_named_detection(stamp, on_screen)
        errors.append(stamp.t_capture_s - t_cap)
    assert vt.latency_measured
    assert vt.latency_s == pytest.approx(0.137, abs=0.012)
    assert vt.latency_s != NOMINAL_VIDEO_LATENCY_S
    err = np.abs(errors[len(errors) // 3 :])
    assert np.percentile(err, 95) < 0.03
    # The measured capture-time error covers most of the real errors, and is not the prior.
    assert vt.capture_time_error_s() != 0.030
    assert np.mean(err <= vt.capture_time_error_s()) > 0.9
    # Clock-sync error: half the round trip plus one refresh period (60 Hz display).
    assert vt.clock_sync_error_s() == pytest.approx(0.003 + 1 / 60)


def test_before_any_measurement_the_belief_is_the_operators_prior():
    vt = VideoTiming(T, prior_latency_s=0.08, prior_capture_error_s=0.02)
    s = vt.stamp(5.0)
    assert s.t_capture_s == pytest.approx(5.0 - 0.08)
    assert vt.capture_time_error_s() == 0.02
    with pytest.raises(ValueError, match="prior_latency_s"):
        VideoTiming(T, prior_latency_s=-1.0)


def _frame(t_true, t_est, on_screen, paired, invalidated=False) -> FrameTruth:
    return FrameTruth(
        t_capture_s=t_true,
        t_capture_est_s=t_est,
        t_ready_s=t_true + 0.1,
        config_on_screen=on_screen,
        family_on_screen="whycon",
        paired_config=paired,
        detected=True,
        invalidated=invalidated,
        wrong_model=paired is not None and paired != on_screen,
        p_world_m=(0.0, 0.0, 1.0),
        yaw_error_deg=0.0,
        est_p_world_m=None,
        est_yaw_error_deg=None,
        phase="track",
        family_paired="whycon",
    )


@pytest.mark.parametrize("honest", [False, True])
def test_a_biased_latency_belief_with_a_too_small_margin_pairs_the_wrong_model(honest):
    """Timeline mode, no id banks. Config 1 went on screen at 1.05; a frame exposed at
    1.07 shows it. A station whose latency belief is 40 ms too high stamps it 1.03; with
    its prior 5 ms capture-time error the margin is too small and the frame is paired
    with config 0: the wrong-model counter fires. With the error it measured (here 45
    ms) the frame is ambiguous and dropped instead."""
    spec0 = WhyCon(outer_diameter_mm=100.0, inner_diameter_mm=50.0)
    spec1 = WhyCon(outer_diameter_mm=80.0, inner_diameter_mm=40.0)
    capture_error_s = 0.045 if honest else 0.005
    margin = timeline_margin_s(capture_error_s, 0.002, 0.0)
    tl = MarkerTimeline("timeline", frame_period_s=T, margin_s=margin)
    tl.commanded(0, spec0, 0.0)
    tl.displayed(0, 0.05, 0.06)
    tl.commanded(1, spec1, 1.0)
    tl.displayed(1, 1.05, 1.06)
    t_true, bias = 1.07, 0.040
    t_est = t_true - bias
    look = tl.lookup(t_est, t_true + 0.15)
    m = Metrics()
    paired = None if look.ambiguous else look.config_id
    m.add_frame(_frame(t_true, t_est, on_screen=1, paired=paired, invalidated=look.ambiguous))
    if honest:
        assert look.ambiguous
        assert m.wrong_model_poses == 0 and m.invalidated_frames == 1
    else:
        assert look.config_id == 0
        assert m.wrong_model_poses == 1


def test_a_change_is_timed_from_its_first_sighting_not_its_first_detection():
    """A cold search finds a change's marker four frames late; searched again, the
    frames it missed show the marker: the latency sample comes from the earliest."""
    latency = 0.131
    late = VideoTiming(T)
    resighted = VideoTiming(T)
    tb = 0.023
    for vt in (late, resighted):
        vt.on_display_event(displayed(0, tb))
    stamps = {}
    for i in range(12):
        t_cap = i * T
        for name, vt in (("late", late), ("resighted", resighted)):
            stamps[name, i] = vt.stamp(t_cap + latency)
    first_in_view = 1  # frame 1 (captured at 33 ms) is the first to show config 0
    detected = 5
    late.on_named_detection(stamps["late", detected], 0)
    resighted.on_named_detection(
        stamps["resighted", detected], 0, stamps["resighted", first_in_view].t_capture_s
    )
    truth_sample = first_in_view * T + latency - tb
    assert resighted.latency.samples_s() == [pytest.approx(truth_sample)]
    assert late.latency.samples_s() == [pytest.approx(truth_sample + 4 * T)]
    assert abs(resighted.latency_s - latency) < T
    assert late.latency_s - latency > 3 * T  # four frames late, for the whole hover
    # A capture time that matches no recent stamp leaves the frame's own arrival.
    other = VideoTiming(T)
    other.on_display_event(displayed(0, tb))
    s = other.stamp(detected * T + latency)
    other.on_named_detection(s, 0, first_sighting_t_capture_s=-123.0)
    assert other.latency.samples_s() == [pytest.approx(detected * T + latency - tb)]
