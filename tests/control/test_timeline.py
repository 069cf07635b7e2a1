import pytest

from dynmarker.control.delays import DelayBounds, timeline_margin_s
from dynmarker.control.id_banks import BankKey
from dynmarker.control.timeline import MarkerTimeline, TimingMode
from dynmarker.markers.specs import ArucoBoard, WhyCon

FRAME = 1 / 30
A0 = ArucoBoard(ids=(0,), marker_length_mm=100)
A1 = ArucoBoard(ids=(25,), marker_length_mm=50)
A2 = ArucoBoard(ids=(1,), marker_length_mm=25)  # bank 0 again, different model
W0 = WhyCon(outer_diameter_mm=120, inner_diameter_mm=54)
KA0, KA1, KW0 = BankKey("aruco_board", 0), BankKey("aruco_board", 1), BankKey("whycon", 0)

BOUNDS = DelayBounds(
    d_ms_lo_s=0.010,
    d_ms_hi_s=0.050,
    d_mu_hi_s=0.065,
    d_ack_lo_s=0.004,
    d_ack_hi_s=0.012,
    d_cp_lo_s=0.095,
    d_cp_hi_s=0.110,
)


def _two_configs(mode, margin=0.010):
    tl = MarkerTimeline(
        mode, frame_period_s=FRAME, margin_s=margin, bounds=BOUNDS, learn_bounds=False
    )
    tl.commanded(0, W0, 0.0, bank=KW0)
    tl.displayed(0, tb_s=0.030, tc_s=0.040)
    tl.commanded(1, A0, 1.0, bank=KA0)
    tl.displayed(1, tb_s=1.030, tc_s=1.040)
    return tl


def test_timeline_mode_pairs_by_capture_time_with_a_margin_around_tb():
    tl = _two_configs("timeline")
    now = 2.0  # all acks known
    assert tl.lookup(0.5, now).config_id == 0
    assert tl.lookup(1.0195, now).config_id == 0  # before tb(1) - margin
    for t in (1.0205, 1.030, 1.0395):
        assert tl.lookup(t, now).ambiguous
    assert tl.lookup(1.0405, now).config_id == 1
    assert tl.lookup(0.035, now).ambiguous  # around tb(0)
    assert tl.lookup(0.001, now).ambiguous  # nothing on screen yet


def test_timeline_mode_waits_for_the_displayed_ack_only_when_it_matters():
    tl = MarkerTimeline("timeline", frame_period_s=FRAME, margin_s=0.01)
    tl.commanded(0, W0, 0.0)
    tl.displayed(0, 0.03, 0.04)
    tl.commanded(1, A0, 1.0)
    # ack of 1 not there yet: a frame captured well before t0(1) still shows 0 ...
    assert tl.lookup(0.985, 1.09).config_id == 0
    # ... one captured after t0(1) - margin may show either: ambiguous
    res = tl.lookup(0.995, 1.10)
    assert res.ambiguous and "awaiting displayed-ack" in res.reason


def test_paper_safe_drops_every_pose_within_d_wait():
    tl = _two_configs("paper-safe")
    d_wait = BOUNDS.paper_safe_wait_s(FRAME)
    assert d_wait == pytest.approx(0.050 + FRAME + 0.110)
    assert tl.lookup(0.9, 0.99).config_id == 0
    assert tl.lookup(0.9, 1.0 + d_wait - 1e-6).ambiguous
    assert tl.lookup(1.1, 1.0 + d_wait + 1e-6).config_id == 1
    st = tl.change_stats()[1]
    assert st.d_wait_s == pytest.approx(d_wait)
    assert st.frames_invalidated == 1


def test_paper_optimised_switches_just_after_tc_and_waits_one_frame():
    tl = _two_configs("paper-optimised")
    # t_sw = max(tc - d_ack_hi, t0 + d_ms_lo) + d_cp_lo = (1.040 - 0.012) + 0.095 = 1.123
    assert tl.lookup(0.0, 1.1229).config_id == 0
    assert tl.lookup(0.0, 1.1231).ambiguous
    assert tl.lookup(0.0, 1.123 + FRAME - 1e-4).ambiguous
    assert tl.lookup(0.0, 1.123 + FRAME + 1e-4).config_id == 1
    assert tl.change_stats()[1].d_wait_s == pytest.approx(FRAME)


def test_paper_optimised_without_ack_holds_the_old_model_only_while_provably_old():
    tl = MarkerTimeline("paper-optimised", frame_period_s=FRAME, bounds=BOUNDS, learn_bounds=False)
    tl.commanded(0, W0, 0.0)
    tl.displayed(0, 0.03, 0.04)
    tl.commanded(1, A0, 1.0)
    # t0 + d_ms_lo + d_cp_lo = 1.105: before it every frame is old
    assert tl.lookup(0.0, 1.104).config_id == 0
    assert tl.lookup(0.0, 1.106).ambiguous


def test_bank_named_detections_need_no_waiting():
    tl = _two_configs("timeline")
    # right at tb(1): the time rule says ambiguous, the bank names the config
    assert tl.lookup(1.030, 2.0).ambiguous
    res = tl.lookup(1.030, 2.0, detected_bank=KA0)
    assert (res.config_id, res.by_bank) == (1, True)
    res = tl.lookup(1.029, 2.0, detected_bank=KW0)  # still the old marker on this frame
    assert res.config_id == 0


def test_banks_never_pair_a_model_the_detection_did_not_name():
    tl = _two_configs("timeline")
    # a bank that no live config uses
    assert tl.lookup(1.5, 2.0, detected_bank=KA1).ambiguous
    # the WhyCon bank after the ArUco config certainly replaced it
    res = tl.lookup(1.5, 2.0, detected_bank=KW0)
    assert res.ambiguous and "no config" in res.reason
    # a config id never commanded
    res = tl.lookup(1.5, 2.0, detected_config_id=7)
    assert res.ambiguous and "not commanded" in res.reason
    assert tl.lookup(1.5, 2.0, detected_config_id=1).config_id == 1


def test_a_bank_that_fits_two_live_configs_with_different_models_is_ambiguous():
    tl = MarkerTimeline("timeline", frame_period_s=FRAME, margin_s=0.01)
    tl.commanded(0, A0, 0.0, bank=KA0)
    tl.displayed(0, 0.03, 0.04)
    tl.commanded(1, A1, 0.1, bank=KA1)  # quick changes: 1 never acknowledged yet
    tl.commanded(2, A2, 0.2, bank=KA0)
    res = tl.lookup(0.25, 0.35, detected_bank=KA0)  # 0 or 2 could be on screen
    assert res.ambiguous and "different models" in res.reason
    tl.displayed(1, 0.13, 0.14)
    # 1 was certainly on screen at 0.25, so 0 is gone: bank 0 now means 2
    assert tl.lookup(0.25, 0.36, detected_bank=KA0).config_id == 2


def test_change_stats_carry_every_delay():
    tl = MarkerTimeline("timeline", frame_period_s=FRAME, margin_s=0.005)
    tl.commanded(0, W0, 0.0, ta_s=0.002)
    tl.received(0, 0.008)
    tl.displayed(0, tb_s=0.030, tc_s=0.045)
    assert tl.lookup(0.040, 0.150).config_id == 0  # first pose: td = 0.150
    tl.note_wrong_model(0)
    (st,) = tl.change_stats()
    assert st.d_fu_s == pytest.approx(0.002)
    assert st.d_ms_s == pytest.approx(0.030)
    assert st.d_mu_s == pytest.approx(0.045)
    assert st.d_cp_s == pytest.approx(0.120)
    assert st.d_cl_s == pytest.approx(0.150)
    assert st.d_diff_s == pytest.approx(0.105)
    assert st.d_wait_s == pytest.approx(0.010)
    assert (st.poses_paired, st.wrong_model_poses) == (1, 1)


def test_bounds_grow_with_measured_delays():
    tl = MarkerTimeline("paper-safe", frame_period_s=FRAME, bounds=BOUNDS)
    tl.commanded(0, W0, 0.0)
    tl.displayed(0, tb_s=0.080, tc_s=0.100)  # slower than the prior
    assert tl.bounds.d_ms_hi_s == pytest.approx(0.080)
    assert tl.bounds.d_mu_hi_s == pytest.approx(0.100)
    assert tl.bounds.paper_safe_wait_s(FRAME) > BOUNDS.paper_safe_wait_s(FRAME)


def test_bad_input_is_rejected_clearly():
    with pytest.raises(ValueError, match="unknown timing mode"):
        MarkerTimeline("fast", frame_period_s=FRAME)
    tl = MarkerTimeline(TimingMode.TIMELINE, frame_period_s=FRAME)
    tl.commanded(0, W0, 1.0)
    with pytest.raises(ValueError, match="already commanded"):
        tl.commanded(0, W0, 2.0)
    with pytest.raises(ValueError, match="in order"):
        tl.commanded(1, A0, 0.5)
    with pytest.raises(ValueError, match="unknown config_id"):
        tl.displayed(5, 1.0, 1.1)
    with pytest.raises(ValueError, match="finite"):
        tl.lookup(float("nan"), 1.0)
    with pytest.raises(ValueError, match="before its t0"):
        tl.displayed(0, 0.9, 0.95)
    with pytest.raises(ValueError, match="clock_sync_error_s"):
        timeline_margin_s(0.005, -1.0)
    with pytest.raises(ValueError, match="exceeds"):
        DelayBounds(d_cp_lo_s=0.2, d_cp_hi_s=0.1)


def test_mode_none_pairs_every_frame_with_the_newest_config_whatever_it_shows():
    tl = _two_configs("none")
    assert tl.mode == TimingMode.NONE
    # long before config 1 was even sent, and with a detection naming config 0's bank:
    # a naive station still takes the newest config (the failure it is kept to measure)
    for t in (0.5, 1.0195, 1.030, 1.5):
        res = tl.lookup(t, 2.0)
        assert (res.config_id, res.ambiguous) == (1, False)
    assert tl.lookup(0.5, 2.0, detected_bank=KW0).config_id == 1
    assert [s.d_wait_s for s in tl.change_stats()] == [0.0, 0.0]
    empty = MarkerTimeline("none", frame_period_s=FRAME)
    assert empty.lookup(0.1, 0.2).ambiguous
