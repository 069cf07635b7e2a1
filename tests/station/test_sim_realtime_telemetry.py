"""The real-time driver's telemetry hook on the real clock (no display needed): the
autopilot's stream reaches the pipeline's tracker, whose clock is mapped by TIMESYNC."""

from __future__ import annotations

import asyncio
import contextlib

from dynmarker.sim.scenarios import scenario
from dynmarker.station.sim_fast import SimOptions
from dynmarker.station.sim_realtime import RealtimeSim


async def test_realtime_physics_feeds_attitude_and_timesync():
    sim = RealtimeSim(scenario("default"), SimOptions(log_frames=False))
    try:
        sim._t0 = sim.now()
        task = asyncio.create_task(sim._physics())
        await asyncio.sleep(1.2)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        # Let the pipeline's thread take what was handed to it.
        await asyncio.get_running_loop().run_in_executor(sim._pipe_pool, lambda: None)
        att = sim.pipeline.attitude
        assert 30 <= att.n_samples <= 62  # 50 Hz over ~1 s (a loaded machine may lag)
        assert att.clock.source == "timesync" and att.clock.n_timesync_answers >= 3
        true_offset = sim.telemetry.autopilot_time_s(sim.now()) - sim.now()
        assert abs(att.clock.offset_s - true_offset) < 0.02
        got = att.lookup(sim._t0 + 0.5)
        assert got.status == "ok"
        # The height report (DISTANCE_SENSOR at 20 Hz) on the same link, same clock.
        h = sim.pipeline.height
        assert 12 <= h.n_samples <= 26 and h.n_invalid == 0
        z_true = sim.vehicle.state.p_world_m[2]
        look = h.lookup(sim._t0 + 0.5)
        assert look.status == "ok" and abs(look.range_m - z_true) < 0.1
        height_m, status = sim.pipeline.reported_height_m(sim._t0 + 0.5)
        assert status == "ok" and abs(height_m - (z_true + 0.06)) < 0.1  # the camera's
        # The summary's station blocks, as the fast mode gives them.
        extra = sim._station_extra()
        assert extra["search"] == {"configured": False}
        assert extra["beacon"]["height_reports"] == h.n_samples
        assert extra["beacon"]["fixes_flown"] == 0
    finally:
        sim._render_pool.shutdown(wait=True)
        sim._pipe_pool.shutdown(wait=True)
        sim.log.close()
