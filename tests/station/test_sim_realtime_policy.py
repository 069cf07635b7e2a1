"""A real-time landing (real server, real headless agent process) under issue 15's
display-policy attacks: tokenless connect-and-close sockets (item 3) and a second,
admitted display with a 16 x 16 px screen (item 6). Both must change nothing."""

from __future__ import annotations

import asyncio
import contextlib

from websockets.asyncio.client import connect

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.sim.scenarios import scenario
from dynmarker.station.sim_fast import SimOptions
from dynmarker.station.sim_realtime import RealtimeSim
from dynmarker.transports.display_agent import DisplayAgent
from dynmarker.transports.server import display_ws_url

TINY_SCREEN = ScreenGeometry(width_px=16, height_px=16, px_per_mm=4.0)


async def test_realtime_landing_ignores_tokenless_closes_and_a_tiny_second_display():
    sc = (
        scenario("default")
        .sample(0)
        .with_overrides(
            camera="320x240",
            start_height_m=1.1,
            hover_height_m=1.1,
            start_offset_m=0.25,
            max_time_s=30.0,
        )
    )
    sim = RealtimeSim(sc, SimOptions(log_frames=False), print_qr=False)
    run = asyncio.create_task(sim.run())
    tiny = None
    tiny_task = None
    n_bare = 0
    try:
        for _ in range(3000):
            link = getattr(sim, "link", None)
            if link is not None and link.connected:
                break
            await asyncio.sleep(0.01)
        else:
            raise AssertionError("the simulated station never had its display")
        tiny = DisplayAgent(sim.link.agent_url, display_id="tiny", screen=TINY_SCREEN)
        tiny_task = asyncio.create_task(tiny.run())
        bare = display_ws_url(sim.link.host, sim.link.port, None)
        while not run.done():
            with contextlib.suppress(OSError):
                async with connect(bare):
                    n_bare += 1  # open, never say hello, close
            await asyncio.sleep(0.5)
        res = await run
    finally:
        if tiny is not None:
            tiny.stop()
        if tiny_task is not None:
            tiny_task.cancel()
            with contextlib.suppress(BaseException):
                await tiny_task
        if not run.done():
            run.cancel()
            with contextlib.suppress(BaseException):
                await run
    s = res.summary
    assert n_bare >= 5
    assert tiny.n_connections >= 1  # the tiny display was admitted during the landing
    assert s["landed"], s
    assert s["display_disconnects"] == 0  # no tokenless close counted as display down
    assert s["unsafe_descents"] == 0 and s["wrong_model_poses"] == 0
    assert s["marker_changes"] >= 2  # WhyCon, then the board: not vetoed by the tiny screen
    assert s["yaw_error_deg"] < 5.0 and s["final_error_m"] < 0.08
