"""Hypothesis feeds the parser and both sessions arbitrary text: errors, never crashes."""

import json

from hypothesis import given, settings
from hypothesis import strategies as st
from sessions_helpers import SCREEN, pair, pump, spec_for

from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ProtocolViolation, ShowDisplayed
from dynmarker.protocol.messages import ProtocolError, parse_message
from dynmarker.protocol.station_session import StationSession

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=12), c, max_size=6),
    max_leaves=20,
)
KEYS = ["type", "seq", "config_id", "stage", "t_display_s", "spec", "ping_id"]
message_like = st.fixed_dictionaries(
    {"version": st.sampled_from([1, 1, 1, 0, 2, "1", None])},
    optional={k: json_values | st.sampled_from(["ack", "show", "hello", "pong"]) for k in KEYS},
)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=300) | message_like.map(json.dumps))
def test_parser_accepts_or_raises_protocol_error(text):
    try:
        parse_message(text)
    except ProtocolError as exc:
        assert exc.code and exc.message
        exc.to_error()  # always encodable


@settings(max_examples=150, deadline=None)
@given(st.lists(st.text(max_size=200) | message_like.map(json.dumps), max_size=8))
def test_sessions_survive_any_input_and_keep_working(texts):
    st_, dp = pair()
    pump(st_, dp, 0.0)
    st_.handle_timer(0.0)
    pump(st_, dp, 0.0)
    for i, text in enumerate(texts):
        for side in (st_, dp):
            side.receive_text(text, 0.1 + i * 1e-3)
            for ev in side.events_received():
                assert not isinstance(ev, ProtocolViolation) or ev.message
            side.texts_to_send()
    seq = st_.show(42, spec_for(2), now=1.0)
    ev, _ = pump(st_, dp, 1.0)
    assert seq in [e.seq for e in ev if isinstance(e, ShowDisplayed)]


@settings(max_examples=100, deadline=None)
@given(st.lists(message_like.map(json.dumps), max_size=6))
def test_fresh_sessions_survive_any_input(texts):
    s = StationSession("s", 0.0)
    d = DisplaySession("d", SCREEN, 0.0)
    for t in texts:
        s.receive_text(t, 0.0)
        d.receive_text(t, 0.0)
    assert all(isinstance(x, str) for x in s.texts_to_send() + d.texts_to_send())
