"""Access control and limits on the display socket, over real sockets."""

import asyncio
import json

import pytest
from transport_helpers import SMALL_SCREEN, spec_for
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.station_session import StationTimings
from dynmarker.transports.display_agent import AgentFatalError
from dynmarker.transports.display_hub import DisplayHub
from dynmarker.transports.server import make_app, start_server


def hello(display_id="raw-1", token=None):
    return DisplaySession(display_id, SMALL_SCREEN, 0.0, token=token).texts_to_send()[0]


async def frames_until_close(ws, timeout=3.0):
    """Every frame until the station closes; returns (messages, close code, reason)."""
    msgs = []
    try:
        while True:
            msgs.append(json.loads(await asyncio.wait_for(ws.recv(), timeout)))
    except ConnectionClosed as exc:
        return msgs, exc.rcvd.code, exc.rcvd.reason


async def test_token_in_url_admits_the_agent(make_station, run_agent):
    station = await make_station(token="s3cret-token")
    await run_agent(station.url())
    info = await station.hub.wait_for_display(5.0)
    assert info.display_id == "headless-1"


async def test_wrong_token_is_refused_with_4401_and_the_agent_stops(make_station, run_agent):
    station = await make_station(token="s3cret-token")
    agent, task = await run_agent(station.url(token="guess"))
    with pytest.raises(AgentFatalError, match="4401.*wrong token"):
        await asyncio.wait_for(task, 5.0)
    assert station.hub.displays() == []


async def test_missing_token_refused_after_hello_unless_the_hello_carries_it(make_station):
    station = await make_station(token="s3cret-token")
    async with connect(station.url(token=None)) as ws:
        await ws.send(hello())
        msgs, code, reason = await frames_until_close(ws)
        assert [m["code"] for m in msgs] == ["unauthorized"] and code == 4401
        assert "token missing" in reason
    async with connect(station.url(token=None)) as ws:
        await ws.send(hello(token="s3cret-token"))
        assert json.loads(await asyncio.wait_for(ws.recv(), 5.0))["type"] == "welcome"


async def test_foreign_origin_refused_with_4403_own_origin_admitted(make_station):
    station = await make_station()
    async with connect(station.url(), origin="http://evil.example") as ws:
        msgs, code, reason = await frames_until_close(ws)
        assert code == 4403 and "forbidden origin" in reason and msgs[0]["type"] == "error"
    own = f"http://127.0.0.1:{station.port}"
    async with connect(station.url(), origin=own) as ws:
        await ws.send(hello())
        assert json.loads(await asyncio.wait_for(ws.recv(), 5.0))["type"] == "welcome"


async def test_listed_origin_admitted(make_station):
    station = await make_station(allowed_origins={"https://ops.lan"})
    async with connect(station.url(), origin="https://ops.lan") as ws:
        await ws.send(hello())
        assert json.loads(await asyncio.wait_for(ws.recv(), 5.0))["type"] == "welcome"


async def test_second_display_with_same_id_refused_first_keeps_control(make_station):
    # Rare pings: the raw first client never answers them, yet must count as alive here.
    station = await make_station(timings=StationTimings(ping_interval_s=30.0))
    async with connect(station.url()) as first:
        await first.send(hello("tablet"))
        assert json.loads(await asyncio.wait_for(first.recv(), 5.0))["type"] == "welcome"
        async with connect(station.url()) as second:
            await second.send(hello("tablet"))
            msgs, code, reason = await frames_until_close(second)
            assert code == 4409 and msgs[0]["code"] == "duplicate_display"
            assert "already connected" in msgs[0]["message"]
        cid = station.hub.show(spec_for(0))
        while True:  # the first display still gets the shows
            m = json.loads(await asyncio.wait_for(first.recv(), 2.0))
            if m["type"] == "show":
                assert m["config_id"] == cid
                break
    # Once the first has gone, the id is free again.
    await asyncio.sleep(0.05)
    async with connect(station.url()) as third:
        await third.send(hello("tablet"))
        assert json.loads(await asyncio.wait_for(third.recv(), 5.0))["type"] == "welcome"


async def test_message_flood_is_rate_limited_and_the_session_survives():
    hub = DisplayHub(rate_per_s=50.0, rate_burst=10.0)
    runner, port = await start_server(make_app(hub, web_routes=False), "127.0.0.1", 0)
    try:
        async with connect(f"ws://127.0.0.1:{port}/ws/display") as ws:
            await ws.send(hello())
            assert json.loads(await asyncio.wait_for(ws.recv(), 5.0))["type"] == "welcome"
            for _ in range(40):
                # A repeated identical hello: harmless (answered with the welcome again).
                # An unsolicited pong is no longer harmless: it is a protocol_violation.
                await ws.send(hello())
            codes = []
            try:
                while True:
                    m = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                    if m["type"] == "error":
                        codes.append(m["code"])
            except TimeoutError:
                pass
            assert codes and set(codes) == {"rate_limited"}
            (conn,) = hub.connections.values()
            assert conn.session.n_rate_limited >= 25 and conn.session.is_open
    finally:
        await runner.cleanup()


async def test_a_display_that_never_reads_does_not_stall_shows_or_other_displays(run_agent):
    hub = DisplayHub(out_queue_max=8)
    runner, port = await start_server(make_app(hub, web_routes=False), "127.0.0.1", 0)
    url = f"ws://127.0.0.1:{port}/ws/display"
    try:
        agent, _ = await run_agent(url, display_id="fast", refresh_hz=0)
        async with connect(url, max_queue=1, close_timeout=0.2) as stuck:
            await stuck.send(hello("stuck"))
            await hub.wait_for_display(5.0, "fast")
            await hub.wait_for_display(5.0, "stuck", synced=False)
            # A burst of shows: show() is synchronous, so it cannot wait on anyone.
            last = None
            for k in range(300):
                last = hub.show(spec_for(k))
            by_id = {c.display_id: c for c in hub.connections.values()}
            assert by_id["stuck"].n_dropped_out > 0  # bounded: extra frames dropped
            rec = await hub.wait_displayed(last, 5.0, display_id="fast")
            assert rec.config_id == last  # the newest show got through (retransmitted)
            assert agent.displayed_log[-1].config_id == last
    finally:
        await runner.cleanup()


async def test_a_flood_that_does_not_slow_down_is_closed_with_4429():
    hub = DisplayHub(rate_per_s=50.0, rate_burst=10.0)
    runner, port = await start_server(make_app(hub, web_routes=False), "127.0.0.1", 0)
    try:
        async with connect(f"ws://127.0.0.1:{port}/ws/display") as ws:
            await ws.send(hello())
            for _ in range(1200):
                await ws.send('{"version":1,"type":"bogus"}')
            msgs, code, reason = await frames_until_close(ws)
            assert code == 4429 and reason.startswith("rate_limited")
            assert "rate_limited" in {m.get("code") for m in msgs}
    finally:
        await runner.cleanup()


async def test_a_silent_controller_is_replaced_by_a_new_connection_with_its_id(make_station):
    station = await make_station()  # pings every 0.2 s: silent for 0.5 s means dead
    async with connect(station.url()) as first:
        await first.send(hello("tablet"))
        assert json.loads(await asyncio.wait_for(first.recv(), 5.0))["type"] == "welcome"
        # The first never answers a ping again (a half-open socket after a Wi-Fi drop).
        await asyncio.sleep(0.8)
        async with connect(station.url()) as second:
            await second.send(hello("tablet"))
            while json.loads(await asyncio.wait_for(second.recv(), 5.0))["type"] != "welcome":
                pass
            _, code, reason = await frames_until_close(first)
            assert code == 4409 and "replaced by a new connection" in reason
            (info,) = station.hub.displays()
            assert info.display_id == "tablet"
