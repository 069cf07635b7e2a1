import math

import pytest

from dynmarker.protocol.clock import ClockOffsetEstimator, ClockSample, DelayStats
from dynmarker.protocol.ratelimit import TokenBucket


def exchange(t1, offset, up, down, proc=0.0):
    """Times of one ping/pong with true offset and one-way delays up/down."""
    t2 = t1 + up + offset
    t3 = t2 + proc
    t4 = t3 - offset + down
    return t1, t2, t3, t4


def test_symmetric_path_gives_exact_offset():
    s = ClockSample(*exchange(10.0, 0.1234, 0.003, 0.003, proc=0.001))
    assert s.offset_s == pytest.approx(0.1234, abs=1e-12)
    assert s.rtt_s == pytest.approx(0.006, abs=1e-12)


def test_min_rtt_sample_wins_and_error_bounded_by_half_rtt():
    est = ClockOffsetEstimator(window=8)
    # Asymmetric queueing on the way up spoils big samples; the small one is nearly right.
    est.add_sample(*exchange(0.0, 0.5, 0.040, 0.001))
    est.add_sample(*exchange(1.0, 0.5, 0.0011, 0.0010))
    est.add_sample(*exchange(2.0, 0.5, 0.020, 0.002))
    assert est.rtt_s == pytest.approx(0.0021)
    assert abs(est.offset_s - 0.5) <= est.rtt_s / 2
    assert est.display_to_station(100.5) == pytest.approx(100.0, abs=1e-3)
    assert est.station_to_display(100.0) == pytest.approx(100.5, abs=1e-3)


def test_window_forgets_old_samples_eventually():
    est = ClockOffsetEstimator(window=4, jump_tolerance_s=1e9)  # jump detection off
    est.add_sample(*exchange(0.0, 0.2, 0.0001, 0.0001))  # tiny rtt, old offset
    for k in range(3):
        est.add_sample(*exchange(1.0 + k, 0.2005, 0.002, 0.002))
    assert est.offset_s == pytest.approx(0.2)
    est.add_sample(*exchange(5.0, 0.2005, 0.002, 0.002))
    assert est.offset_s == pytest.approx(0.2005)


def test_clock_step_is_followed_at_the_next_sample():
    est = ClockOffsetEstimator(window=16)
    for k in range(10):
        est.add_sample(*exchange(k, 0.2, 0.0001, 0.0001))
    est.add_sample(*exchange(10.0, 7.2, 0.003, 0.003))  # the display clock jumped by 7 s
    assert est.offset_s == pytest.approx(7.2) and est.n_jumps == 1


def test_noisy_samples_of_one_offset_are_not_a_jump():
    est = ClockOffsetEstimator(window=16)
    for k, (up, down) in enumerate([(0.0001, 0.0001), (0.010, 0.001), (0.001, 0.012)]):
        est.add_sample(*exchange(k, 0.5, up, down))
    assert est.n_jumps == 0 and est.offset_s == pytest.approx(0.5)


def test_impossible_samples_are_rejected():
    est = ClockOffsetEstimator()
    assert est.add_sample(1.0, 5.0, 5.0, 0.5) is None  # pong before ping
    assert est.add_sample(1.0, 5.0, 4.0, 1.1) is None  # display answered before it received
    assert est.add_sample(1.0, math.nan, 5.0, 1.1) is None
    assert est.n_rejected == 3 and not est.synced
    with pytest.raises(ValueError, match="not synced"):
        est.display_to_station(1.0)


def test_delay_stats_track_mean_jitter_and_extremes():
    st = DelayStats()
    for d in [0.010, 0.012, 0.011, 0.030]:
        st.add(d)
    assert st.count == 4 and st.min_s == 0.010 and st.max_s == 0.030
    assert 0.010 < st.mean_s < 0.030
    assert st.upper_bound_s() > st.mean_s
    with pytest.raises(ValueError):
        st.add(math.inf)


def test_token_bucket_limits_rate_and_refills():
    b = TokenBucket(rate_per_s=10, burst=5)
    assert [b.allow(0.0) for _ in range(6)] == [True] * 5 + [False]
    assert b.allow(0.1) and not b.allow(0.1)  # one token back after 0.1 s
    assert sum(b.allow(10.0) for _ in range(10)) == 5  # refill capped at burst
