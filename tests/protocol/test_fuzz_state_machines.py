"""Hypothesis drives both state machines with well-formed messages in any order and timing."""

import json

from hypothesis import given, settings
from hypothesis import strategies as st
from sessions_helpers import SCREEN, pair, pump, spec_for

from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ShowDisplayed, ShowRequested
from dynmarker.protocol.messages import Ack, Error, Ping, Pong, Show, Welcome, encode_message

times = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
small = st.integers(min_value=0, max_value=12)

display_messages = st.one_of(
    st.builds(Ack, seq=small, config_id=small, stage=st.sampled_from(["received", "displayed"]),
              t_display_s=times),
    st.builds(Pong, ping_id=small, t1_station_s=times, t2_display_s=times, t3_display_s=times),
    st.builds(Error, code=st.sampled_from(["bad_json", "spec_does_not_fit", "internal"]),
              message=st.just("x"), seq=st.none() | small),
)  # fmt: skip
station_messages = st.one_of(
    st.builds(Show, seq=small, config_id=small, spec=st.integers(0, 5).map(spec_for),
              t_sent_station_s=times),
    st.builds(Ping, ping_id=small, t1_station_s=times),
    st.builds(Welcome, session_id=st.just("s"), display_id=st.just("d1")),
    st.builds(Error, code=st.just("internal"), message=st.just("x")),
)  # fmt: skip


@settings(max_examples=120, deadline=None)
@given(st.lists(st.tuples(display_messages, st.floats(0.0, 0.5), st.booleans()), max_size=30))
def test_station_session_invariants_under_arbitrary_valid_messages(script):
    s, dp = pair()
    pump(s, dp, 0.0)
    s.handle_timer(0.0)
    pump(s, dp, 0.0)
    now, sent, displayed = 0.0, {}, []
    for msg, dt, do_show in script:
        now += dt
        if do_show:
            k = len(sent)
            sent[s.show(k, spec_for(k), now)] = k
        s.receive_text(encode_message(msg), now)
        if (t := s.get_timer()) is not None and t <= now:
            s.handle_timer(now)
        for text in s.texts_to_send():
            json.loads(text)  # always valid JSON out
        for ev in s.events_received():
            if isinstance(ev, ShowDisplayed):
                assert sent.get(ev.seq) == ev.config_id  # only shows we sent, as sent
                displayed.append(ev.seq)
    assert len(displayed) == len(set(displayed))  # each show displayed at most once
    assert set(s.pending_seqs) <= set(sent) and not set(s.pending_seqs) & set(displayed)


@settings(max_examples=120, deadline=None)
@given(st.lists(st.tuples(station_messages, st.floats(0.0, 0.5), st.booleans()), max_size=30))
def test_display_session_invariants_under_arbitrary_valid_messages(script):
    d = DisplaySession("d1", SCREEN, 0.0)
    d.texts_to_send()
    now, requested = 0.0, []
    for msg, dt, present in script:
        now += dt
        d.receive_text(encode_message(msg), now)
        for ev in d.events_received():
            if isinstance(ev, ShowRequested):
                requested.append(ev.seq)
                if present:
                    d.presented(ev.seq, now)
        for text in d.texts_to_send():
            out = json.loads(text)
            if out["type"] == "ack":
                assert out["seq"] in requested  # never acks what it was not asked to show
    assert requested == sorted(set(requested))  # strictly increasing: never goes back
