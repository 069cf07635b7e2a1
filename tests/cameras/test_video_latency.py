"""The video latency estimator against a simulated camera with a known latency."""

from __future__ import annotations

import numpy as np
import pytest

from dynmarker.cameras.latency import VideoLatencyEstimator


def simulate(latency_s: float, n_changes: int, seed: int, miss_rate: float = 0.2):
    """Changes at random instants, a 30 fps camera, frames arriving latency_s after
    exposure, the first frame of a change sometimes not detected."""
    rng = np.random.default_rng(seed)
    period = 1 / 30
    est = VideoLatencyEstimator()
    t = 0.0
    for k in range(n_changes):
        t += rng.uniform(0.5, 1.5)
        tb = t
        est.on_displayed(k, tb)
        exposure = (np.floor(tb / period) + 1) * period  # next frame after the change
        while rng.random() < miss_rate:
            exposure += period
        est.on_named_detection(k, exposure + latency_s)
        est.on_named_detection(k, exposure + period + latency_s)  # later frames: ignored
    return est


@pytest.mark.parametrize("latency_s", [0.040, 0.100, 0.250])
def test_estimate_converges_within_one_frame(latency_s):
    est = simulate(latency_s, 40, seed=int(latency_s * 1000))
    e = est.estimate_s()
    assert e is not None
    assert latency_s <= e < latency_s + 1 / 30 / 3  # min of 20 uniform samples: close


def test_needs_samples_and_ignores_junk():
    est = VideoLatencyEstimator(min_samples=3)
    assert est.estimate_s() is None
    assert est.on_named_detection(7, 1.0) is None  # never displayed
    est.on_displayed(1, 10.0)
    assert est.on_named_detection(None, 10.1) is None
    assert est.on_named_detection(1, 9.9) is None  # before it was on screen: a glitch
    assert est.n_samples == 0
    est.on_displayed(2, 20.0)
    assert est.on_named_detection(2, 20.12) == pytest.approx(0.12)
    assert est.on_named_detection(2, 20.05) is None  # only the first frame counts
    assert est.estimate_s() is None  # one sample is not enough
    with pytest.raises(ValueError, match="min_samples"):
        VideoLatencyEstimator(window=2, min_samples=3)


def test_one_low_outlier_is_trimmed():
    # tb reported one refresh late once: that sample is 16.7 ms too small.
    est = VideoLatencyEstimator(min_samples=3)
    for k, sample in enumerate([0.112, 0.1033, 0.104, 0.105, 0.108, 0.106]):
        est.on_displayed(k, 10.0 * k)
        est.on_named_detection(k, 10.0 * k + sample)
    assert est.estimate_s() == pytest.approx(0.104)  # not 0.1033


def test_lower_bounds_from_the_frame_before_a_change():
    period = 1 / 30
    est = VideoLatencyEstimator(frame_period_s=period)
    est.on_displayed(1, 5.0)
    est.on_named_detection(0, 5.0 - 0.010 + 0.100)  # config 0 exposed 10 ms before tb
    est.on_named_detection(1, 5.0 + 0.023 + 0.100)  # config 1 exposed 23 ms after tb
    assert est.estimate_s() == pytest.approx(0.100 + (0.023 - 0.010) / 2)


def test_upper_bound_only_is_corrected_by_the_expected_phase():
    period = 1 / 30
    est = VideoLatencyEstimator(frame_period_s=period)
    est.on_displayed(3, 1.0)
    est.on_named_detection(3, 1.0 + 0.120)
    assert est.estimate_s() == pytest.approx(0.120 - period / 2)
    assert VideoLatencyEstimator().n_samples == 0
    with pytest.raises(ValueError, match="frame_period_s"):
        VideoLatencyEstimator(frame_period_s=0.0)
