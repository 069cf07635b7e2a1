"""The cores over a seeded lossy, duplicating, reordering virtual link with a virtual clock."""

import heapq
import math
import random

import pytest
from sessions_helpers import SCREEN, spec_for

from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ShowDisplayed, ShowRequested
from dynmarker.protocol.station_session import StationSession, StationTimings


def run_faulty_link(seed, n_changes=30, loss=0.2, dup=0.15, jitter_s=0.03, offset_s=-3.21):
    rng = random.Random(seed)
    timings = StationTimings(retransmit_timeout_s=0.1, display_timeout_s=0.2)
    st = StationSession("s", 0.0, timings=timings)
    dp = DisplaySession("d", SCREEN, 0.0 + offset_s, hello_retransmit_s=0.2)
    heap, counter = [], [0]
    true_tb = {}  # seq -> presentation instant in station time
    presents = []  # (t_station, seq)

    def transmit(texts, dest, now):
        for text in texts:
            if rng.random() < loss:
                continue
            for _ in range(2 if rng.random() < dup else 1):
                counter[0] += 1
                t = now + 0.002 + rng.random() * jitter_s  # independent delays reorder
                heapq.heappush(heap, (t, counter[0], dest, text))

    displayed: dict[int, ShowDisplayed] = {}
    shown = 0
    now = 0.0
    transmit(dp.texts_to_send(), "station", now)
    while len(displayed) < n_changes and now < 600.0:
        t_dp = dp.get_timer()  # display clock: back to station time
        t_dp = None if t_dp is None else t_dp - offset_s
        candidates = [c for c in (st.get_timer(), t_dp) if c is not None]
        candidates += [heap[0][0]] if heap else []
        candidates += [presents[0][0]] if presents else []
        now = max(now, min(candidates))
        if heap and heap[0][0] <= now:
            _, _, dest, text = heapq.heappop(heap)
            (st if dest == "station" else dp).receive_text(
                text, now if dest == "station" else now + offset_s
            )
        if presents and presents[0][0] <= now:
            _, seq = heapq.heappop(presents)
            if seq == dp.current_seq:  # a newer show replaced it before the vsync
                true_tb[seq] = now
                dp.presented(seq, now + offset_s)
        t_st, t_dp = st.get_timer(), dp.get_timer()
        if t_st is not None and t_st <= now:
            st.handle_timer(now)
        if t_dp is not None and t_dp <= now + offset_s:
            dp.handle_timer(now + offset_s)
        for ev in dp.events_received():
            if isinstance(ev, ShowRequested):
                vsync = math.ceil((now + 1e-9) * 60) / 60  # next 60 Hz tick
                heapq.heappush(presents, (vsync, ev.seq))
        for ev in st.events_received():
            if isinstance(ev, ShowDisplayed):
                assert ev.config_id not in displayed
                displayed[ev.config_id] = ev
        if st.is_open and shown == len(displayed) and shown < n_changes:
            st.show(shown, spec_for(shown), now)
            shown += 1
        transmit(st.texts_to_send(), "display", now)
        transmit(dp.texts_to_send(), "station", now)
    return st, displayed, true_tb


@pytest.mark.parametrize("seed", range(12))
def test_every_config_displayed_and_timed_over_a_faulty_link(seed):
    st, displayed, true_tb = run_faulty_link(seed)
    assert sorted(displayed) == list(range(30))
    for ev in displayed.values():
        # The mapping's error is bounded by half the RTT of the sample it uses.
        assert abs(ev.tb_s - true_tb[ev.seq]) <= ev.clock_rtt_s / 2 + 1e-9
        assert ev.t0_s <= ev.tc_s and ev.d_mu_s == pytest.approx(ev.tc_s - ev.t0_s)
        assert ev.d_ms_s == pytest.approx(ev.tb_s - ev.t0_s)
    assert st.n_retransmits > 0  # the faults really happened


def test_clean_link_estimates_offset_closely():
    st, displayed, true_tb = run_faulty_link(99, loss=0.0, dup=0.0, jitter_s=0.0005)
    assert st.clock.offset_s == pytest.approx(-3.21, abs=0.0003)
    for ev in displayed.values():
        assert ev.tb_s == pytest.approx(true_tb[ev.seq], abs=0.0003)
