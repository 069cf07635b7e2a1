"""A text frame that is not UTF-8: the WebSocket layer fails the connection with 1007.

PROTOCOL.md section 1: it never reaches the protocol (no bad_json). Checked on both
sides with real sockets: the station (aiohttp) and the headless agent (websockets).
"""

import asyncio
import contextlib

from aiohttp import WSMsgType, web
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from dynmarker.transports.display_agent import DisplayAgent


async def test_the_station_closes_a_non_utf8_text_frame_with_1007(make_station):
    station = await make_station()
    async with connect(station.url()) as ws:
        await ws.send(b'{"version":1,"type":"hello","display_id":"\xff"}', text=True)
        try:
            while True:
                text = await asyncio.wait_for(ws.recv(), 5.0)
                assert '"bad_json"' not in text
        except ConnectionClosed as exc:
            assert exc.rcvd is not None and exc.rcvd.code == 1007


async def test_the_agent_closes_a_non_utf8_text_frame_with_1007():
    closes: asyncio.Queue = asyncio.Queue()

    async def handler(request):
        ws = web.WebSocketResponse()
        await ws.prepare(request)
        msg = await ws.receive()
        assert msg.type == WSMsgType.TEXT and '"hello"' in msg.data
        await ws.send_frame(b'{"version":1,"type":"ping","ping_id":1,"t1_station_s":\xff}',
                            WSMsgType.TEXT)  # fmt: skip
        async for _ in ws:
            pass
        closes.put_nowait(ws.close_code)
        return ws

    app = web.Application()
    app.router.add_get("/ws/display", handler)
    runner = web.AppRunner(app)
    await runner.setup()
    await web.TCPSite(runner, "127.0.0.1", 0).start()
    port = runner.addresses[0][1]
    agent = DisplayAgent(f"ws://127.0.0.1:{port}/ws/display", reconnect=False)
    task = asyncio.create_task(agent.run())
    try:
        assert await asyncio.wait_for(closes.get(), 10.0) == 1007
    finally:
        agent.stop()
        with contextlib.suppress(BaseException):
            await asyncio.wait_for(task, 5.0)
        await runner.cleanup()
