"""Lost, duplicated, delayed and reordered frames between the real agent and the real station."""

import asyncio
import contextlib
import random

import numpy as np
from transport_helpers import SMALL_SCREEN, spec_for
from websockets.asyncio.client import connect
from websockets.asyncio.server import serve

from dynmarker.markers.render import render
from dynmarker.protocol.station_session import StationTimings
from dynmarker.transports.display_hub import DisplayHub
from dynmarker.transports.server import display_ws_url, make_app, start_server


class FaultyRelay:
    """Forwards each frame with probability of loss, duplication and a random delay."""

    def __init__(self, upstream_url, seed, loss=0.12, dup=0.12, delay_p=0.3, max_delay_s=0.03):
        self.upstream_url = upstream_url
        self.rng = random.Random(seed)
        self.loss, self.dup, self.delay_p, self.max_delay_s = loss, dup, delay_p, max_delay_s
        self.counts = {"lost": 0, "duplicated": 0, "delayed": 0, "forwarded": 0}
        self._tasks = set()

    async def handler(self, client):
        async with connect(self.upstream_url) as upstream:
            a = asyncio.create_task(self._pump(client, upstream))
            b = asyncio.create_task(self._pump(upstream, client))
            await asyncio.wait([a, b], return_when=asyncio.FIRST_COMPLETED)
            for t in (a, b):
                t.cancel()

    async def _pump(self, src, dst):
        with contextlib.suppress(Exception):
            async for msg in src:
                r = self.rng.random()
                if r < self.loss:
                    self.counts["lost"] += 1
                    continue
                copies = 2 if self.rng.random() < self.dup else 1
                self.counts["duplicated"] += copies - 1
                for _ in range(copies):
                    if self.rng.random() < self.delay_p:
                        self.counts["delayed"] += 1
                        delay = self.rng.random() * self.max_delay_s
                        task = asyncio.create_task(self._later(dst, msg, delay))
                        self._tasks.add(task)
                        task.add_done_callback(self._tasks.discard)
                    else:
                        self.counts["forwarded"] += 1
                        await dst.send(msg)

    @staticmethod
    async def _later(dst, msg, delay):
        await asyncio.sleep(delay)
        with contextlib.suppress(Exception):
            await dst.send(msg)


async def test_every_config_displayed_and_timed_through_a_faulty_relay(run_agent):
    timings = StationTimings(
        retransmit_timeout_s=0.05, display_timeout_s=0.1, ping_interval_s=0.1, ping_burst=8
    )
    hub = DisplayHub(timings=timings)
    runner, port = await start_server(make_app(hub, web_routes=False), "127.0.0.1", 0)
    relay = FaultyRelay(display_ws_url("127.0.0.1", port, None), seed=7)
    async with serve(relay.handler, "127.0.0.1", 0) as relay_server:
        relay_port = relay_server.sockets[0].getsockname()[1]
        agent, _ = await run_agent(
            f"ws://127.0.0.1:{relay_port}/",
            refresh_hz=0,
            clock_offset_s=0.05,
            delays=lambda: iter([0.05] * 1000),
        )
        try:
            await hub.wait_for_display(10.0)
            records = []
            for k in range(40):
                cid = hub.show(spec_for(k))
                records.append(await hub.wait_displayed(cid, 10.0))
                assert np.array_equal(agent.framebuffer, render(spec_for(k), SMALL_SCREEN))
        finally:
            await runner.cleanup()
    assert [r.config_id for r in records] == list(range(1, 41))
    # Every change is timed consistently: tb within the clock error bound of [t0, tc].
    for r in records:
        assert r.t0_s - r.clock_rtt_s / 2 - 1e-4 <= r.tb_s <= r.tc_s + r.clock_rtt_s / 2 + 1e-4
        assert abs(r.clock_offset_s - 0.05) <= r.clock_rtt_s / 2 + 1e-4
    assert sum(r.retransmits for r in records) > 0
    assert relay.counts["lost"] > 0 and relay.counts["duplicated"] > 0
    assert relay.counts["delayed"] > 0
