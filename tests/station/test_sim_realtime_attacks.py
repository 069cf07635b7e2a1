"""Issue 15's attacks on the display link during a real-time landing (real agent, real sockets).

Items 3, 5, 6 and 10 are policy (the display-policy core decides what a
disconnect, a forged ack, a small screen or a frozen display mean for the
landing); item 4 is the real-time driver surviving a bad frame.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json

import pytest
from websockets.asyncio.client import connect

from dynmarker.bench.attacks import FLIGHT_MAX_S, RIG, run_attack
from dynmarker.sim.scenarios import scenario
from dynmarker.station.sim_fast import SimOptions
from dynmarker.station.sim_realtime import RealtimeSim


async def test_4_one_tokenless_x_frame_leaves_the_sim_running_to_its_summary():
    sc = dataclasses.replace(scenario("default"), max_time_s=6.0, **RIG)
    sim = RealtimeSim(sc, SimOptions(log_frames=False), print_qr=False)
    run = asyncio.create_task(sim.run())
    for _ in range(500):
        if getattr(sim, "link", None) is not None and sim.link.connected:
            break
        await asyncio.sleep(0.02)
    async with connect(f"ws://127.0.0.1:{sim.link.port}/ws/display") as ws:
        await ws.send("x")
        reply = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
    # The frame is refused with the protocol's error, to that socket only.
    assert reply["type"] == "error" and reply["code"] == "bad_json"
    result = await asyncio.wait_for(run, 30.0)
    assert result.summary["mode"] == "realtime" and "landed" in result.summary
    # A socket that never said hello is nobody's display: the display policy keeps
    # its errors out of the landing's record (before, they killed the event loop).
    assert [r for r in sim.log.of_type("display_error") if r.get("code") == "bad_json"] == []
    assert sim.agent_process.poll() is not None  # the agent was stopped


@pytest.mark.parametrize(
    "attack", ["tokenless_close", "forged_ack_past", "veto_small_screen", "frozen_display"]
)
async def test_policy_attacks_during_a_real_time_landing(attack):
    row = await run_attack(attack)
    assert row["passed"], row["detail"]
    assert row["landed"] and row["unsafe_descents"] == 0 and row["wrong_model_poses"] == 0
    assert row["landing_s"] <= FLIGHT_MAX_S
