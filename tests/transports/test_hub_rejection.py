"""A display that refuses a show: the station learns it at once (issue 19: it waited 10 s)."""

import asyncio
import json
import time

import pytest
from transport_helpers import SMALL_SCREEN
from websockets.asyncio.client import connect

from dynmarker.markers.specs import WhyCon
from dynmarker.transports.display_hub import ShowRejectedError


def hello(display_id="refuser"):
    return json.dumps({"version": 1, "type": "hello", "display_id": display_id,
                       "agent": "headless", "screen": SMALL_SCREEN.model_dump()})  # fmt: skip


async def test_wait_displayed_fails_at_once_when_the_display_refuses(make_station):
    station = await make_station()
    async with connect(station.url()) as ws:
        await ws.send(hello())

        async def display() -> None:  # answers pings, refuses every show as not fitting
            async for text in ws:
                m = json.loads(text)
                if m["type"] == "ping":
                    t = time.monotonic()
                    await ws.send(json.dumps({"version": 1, "type": "pong",
                                              "ping_id": m["ping_id"],
                                              "t1_station_s": m["t1_station_s"],
                                              "t2_display_s": t, "t3_display_s": t}))  # fmt: skip
                elif m["type"] == "show":
                    await ws.send(json.dumps({"version": 1, "type": "error",
                                              "code": "spec_does_not_fit",
                                              "message": "80 x 80 mm needed, 40 x 30 mm here",
                                              "seq": m["seq"]}))  # fmt: skip

        task = asyncio.create_task(display())
        try:
            await station.hub.wait_for_display(5.0)
            config_id = station.hub.show(WhyCon(outer_diameter_mm=40, inner_diameter_mm=20))
            t0 = time.monotonic()
            with pytest.raises(ShowRejectedError) as info:
                await station.hub.wait_displayed(config_id, timeout_s=10.0)
            assert time.monotonic() - t0 < 1.0
            assert info.value.code == "spec_does_not_fit" and info.value.config_id == config_id
            assert "40 x 30 mm" in str(info.value)
            # The show is not retransmitted after the refusal.
            (conn,) = station.hub.connections.values()
            assert conn.session.pending_seqs == ()
        finally:
            task.cancel()
