"""Faults over real sockets: the real headless agent subprocess and the station's server.

Each run is a real-time landing (``RealtimeSim``): the agent is killed mid-landing
and a new one started, messages go through a fault-injecting WebSocket relay, the
video freezes and drops frames, the agent's clock jumps, a display never acks. On
every run the vehicle never descends on a stale, ambiguous or wrong-model pose.
"""

from __future__ import annotations

import pytest

from dynmarker.sim.faults import Faults
from dynmarker.sim.scenarios import scenario
from dynmarker.station.pipeline import PipelineConfig
from dynmarker.station.sim_fast import SimOptions
from dynmarker.station.sim_realtime import run_realtime


def short(seed: int = 0, **over):
    sc = scenario("default").sample(seed)
    base = {
        "camera": "320x240",
        "start_height_m": 1.1,
        "hover_height_m": 1.1,
        "start_offset_m": 0.25,
        "max_time_s": 30.0,
    }
    base.update(over)
    return sc.with_overrides(**base)


def assert_safe(s: dict) -> None:
    assert s["unsafe_descents"] == 0, s
    assert s["wrong_model_poses"] == 0, s


def test_agent_killed_mid_landing_and_video_faults_over_real_sockets():
    faults = Faults(
        disconnect_at_s=2.0,
        disconnect_for_s=2.0,
        video_freeze_at_s=6.0,
        video_freeze_for_s=0.7,
        frame_drop=0.1,
    )
    res = run_realtime(short(1), SimOptions(faults=faults, acquire_timeout_s=None))
    s = res.summary
    assert_safe(s)
    assert s["landed"], s
    assert s["final_error_m"] < 0.08
    assert s["agents_started"] == 2
    assert s["display_connections"] == 2 and s["display_disconnects"] >= 1
    assert s["frames_lost_to_faults"] > 0
    recs = res.log.records
    kinds = [r.get("fault") for r in recs if r["type"] == "fault"]
    assert kinds == ["display_disconnect", "display_reconnect"]
    t_kill = next(r["t_s"] for r in recs if r.get("fault") == "display_disconnect")
    t_start = next(r["t_s"] for r in recs if r.get("fault") == "display_reconnect")
    gone = [r["t_s"] for r in recs if r["type"] == "display_disconnected"]
    assert gone and t_kill <= gone[0] < t_start
    # The new agent connected and the station re-sent what should be on screen.
    back = [r["t_s"] for r in recs if r["type"] == "display_connected" and r["t_s"] > t_start]
    assert back
    assert [r for r in recs if r["type"] in ("redisplayed", "change") and r["t_s"] > back[0]]
    # No frame flew on a config shown while the display was gone.
    changes = [r for r in recs if r["type"] == "change"]
    assert not [c for c in changes if gone[0] < c["tb_s"] < back[0]]


def test_lost_duplicated_reordered_delayed_messages_and_a_clock_jump_over_real_sockets():
    faults = Faults(loss=0.1, duplicate=0.2, reorder=0.2, extra_delay_s=0.03, clock_jump_at_s=2.0)
    res = run_realtime(short(2), SimOptions(faults=faults, acquire_timeout_s=None))
    s = res.summary
    assert_safe(s)
    assert s["landed"], s
    assert s["final_error_m"] < 0.08
    relay = s["relay"]
    assert relay["lost"] > 0 and relay["duplicated"] > 0 and relay["reordered"] > 0
    assert s["agents_started"] == 2  # the clock jump restarts the agent 0.5 s ahead
    assert [r for r in res.log.records if r.get("fault") == "display_clock_jump"]


def test_display_that_never_acks_over_real_sockets_holds_the_vehicle(caplog):
    sc = short(3, max_time_s=5.0)
    opt = SimOptions(
        pipeline=PipelineConfig(id_banks=False),
        faults=Faults(never_ack=True),
        acquire_timeout_s=None,
    )
    res = run_realtime(sc, opt)
    s = res.summary
    assert_safe(s)
    assert not s["landed"]
    assert s["relay"]["dropped"] >= 1  # the agent did ack, the relay dropped it
    assert s["marker_changes"] == 0 and s["frames_with_pose"] == 0
    assert res.metrics.frames[-1].p_world_m[2] == pytest.approx(sc.start_height_m, abs=0.1)
    # The run ended on its time limit: frames still in flight were dropped quietly.
    assert not [r for r in caplog.records if r.levelname == "ERROR"], caplog.text[-2000:]


def test_station_server_restart_the_agent_reconnects_and_the_landing_resumes():
    faults = Faults(station_restart_at_s=2.0, station_restart_for_s=1.0)
    res = run_realtime(short(4), SimOptions(faults=faults, acquire_timeout_s=None))
    s = res.summary
    assert_safe(s)
    assert s["landed"], s
    assert s["final_error_m"] < 0.08
    assert s["agents_started"] == 1  # the same agent process, reconnected by itself
    recs = res.log.records
    phases = [r["phase"] for r in recs if r.get("fault") == "station_restart"]
    assert phases == ["server stopped", "server started"]
    t_up = next(r["t_s"] for r in recs if r.get("phase") == "server started")
    assert [r for r in recs if r["type"] == "display_connected" and r["t_s"] >= t_up]
    reshown = [r for r in recs if r["type"] == "reshown"]
    assert reshown and reshown[0]["t_s"] >= t_up
    # The restarted server's display confirmed the re-sent config.
    assert [r for r in recs if r["type"] == "redisplayed" and r["t_s"] >= t_up]
