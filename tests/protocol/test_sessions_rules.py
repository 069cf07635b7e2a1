"""Rules PROTOCOL.md made normative in issue 19, on the sans-I/O sessions (no sockets)."""

import json

from sessions_helpers import SCREEN, pair, pump

from dynmarker.markers.specs import WhyCon
from dynmarker.protocol import close_codes
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ShowRejected
from dynmarker.protocol.messages import Hello, encode_message, parse_message
from dynmarker.protocol.station_session import StationSession


def opened_station(now=0.0):
    st = StationSession("s1", now)
    st.receive_text(encode_message(Hello(display_id="d", agent="headless", screen=SCREEN)), now)
    return st


def test_a_display_that_never_pongs_is_closed_with_4408_not_left_silent():
    st = opened_station()
    st.handle_timer(0.0)
    texts = [parse_message(t) for t in st.texts_to_send()]
    assert [m.type for m in texts[:2]] == ["welcome", "ping"]
    t = st.get_timer()
    while t is not None and t < 5.0:  # the ping burst, then pings once a second
        st.handle_timer(t)
        t = st.get_timer()
    assert not st.closing
    assert t == 5.0  # the first-pong deadline is a timer of its own
    st.handle_timer(5.0)
    assert st.closing and st.close_code == close_codes.HELLO_TIMEOUT
    assert "no pong" in st.close_reason
    err = parse_message(st.texts_to_send()[-1])
    assert err.type == "error" and err.code == "protocol_violation" and "no pong" in err.message


def test_one_pong_is_enough_to_stay_open():
    st, dp = pair()
    pump(st, dp, 0.0)
    st.handle_timer(0.0)
    pump(st, dp, 0.0)
    assert st.n_pongs >= 1
    st.handle_timer(5.0)
    assert not st.closing


def test_a_pong_for_a_ping_never_sent_or_a_duplicate_is_ignored_and_counted():
    st, dp = pair()
    pump(st, dp, 0.0)
    st.handle_timer(0.0)
    ping = [parse_message(t) for t in st.texts_to_send()][-1]
    pong = {
        "version": 1, "type": "pong", "ping_id": ping.ping_id, "t1_station_s": ping.t1_station_s,
        "t2_display_s": 0.0, "t3_display_s": 0.0,
    }  # fmt: skip
    st.receive_text(json.dumps(pong), 0.001)
    st.receive_text(json.dumps(pong), 0.002)  # duplicate: ignored
    assert st.texts_to_send() == [] and st.n_violations == 0
    st.receive_text(json.dumps({**pong, "ping_id": 777}), 0.003)
    assert st.texts_to_send() == [] and st.n_violations == 0
    assert st.n_unsolicited_pongs == 1 and st.n_pongs == 1
    assert st.is_open


def test_spec_does_not_fit_the_display_sends_no_received_and_keeps_its_seq():
    st, dp = pair()
    pump(st, dp, 0.0)
    big = WhyCon(outer_diameter_mm=1000, inner_diameter_mm=500)
    seq = st.show(1, big, 0.1, check_fit=False)
    st_events, _ = pump(st, dp, 0.1)
    sent = [parse_message(t) for t in dp.texts_to_send()]
    assert sent == []  # everything went to the station in pump
    rejected = [e for e in st_events if isinstance(e, ShowRejected)]
    assert [(e.seq, e.code) for e in rejected] == [(seq, "spec_does_not_fit")]
    assert dp.current_seq == -1  # the refused seq was not accepted
    assert st.pending_seqs == ()  # the station does not retransmit a refused show


def test_a_refused_seq_retransmitted_is_refused_again_and_never_acked():
    dp = DisplaySession("d", SCREEN, 0.0)
    dp.texts_to_send()
    show = {
        "version": 1, "type": "show", "seq": 0, "config_id": 1, "t_sent_station_s": 0.0,
        "spec": {"kind": "whycon", "outer_diameter_mm": 1000, "inner_diameter_mm": 10},
    }  # fmt: skip
    for _ in range(2):
        dp.receive_text(json.dumps(show), 0.0)
        (reply,) = [parse_message(t) for t in dp.texts_to_send()]
        assert reply.type == "error" and reply.code == "spec_does_not_fit" and reply.seq == 0


def test_a_second_different_hello_is_a_violation_and_the_first_stays():
    st = opened_station()
    st.texts_to_send()
    other = Hello(display_id="someone-else", agent="headless", screen=SCREEN)
    st.receive_text(encode_message(other), 0.1)
    err = parse_message(st.texts_to_send()[0])
    assert err.code == "protocol_violation" and '"someone-else"' in err.message
    assert "'" not in err.message  # JSON quoting, not Python's repr
    assert st.display_id == "d" and st.is_open
