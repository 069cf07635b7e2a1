"""Bad input over real sockets: an error with a reason, and neither side loses its state."""

import asyncio
import json

import numpy as np
import pytest
from aiohttp import web
from transport_helpers import SMALL_SCREEN, spec_for
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from dynmarker.markers.render import render
from dynmarker.markers.specs import WhyCon
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.messages import Show, encode_message, parse_message
from dynmarker.transports.server import start_server

HELLO = DisplaySession("raw-1", SMALL_SCREEN, 0.0).texts_to_send()[0]


async def recv_json(ws, timeout=2.0):
    return json.loads(await asyncio.wait_for(ws.recv(), timeout))


async def recv_type(ws, type_, timeout=2.0):
    while True:
        msg = await recv_json(ws, timeout)
        if msg["type"] == type_:
            return msg


BAD = [
    ("this is not json", "bad_json", "not JSON"),
    ('["a", "list"]', "bad_message", "expected a JSON object"),
    ('{"version": 1, "type": "teleport"}', "unknown_type", "teleport"),
    ('{"version": 7, "type": "hello"}', "unsupported_version", "supported: 1"),
    ('{"version": 1, "type": "ack", "seq": 1}', "bad_message", "stage"),
]
#: What the agent refuses from a station (a display never sends frames this big, so the
#: station closes on them instead: see test_frame_above_hard_limit_closes_with_1009).
BAD_FOR_AGENT = [*BAD, ("x" * 2_000_000, "too_large", "2000000 bytes")]


async def test_station_answers_bad_frames_with_errors_and_keeps_the_session(make_station):
    station = await make_station()
    async with connect(station.url(), max_size=None) as ws:
        for text, code, reason in BAD:
            await ws.send(text)
            err = await recv_type(ws, "error")
            assert err["code"] == code and reason in err["message"], err
        await ws.send(HELLO)  # after all that, the session still opens normally
        welcome = await recv_type(ws, "welcome")
        assert welcome["display_id"] == "raw-1"
        for text, code, _ in BAD[:3]:
            await ws.send(text)
            assert (await recv_type(ws, "error"))["code"] == code
        cid = station.hub.show(spec_for(1))
        show = await recv_type(ws, "show")
        assert show["config_id"] == cid
    assert station.hub.records == type(station.hub.records)()  # no ack: nothing recorded


@pytest.mark.parametrize("before_hello", [True, False])
async def test_frame_above_hard_limit_closes_with_1009(make_station, before_hello):
    station = await make_station()
    async with connect(station.url(), max_size=None) as ws:
        if not before_hello:
            await ws.send(HELLO)
            await recv_type(ws, "welcome")
        # The station may close while the frame is still being sent: either call may fail.
        with pytest.raises(ConnectionClosed):
            await ws.send("y" * (5 * 1024 * 1024))
            while True:
                await recv_json(ws)
        assert ws.close_code == 1009
    await asyncio.sleep(0.05)
    assert station.hub.connections == {}  # the station let go of it


async def test_small_limit_until_hello_then_the_normal_one(make_station):
    station = await make_station()
    async with connect(station.url(), max_size=None) as ws:
        await ws.send('{"version": 1, "type": "hello", "pad": "' + "z" * 5000 + '"}')
        with pytest.raises(ConnectionClosed):
            while True:
                await recv_json(ws)
        assert ws.close_code == 1009 and "before hello" in ws.close_reason
    async with connect(station.url(), max_size=None) as ws:
        await ws.send(HELLO)
        await recv_type(ws, "welcome")
        await ws.send('{"version": 1, "type": "ack", "pad": "' + "z" * 20_000 + '"}')
        err = await recv_type(ws, "error")  # read and refused; the session lives on
        assert err["code"] == "bad_message"


class RawStation:
    """A station that says whatever the test wants, to check the agent's answers."""

    def __init__(self):
        self.ws = None
        self.received: asyncio.Queue = asyncio.Queue()
        self.connected = asyncio.Event()

    async def handler(self, request):
        ws = web.WebSocketResponse(max_msg_size=8 * 1024 * 1024)
        await ws.prepare(request)
        self.ws = ws
        self.connected.set()
        async for msg in ws:
            await self.received.put(json.loads(msg.data))
        return ws

    async def expect(self, type_, timeout=2.0):
        while True:
            msg = await asyncio.wait_for(self.received.get(), timeout)
            if msg["type"] == type_:
                return msg


@pytest.fixture
async def raw_station():
    st = RawStation()
    app = web.Application()
    app.router.add_get("/ws/display", st.handler)
    runner, port = await start_server(app, "127.0.0.1", 0)
    st.url = f"ws://127.0.0.1:{port}/ws/display"
    yield st
    await runner.cleanup()


def show_text(seq, config_id, spec):
    return encode_message(Show(seq=seq, config_id=config_id, spec=spec, t_sent_station_s=1.0))


async def test_agent_answers_bad_frames_and_too_large_spec_keeping_its_screen(
    raw_station, run_agent
):
    agent, task = await run_agent(raw_station.url, refresh_hz=0)
    hello = await raw_station.expect("hello")
    assert hello["display_id"] == "headless-1"
    await raw_station.ws.send_str(
        '{"version":1,"type":"welcome","session_id":"x","display_id":"headless-1"}'
    )
    await raw_station.ws.send_str(show_text(0, 10, spec_for(0)))
    assert (await raw_station.expect("ack"))["stage"] == "received"
    assert (await raw_station.expect("ack"))["stage"] == "displayed"
    before = agent.framebuffer.copy()
    for text, code, _ in BAD_FOR_AGENT:
        await raw_station.ws.send_str(text)
        assert (await raw_station.expect("error"))["code"] == code
    huge = WhyCon(outer_diameter_mm=500, inner_diameter_mm=100)  # screen is 160 x 120 mm
    await raw_station.ws.send_str(show_text(1, 11, huge))
    err = await raw_station.expect("error")
    assert err["code"] == "spec_does_not_fit" and err["seq"] == 1
    assert "160.0 x 120.0 mm" in err["message"]
    assert np.array_equal(agent.framebuffer, before) and not task.done()
    await raw_station.ws.send_str(show_text(2, 12, spec_for(2)))
    ack = await raw_station.expect("ack")
    assert (ack["seq"], ack["stage"]) == (2, "received")
    ack = await raw_station.expect("ack")
    assert (ack["seq"], ack["stage"]) == (2, "displayed")
    assert np.array_equal(agent.framebuffer, render(spec_for(2), SMALL_SCREEN))


async def test_agent_stops_with_a_clear_error_on_incompatible_version(raw_station, run_agent):
    from dynmarker.transports.display_agent import AgentFatalError

    agent, task = await run_agent(raw_station.url, refresh_hz=0)
    await raw_station.expect("hello")
    await raw_station.ws.send_str(
        '{"version":1,"type":"error","code":"unsupported_version",'
        '"message":"protocol version 1 is not supported; supported: 2"}'
    )
    with pytest.raises(AgentFatalError, match="incompatible protocol version.*supported: 2"):
        await asyncio.wait_for(task, 5.0)


async def test_parse_of_what_the_agent_sends_is_valid(raw_station, run_agent):
    await run_agent(raw_station.url, refresh_hz=0)
    hello = await raw_station.expect("hello")
    assert parse_message(json.dumps(hello)).type == "hello"
