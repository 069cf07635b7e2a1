"""The timing benchmark's simulation as a test: asserts on the zeros, not on speed."""

import pytest

from dynmarker.bench.timing import MODES, SimParams, run_all, simulate


@pytest.fixture(scope="module")
def result():
    return run_all(n_changes=60, seed=7)


def test_without_timing_logic_frames_get_the_wrong_model(result):
    # otherwise the zeros below would prove nothing
    assert result["modes"]["none"]["wrong_model_poses"] > 0


@pytest.mark.parametrize("mode", [m for m in MODES if m != "none"])
def test_no_timing_mode_ever_pairs_a_frame_with_the_wrong_model(result, mode):
    figures = result["modes"][mode]
    assert figures["wrong_model_poses"] == 0
    # not trivially safe by dropping everything
    assert figures["poses_paired"] > 0.6 * figures["frames"]


def test_id_banks_invalidate_no_frame_and_the_timeline_at_most_one(result):
    assert result["modes"]["timeline+idbanks"]["invalidated_frames_per_change"] == 0
    assert result["modes"]["timeline"]["invalidated_frames_per_change"] <= 1.0
    assert result["modes"]["timeline"]["max_invalidated_in_one_change"] <= 1


def test_zero_holds_with_a_worse_video_link():
    # 15 ms video jitter: the timeline widens its margin; the zero must hold
    params = SimParams(video_jitter_max_s=0.015, video_jitter_sigma_s=0.005)
    for mode in ("paper-safe", "timeline", "timeline+idbanks"):
        assert simulate(mode, n_changes=50, seed=3, params=params)["wrong_model_poses"] == 0


def test_unknown_mode_is_rejected():
    with pytest.raises(ValueError, match="unknown mode"):
        simulate("fastest")


def test_the_simulation_catches_the_paper_optimised_rule_when_its_premise_fails():
    # 40 ms video jitter: the spread of the first new pose exceeds one frame, so the
    # paper's d_wait = d_fu + d_safety is too short; the bench must see it, and the
    # timeline must stay at zero.
    params = SimParams(video_jitter_max_s=0.040, video_jitter_sigma_s=0.0133)
    optimised = simulate("paper-optimised", n_changes=60, seed=2, params=params)
    assert optimised["paper_optimised_premise_holds"] is False
    assert optimised["wrong_model_poses"] > 0
    assert simulate("timeline", n_changes=60, seed=2, params=params)["wrong_model_poses"] == 0


def test_the_default_link_satisfies_the_paper_optimised_premise(result):
    assert result["modes"]["paper-optimised"]["paper_optimised_premise_holds"] is True
