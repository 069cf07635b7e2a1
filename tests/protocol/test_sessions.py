import json

import pytest
from sessions_helpers import SCREEN, pair, pump, spec_for

from dynmarker.markers.render import SpecDoesNotFitError
from dynmarker.markers.specs import WhyCon
from dynmarker.protocol import close_codes
from dynmarker.protocol.display_session import DisplaySession, DisplayState
from dynmarker.protocol.events import (
    ClockSynced,
    DisplayConnected,
    ProtocolViolation,
    ShowDisplayed,
    ShowReceived,
    ShowRejected,
    ShowRequested,
    ShowSuperseded,
    Welcomed,
)
from dynmarker.protocol.messages import Show, encode_message, parse_message
from dynmarker.protocol.station_session import StationSession, StationState


def types(texts):
    return [json.loads(t)["type"] for t in texts]


def open_pair(offset=0.0, **timings):
    """An open pair, clock synced; by default pings are rare so timers are the show's."""
    timings = {"ping_burst": 1, "ping_interval_s": 1000.0, **timings}
    st, dp = pair(offset=offset, **timings)
    st_ev, dp_ev = pump(st, dp, 0.0, offset)
    st.handle_timer(0.0)  # first ping
    ev2, _ = pump(st, dp, 0.0, offset)
    return st, dp, st_ev + ev2, dp_ev


def test_hello_welcome_and_first_ping_sync_the_clock():
    st, dp, st_ev, dp_ev = open_pair(offset=0.1234, ping_burst=5, ping_interval_s=1.0)
    assert isinstance(st_ev[0], DisplayConnected) and st_ev[0].display_id == "d1"
    assert st_ev[0].screen == SCREEN
    assert isinstance(dp_ev[0], Welcomed) and dp_ev[0].session_id == "s1"
    assert st.state is StationState.OPEN and dp.state is DisplayState.OPEN
    synced = [e for e in st_ev if isinstance(e, ClockSynced)]
    assert synced and synced[0].offset_s == pytest.approx(0.1234)
    assert st.get_timer() == pytest.approx(0.02)  # ping burst continues


def test_one_change_is_timed_in_station_time():
    offset = 0.1234
    st, dp, _, _ = open_pair(offset)
    seq = st.show(7, spec_for(1), now=1.0)
    # show travels 3 ms; the display presents 10 ms after receipt; acks travel 3 ms.
    dp.receive_text(st.texts_to_send()[0], 1.003 + offset)
    (req,) = dp.events_received()
    assert isinstance(req, ShowRequested) and req.seq == seq and req.config_id == 7
    assert req.spec == spec_for(1) and req.t_sent_station_s == 1.0
    st.receive_text(dp.texts_to_send()[0], 1.006)
    dp.presented(seq, 1.013 + offset)
    st.receive_text(dp.texts_to_send()[0], 1.016)
    rec, disp = st.events_received()
    assert isinstance(rec, ShowReceived) and rec.t_received_s == pytest.approx(1.003)
    assert isinstance(disp, ShowDisplayed)
    assert disp.t0_s == 1.0 and disp.tc_s == 1.016
    assert disp.tb_s == pytest.approx(1.013) and disp.t_received_s == pytest.approx(1.003)
    assert disp.d_ms_s == pytest.approx(0.013) and disp.d_mu_s == pytest.approx(0.016)
    assert disp.retransmits == 0 and st.pending_seqs == ()
    assert st.last_displayed == disp and st.d_mu_stats.count == 1


def test_acks_before_clock_sync_are_held_until_the_first_pong():
    st, dp = pair(offset=2.0)
    pump(st, dp, 0.0, 2.0)  # hello/welcome; first ping not yet fired
    seq = st.show(1, spec_for(0), now=0.0)
    for t in st.texts_to_send():
        dp.receive_text(t, 2.001)
    dp.presented(seq, 2.002)
    for t in dp.texts_to_send():
        st.receive_text(t, 0.003)
    assert [e for e in st.events_received() if isinstance(e, ShowDisplayed)] == []
    st.handle_timer(0.004)
    ev, _ = pump(st, dp, 0.004, 2.0)
    disp = [e for e in ev if isinstance(e, ShowDisplayed)]
    assert len(disp) == 1 and disp[0].tb_s == pytest.approx(0.002)


def test_duplicate_show_is_reacked_with_original_times_not_reshown():
    st, dp, _, _ = open_pair()
    seq = st.show(3, spec_for(3), now=1.0)
    text = st.texts_to_send()[0]
    dp.receive_text(text, 1.001)
    dp.presented(seq, 1.005)
    first = dp.texts_to_send()
    dp.events_received()
    dp.receive_text(text, 2.0)
    assert dp.events_received() == []  # no second ShowRequested
    again = dp.texts_to_send()
    assert [parse_message(t) for t in again] == [parse_message(t) for t in first]
    assert dp.n_duplicate_shows == 1


def test_stale_show_is_ignored():
    st, dp, _, _ = open_pair()
    st.show(1, spec_for(1), now=1.0)
    old = st.texts_to_send()[0]
    st.show(2, spec_for(2), now=1.1)
    new = st.texts_to_send()[0]
    dp.receive_text(new, 1.2)
    dp.texts_to_send(), dp.events_received()
    dp.receive_text(old, 1.3)
    assert dp.events_received() == [] and dp.texts_to_send() == []
    assert dp.current_config_id == 2 and dp.n_stale_shows == 1


def test_lost_show_is_retransmitted_then_displayed():
    st, dp, _, _ = open_pair()
    seq = st.show(5, spec_for(5), now=1.0)
    st.texts_to_send()  # lost
    assert st.get_timer() == pytest.approx(1.25)
    st.handle_timer(1.25)
    ev, _ = pump(st, dp, 1.25)
    (disp,) = [e for e in ev if isinstance(e, ShowDisplayed)]
    assert disp.seq == seq and disp.t0_s == 1.0 and disp.retransmits == 1
    assert disp.d_mu_s == pytest.approx(0.25)


def test_retransmit_timeout_backs_off():
    st, dp, _, _ = open_pair()
    st.show(5, spec_for(5), now=1.0)
    st.texts_to_send()
    deadlines = []
    for _ in range(6):
        now = st.get_timer()
        st.handle_timer(now)
        assert types(st.texts_to_send()) == ["show"]
        deadlines.append(now)
    gaps = [round(b - a, 6) for a, b in zip([1.0] + deadlines, deadlines, strict=False)]
    assert gaps == [0.25, 0.5, 1.0, 2.0, 2.0, 2.0]


def test_lost_displayed_ack_recovered_by_retransmission():
    st, dp, _, _ = open_pair()
    seq = st.show(9, spec_for(9), now=1.0)
    dp.receive_text(st.texts_to_send()[0], 1.001)
    dp.events_received()
    st.receive_text(dp.texts_to_send()[0], 1.002)  # received ack arrives
    dp.presented(seq, 1.010)
    dp.texts_to_send()  # displayed ack lost
    assert st.get_timer() == pytest.approx(1.002 + 0.5)
    st.handle_timer(1.502)
    ev, _ = pump(st, dp, 1.502)
    (disp,) = [e for e in ev if isinstance(e, ShowDisplayed)]
    assert disp.tb_s == pytest.approx(1.010)  # original presentation instant
    assert disp.t_received_s == pytest.approx(1.001) and disp.tc_s == 1.502


def test_displayed_before_received_ack_and_duplicate_acks():
    st, dp, _, _ = open_pair()
    seq = st.show(4, spec_for(4), now=1.0)
    dp.receive_text(st.texts_to_send()[0], 1.001)
    dp.presented(seq, 1.002)
    received, displayed = dp.texts_to_send()
    st.receive_text(displayed, 1.003)
    st.receive_text(received, 1.004)  # reordered: now stale
    st.receive_text(displayed, 1.005)  # duplicate
    ev = st.events_received()
    assert [type(e) for e in ev] == [ShowDisplayed]
    assert ev[0].t_received_s is None and ev[0].tc_s == 1.003
    assert st.n_stale_acks == 2 and st.texts_to_send() == []


def test_displaying_a_newer_show_supersedes_older_pending():
    st, dp, _, _ = open_pair()
    s1 = st.show(1, spec_for(1), now=1.0)
    st.texts_to_send()  # lost
    s2 = st.show(2, spec_for(2), now=1.1)
    ev, _ = pump(st, dp, 1.1)
    assert [(type(e), e.seq) for e in ev if not isinstance(e, ClockSynced)] == [
        (ShowReceived, s2),
        (ShowSuperseded, s1),
        (ShowDisplayed, s2),
    ]
    assert st.pending_seqs == ()


def test_spec_too_large_refused_by_display_and_reported_to_station():
    st, dp, _, _ = open_pair()
    huge = WhyCon(outer_diameter_mm=500, inner_diameter_mm=100)
    with pytest.raises(SpecDoesNotFitError, match="screen is 160.0 x 120.0 mm"):
        st.show(1, huge, now=1.0)
    seq = st.show(1, huge, now=1.0, check_fit=False)
    ev, dev = pump(st, dp, 1.0)
    assert [type(e) for e in dev] == [ProtocolViolation]
    assert dev[0].code == "spec_does_not_fit" and "needs 600.0 x 600.0 mm" in dev[0].message
    rejected = [e for e in ev if isinstance(e, ShowRejected)]
    assert rejected and rejected[0].seq == seq and rejected[0].code == "spec_does_not_fit"
    assert dp.current_seq == -1 and st.pending_seqs == ()
    # Both sides still work.
    ok = st.show(2, spec_for(2), now=1.1)
    ev, _ = pump(st, dp, 1.1)
    assert [e.seq for e in ev if isinstance(e, ShowDisplayed)] == [ok]


BAD_INPUTS = [
    ("{not json", "bad_json"),
    ("[1, 2]", "bad_message"),
    ('{"version": 1, "type": "bogus"}', "unknown_type"),
    ('{"version": 2, "type": "ack"}', "unsupported_version"),
    ('{"version": 1, "type": "ack", "seq": -1}', "bad_message"),
    ("x" * (2 * 1024 * 1024), "too_large"),
]


@pytest.mark.parametrize(("text", "code"), BAD_INPUTS)
def test_bad_input_gets_error_and_state_survives(text, code):
    st, dp, _, _ = open_pair()
    for side in (st, dp):
        side.receive_text(text, 1.0)
        (err,) = side.texts_to_send()
        msg = parse_message(err)
        assert msg.type == "error" and msg.code == code and msg.message
        (viol,) = side.events_received()
        assert isinstance(viol, ProtocolViolation) and viol.code == code
        assert not side.closing
    seq = st.show(1, spec_for(1), now=1.1)
    ev, _ = pump(st, dp, 1.1)
    assert [e.seq for e in ev if isinstance(e, ShowDisplayed)] == [seq]


def test_unsupported_version_hello_names_supported_versions():
    st = StationSession("s", 0.0)
    st.receive_text('{"version": 9, "type": "hello"}', 0.0)
    err = parse_message(st.texts_to_send()[0])
    assert err.code == "unsupported_version" and "supported: 1" in err.message
    assert st.state is StationState.AWAITING_HELLO  # a correct hello may still follow
    dp = DisplaySession("d1", SCREEN, 0.0)
    st.receive_text(dp.texts_to_send()[0], 0.1)
    assert types(st.texts_to_send()) == ["welcome"]


def test_message_out_of_state_is_a_protocol_violation():
    st = StationSession("s", 0.0)
    st.receive_text(
        '{"version":1,"type":"ack","seq":0,"config_id":0,"stage":"received","t_display_s":0}', 0.0
    )
    err = parse_message(st.texts_to_send()[0])
    assert err.code == "protocol_violation" and "awaiting_hello" in err.message
    assert st.state is StationState.AWAITING_HELLO


def test_ack_for_unsent_seq_and_wrong_config_are_refused():
    st, dp, _, _ = open_pair()
    st.show(1, spec_for(1), now=1.0)
    st.texts_to_send()
    ack = '{"version":1,"type":"ack","seq":%d,"config_id":%d,"stage":"displayed","t_display_s":1}'
    st.receive_text(ack % (99, 1), 1.0)
    st.receive_text(ack % (0, 2), 1.0)
    codes = [parse_message(t).code for t in st.texts_to_send()]
    assert codes == ["protocol_violation", "protocol_violation"]
    assert st.pending_seqs == (0,)


def test_hello_timeout_asks_to_close():
    st = StationSession("s", 0.0)
    assert st.get_timer() == 10.0
    st.handle_timer(10.0)
    assert st.close_code == close_codes.HELLO_TIMEOUT and st.get_timer() is None


def test_refuse_queues_error_and_closes():
    st = StationSession("s", 0.0, auto_accept=False)
    dp = DisplaySession("d1", SCREEN, 0.0)
    st.receive_text(dp.texts_to_send()[0], 0.0)
    assert isinstance(st.events_received()[0], DisplayConnected)
    assert st.texts_to_send() == []  # waits for the host's decision
    st.refuse("duplicate_display", "d1 is already connected", close_codes.DUPLICATE_DISPLAY)
    assert parse_message(st.texts_to_send()[0]).code == "duplicate_display"
    assert st.close_code == close_codes.DUPLICATE_DISPLAY


def test_lost_hello_and_lost_welcome_are_recovered():
    st = StationSession("s", 0.0)
    dp = DisplaySession("d1", SCREEN, 0.0)
    dp.texts_to_send()  # hello lost
    assert dp.get_timer() == 1.0
    dp.handle_timer(1.0)
    st.receive_text(dp.texts_to_send()[0], 1.0)
    st.texts_to_send()  # welcome lost
    dp.handle_timer(2.0)
    st.receive_text(dp.texts_to_send()[0], 2.0)
    assert types(st.texts_to_send()) == ["welcome"]


def test_rate_limit_refuses_excess_messages():
    from dynmarker.protocol.ratelimit import TokenBucket

    st = StationSession("s", 0.0, rate_limit=TokenBucket(rate_per_s=10, burst=3))
    for _ in range(5):
        st.receive_text('{"version": 1}', 0.0)
    codes = [parse_message(t).code for t in st.texts_to_send()]
    assert codes == ["unknown_type"] * 3 + ["rate_limited"] * 2
    assert st.n_rate_limited == 2


def test_show_encodes_valid_message():
    st, dp, _, _ = open_pair()
    st.show(11, spec_for(2), now=3.5)
    msg = parse_message(st.texts_to_send()[0])
    assert isinstance(msg, Show) and msg.config_id == 11 and msg.t_sent_station_s == 3.5
    assert encode_message(msg) == encode_message(parse_message(encode_message(msg)))


def test_display_clock_jump_is_followed_after_one_ping():
    st, dp, _, _ = open_pair(offset=0.3, ping_burst=1, ping_interval_s=1.0)
    jump = 5.0  # the display's clock is stepped forward by 5 s
    st.handle_timer(1.0)
    pump(st, dp, 1.0, 0.3 + jump)
    assert st.clock.offset_s == pytest.approx(0.3 + jump) and st.clock.n_jumps == 1
    seq = st.show(1, spec_for(1), now=1.5)
    ev, _ = pump(st, dp, 1.5, 0.3 + jump)
    (disp,) = [e for e in ev if isinstance(e, ShowDisplayed)]
    assert disp.seq == seq and disp.tb_s == pytest.approx(1.5)
