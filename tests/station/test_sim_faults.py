"""Landings in fast mode under injected faults: recoverable ones land, none descends unsafely."""

from __future__ import annotations

import pytest

from dynmarker.sim.faults import FAULT_CLASSES, Faults
from dynmarker.sim.scenarios import scenario
from dynmarker.station.pipeline import PipelineConfig
from dynmarker.station.sim_fast import SimOptions, run_fast


def short(seed: int, **over):
    sc = scenario("default").sample(seed)
    base = {"camera": "320x240", "max_time_s": 30.0}
    base.update(over)
    return sc.with_overrides(**base)


@pytest.mark.parametrize("fault", ["display_clock_jump", "message_loss"])
def test_recoverable_fault_still_lands_safely(fault):
    s = run_fast(short(4), SimOptions(faults=FAULT_CLASSES[fault])).summary
    assert s["landed"], s
    assert s["final_error_m"] < 0.08
    assert s["unsafe_descents"] == 0
    assert s["wrong_model_poses"] == 0
    if fault == "message_loss":
        assert s["messages_dropped"] > 0  # the fault really hit the protocol


def test_display_disconnect_across_the_switch_resumes_and_lands():
    # With this rig and seed the WhyCon -> ArUco switch falls at ~8.4 s: the display is
    # gone from 7.5 s to 9.5 s, so the switch waits for the reconnection.
    res = run_fast(short(4), SimOptions(faults=Faults(disconnect_at_s=7.5, disconnect_for_s=2.0)))
    s = res.summary
    assert s["display_connections"] == 2
    assert s["landed"] and s["final_error_m"] < 0.08
    assert s["unsafe_descents"] == 0 and s["wrong_model_poses"] == 0
    # The vehicle holds its height while the display is gone, then resumes.
    assert s["descents_while_display_down"] == 0
    shows = [r for r in res.log.records if r["type"] == "show"]
    redisplayed = [r for r in res.log.records if r["type"] == "redisplayed"]
    # The station re-sent what was on screen to the new session, and sent the board
    # only once the display was back.
    assert redisplayed and redisplayed[0]["t_s"] >= 9.5
    assert any(r["spec"]["kind"] == "aruco_board" and r["t_s"] >= 9.5 for r in shows)
    assert not any(7.5 <= r["t_s"] < 9.5 for r in shows)
    # The run log keeps the fault and both connection events, in order.
    seq = [
        (r["type"], r.get("fault"))
        for r in res.log.records
        if r["type"] in ("fault", "display_connected", "display_disconnected")
    ]
    assert seq == [
        ("display_connected", None),
        ("fault", "display_disconnect"),
        ("display_disconnected", None),
        ("fault", "display_reconnect"),
        ("display_connected", None),
    ]


@pytest.mark.parametrize("seed", [5, 6])
def test_all_faults_at_once_never_descend_unsafely(seed):
    # Every fault class in one run: the landing may or may not finish, but no descent
    # is ever commanded on a stale, ambiguous or wrong-model pose.
    faults = Faults(
        disconnect_at_s=3.0,
        disconnect_for_s=1.5,
        loss=0.1,
        duplicate=0.2,
        reorder=0.2,
        extra_delay_s=0.05,
        video_freeze_at_s=6.0,
        video_freeze_for_s=0.8,
        frame_drop=0.15,
        clock_jump_at_s=8.0,
        clock_jump_s=-0.4,
    )
    res = run_fast(short(seed), SimOptions(faults=faults, acquire_timeout_s=None))
    s = res.summary
    assert s["unsafe_descents"] == 0 and s["wrong_model_poses"] == 0
    assert s["frames_dropped"] > 0 and s["messages_dropped"] > 0
    assert s["display_connections"] == 2
    assert s["landed"] and s["final_error_m"] < 0.10
    faults_logged = [r["fault"] for r in res.log.records if r["type"] == "fault"]
    assert faults_logged == ["display_disconnect", "display_reconnect", "display_clock_jump"]


def test_display_that_never_acks_holds_the_vehicle_without_id_banks():
    # Without id banks nothing can be paired until the display confirms a config:
    # the vehicle must hold where it is, never descend.
    sc = short(2, max_time_s=8.0)
    opt = SimOptions(
        pipeline=PipelineConfig(id_banks=False),
        faults=Faults(never_ack=True),
        acquire_timeout_s=None,
    )
    res = run_fast(sc, opt)
    s = res.summary
    assert not s["landed"]
    assert s["frames_with_pose"] == 0
    assert s["unsafe_descents"] == 0
    assert res.metrics.frames[-1].p_world_m[2] == pytest.approx(sc.start_height_m, abs=0.1)


def test_fault_settings_are_validated():
    with pytest.raises(ValueError, match="loss"):
        Faults(loss=1.5)
    with pytest.raises(ValueError, match="disconnect_for_s"):
        Faults(disconnect_for_s=-1.0)
