"""The world's video link: heavy-tailed, unclipped jitter, stalls with bursts, drops."""

from __future__ import annotations

import numpy as np
import pytest

from dynmarker.sim.video_link import VideoLink, VideoLinkParams

T = 1 / 30


def arrivals(params: VideoLinkParams, seed: int, n: int = 3000):
    link = VideoLink(params, np.random.default_rng(seed))
    t_cap = np.arange(n) * T
    return link, t_cap, [link.arrival_s(float(t)) for t in t_cap]


def test_same_seed_same_arrivals_other_seed_others():
    p = VideoLinkParams()
    _, _, a = arrivals(p, 1)
    _, _, b = arrivals(p, 1)
    _, _, c = arrivals(p, 2)
    assert a == b
    assert a != c


def test_jitter_is_not_clipped_and_has_spikes():
    p = VideoLinkParams(jitter_s=0.010, stall_rate_hz=0.0, drop_prob=0.0, spike_prob=0.02)
    link, t_cap, arr = arrivals(p, 3)
    extra = np.array(arr) - t_cap - p.latency_s
    assert extra.min() >= 0.0
    # The old simulator clipped at 4 sigma; spikes of 3-5 sigma on top go past it.
    assert extra.max() > 4.5 * p.jitter_s
    assert link.n_spikes == pytest.approx(0.02 * len(arr), rel=0.3)


def test_stall_holds_frames_then_delivers_a_burst():
    p = VideoLinkParams(jitter_s=0.0, spike_prob=0.0, drop_prob=0.0, stall_rate_hz=0.5)
    link, t_cap, arr = arrivals(p, 4, n=900)
    assert link.stalls, "a 30 s run at 0.5 stalls/s has stalls"
    a, b = link.stalls[0]
    assert 0.100 <= b - a <= 0.300
    held = [x for x, t in zip(arr, t_cap, strict=True) if a <= t + p.latency_s < b]
    assert len(held) >= 3
    # All released when the stall ends, one millisecond apart, in order.
    assert held[0] == pytest.approx(b)
    assert np.allclose(np.diff(held), p.min_spacing_s)
    assert all(np.diff([x for x in arr if x is not None]) > 0)


def test_drops_at_the_given_rate():
    p = VideoLinkParams(drop_prob=0.05, stall_rate_hz=0.0)
    link, _, arr = arrivals(p, 5)
    n_none = sum(x is None for x in arr)
    assert n_none == link.n_dropped
    assert n_none == pytest.approx(0.05 * len(arr), rel=0.25)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="drop_prob"):
        VideoLinkParams(drop_prob=1.5)
    with pytest.raises(ValueError, match="stall_s"):
        VideoLinkParams(stall_s=(0.3, 0.1))
