"""The timing benchmark's simulation as a test: asserts on the counts, not on speed."""

import random

import pytest

from dynmarker.bench.timing import (
    MODES,
    SimParams,
    capture_time_errors_s,
    decode,
    run_all,
    simulate,
)
from dynmarker.control.id_banks import BankKey, IdBanks
from dynmarker.markers.specs import ArucoBoard, WhyCon


@pytest.fixture(scope="module")
def clipped():
    """The old, kind link: jitter clipped at the bound the margin is made from."""
    return run_all(n_changes=60, seed=7, params=SimParams.clipped())


@pytest.fixture(scope="module")
def heavy():
    """The default link: spikes and stalls past the bound, as WiFi has."""
    return run_all(n_changes=200, seed=7)


def test_without_timing_logic_frames_get_the_wrong_model(clipped, heavy):
    # otherwise the zeros below would prove nothing
    assert clipped["modes"]["none"]["wrong_model_poses"] > 0
    assert heavy["modes"]["none"]["wrong_model_poses"] > 0


@pytest.mark.parametrize("mode", [m for m in MODES if m != "none"])
def test_while_the_jitter_bound_holds_no_mode_pairs_the_wrong_model(clipped, mode):
    figures = clipped["modes"][mode]
    assert clipped["capture_time_error_ms"]["max"] <= 6.0 + 1e-9
    assert figures["wrong_model_poses"] == 0
    # not trivially safe by dropping everything
    assert figures["poses_paired"] > 0.6 * figures["frames"]


def test_the_default_link_is_not_clipped_at_the_margin(heavy):
    errors = capture_time_errors_s(SimParams(), seed=7, n_changes=200)
    margin = SimParams().margin_s()
    late = [e for e in errors if e > margin]
    assert late, "no frame is dated later than the margin: the jitter is clipped"
    # spikes (3-5x the 6 ms bound) and stalls (100-300 ms, then a burst)
    assert max(errors) > 0.1
    assert heavy["capture_time_error_ms"]["beyond_margin_frac"] > 0
    assert heavy["link"] == "heavy"


def test_heavy_tails_beat_the_timeline_alone_but_not_id_banks(heavy):
    # A frame held past the margin is dated after the change: the timeline pairs it
    # with the new config while the old one is in the image. Banks name the config.
    assert heavy["modes"]["timeline"]["wrong_model_poses"] > 0
    assert heavy["modes"]["timeline+idbanks"]["wrong_model_poses"] == 0
    ib = heavy["modes"]["timeline+idbanks"]
    assert ib["poses_paired"] > 0.9 * ib["frames"]


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
def test_id_banks_stay_at_zero_on_the_heavy_link(seed):
    assert simulate("timeline+idbanks", n_changes=60, seed=seed)["wrong_model_poses"] == 0


def test_id_banks_invalidate_almost_no_frame_and_the_timeline_at_most_one(clipped):
    # Detections that name no bank (a misread id, a ratio between classes) fall back to
    # the timeline, so a few frames can still be invalidated with banks.
    assert clipped["modes"]["timeline+idbanks"]["invalidated_frames_per_change"] < 0.1
    assert clipped["modes"]["timeline"]["invalidated_frames_per_change"] <= 1.0
    assert clipped["modes"]["timeline"]["max_invalidated_in_one_change"] <= 1


def test_the_bank_is_what_the_detector_decoded():
    banks = IdBanks()
    rng = random.Random(3)
    board = ArucoBoard(
        dictionary=banks.dictionary,
        ids=banks.aruco_bank_ids(1)[:9],
        cols=3,
        rows=3,
        marker_length_mm=30.0,
        separation_mm=5.0,
    )
    exact = SimParams(aruco_marker_detect_p=1.0, aruco_misread_p=0.0, whycon_ratio_noise=0.0)
    assert decode(board, rng, exact, banks) == (True, BankKey("aruco_board", 1))
    # every id misread: ids from both banks, so the detection names no bank
    misread = SimParams(aruco_marker_detect_p=1.0, aruco_misread_p=1.0)
    named = [decode(board, rng, misread, banks) for _ in range(50)]
    assert all(d for d, _ in named)
    assert sum(k is None for _, k in named) > 40
    # no marker decoded: no detection at all
    blind = SimParams(aruco_marker_detect_p=0.0)
    assert decode(board, rng, blind, banks) == (False, None)
    # a WhyCon ratio measured between the classes names nothing
    ring = WhyCon(outer_diameter_mm=100.0, inner_diameter_mm=45.0)
    noisy = SimParams(whycon_ratio_noise=0.3)
    keys = [decode(ring, rng, noisy, banks)[1] for _ in range(200)]
    assert None in keys and BankKey("whycon", 1) in keys and BankKey("whycon", 0) in keys


def test_a_misreading_detector_can_mislead_the_banks():
    # With a very noisy ratio measurement some WhyCon frames name the other ratio class;
    # were the bank taken from the truth, this could never give a wrong-model pose.
    noisy = SimParams(whycon_ratio_noise=0.3)
    figures = simulate("timeline+idbanks", n_changes=60, seed=2, params=noisy)
    assert figures["frames_misnamed"] > 0
    assert figures["wrong_model_poses"] > 0
    clean = simulate("timeline+idbanks", n_changes=60, seed=2)
    assert clean["frames_misnamed"] < figures["frames_misnamed"]


def test_zero_holds_with_a_worse_video_link_within_its_bound():
    # 15 ms video jitter: the timeline widens its margin; the zero must hold
    params = SimParams.clipped(video_jitter_max_s=0.015)
    for mode in ("paper-safe", "timeline", "timeline+idbanks"):
        assert simulate(mode, n_changes=50, seed=3, params=params)["wrong_model_poses"] == 0


def test_unknown_mode_is_rejected():
    with pytest.raises(ValueError, match="unknown mode"):
        simulate("fastest")


def test_the_simulation_catches_the_paper_optimised_rule_when_its_premise_fails():
    # 40 ms video jitter: the spread of the first new pose exceeds one frame, so the
    # paper's d_wait = d_fu + d_safety is too short; the bench must see it, and the
    # timeline must stay at zero.
    params = SimParams.clipped(video_jitter_max_s=0.040)
    optimised = simulate("paper-optimised", n_changes=60, seed=2, params=params)
    assert optimised["paper_optimised_premise_holds"] is False
    assert optimised["wrong_model_poses"] > 0
    assert simulate("timeline", n_changes=60, seed=2, params=params)["wrong_model_poses"] == 0


def test_the_default_link_satisfies_the_paper_optimised_premise(clipped):
    assert clipped["modes"]["paper-optimised"]["paper_optimised_premise_holds"] is True
