"""Issue 15's transport attacks, each against a real station on 127.0.0.1 (port 0).

Every test reproduces one attack and asserts the safe outcome; the numbers
in the names are the issue's items.
"""

from __future__ import annotations

import asyncio
import json
import os
import time

import aiohttp
import pytest
from transport_helpers import SMALL_SCREEN
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from dynmarker.bench.attack_clients import frame_header, http_get, raw_ws_open, read_close_code
from dynmarker.markers.specs import WhyCon
from dynmarker.protocol import session_base
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ProtocolViolation
from dynmarker.protocol.ratelimit import TokenBucket
from dynmarker.protocol.station_session import StationSession, StationTimings
from dynmarker.transports.display_hub import DisplayHub
from dynmarker.transports.guard import GUARD_KEY, GuardLimits
from dynmarker.transports.server import (
    SERVER_CONFIG_KEY,
    DisplayLimits,
    display_ws_url,
    make_app,
    start_server,
)

TOKEN = "display-token-for-tests"


def hello(display_id="raw-1", token=None):
    return DisplaySession(display_id, SMALL_SCREEN, 0.0, token=token).texts_to_send()[0]


async def until_close(ws, timeout=5.0):
    msgs = []
    try:
        while True:
            msgs.append(json.loads(await asyncio.wait_for(ws.recv(), timeout)))
    except ConnectionClosed as exc:
        return msgs, (exc.rcvd.code if exc.rcvd else None), (exc.rcvd.reason if exc.rcvd else "")


@pytest.fixture
async def station():
    """A station with the pages, a token, and its hub; yields (app, hub, port)."""
    runners = []

    async def factory(**kw):
        hub = DisplayHub(timings=kw.pop("timings", StationTimings(ping_interval_s=0.2)))
        kw.setdefault("token", TOKEN)
        app = make_app(hub, **kw)
        runner, port = await start_server(app, "127.0.0.1", 0)
        runners.append(runner)
        return app, hub, port

    yield factory
    for r in runners:
        await r.cleanup()


# --- item 1 and 8: nothing unauthenticated leaks the token or the camera -------------


async def test_1_no_unauthenticated_route_leaks_the_token(station):
    app, _, port = await station()
    from dynmarker.transports.web_routes import set_display_url

    set_display_url(app, f"http://127.0.0.1:{port}/display?token={TOKEN}")
    routes = ["/", "/display", "/qr.svg", "/web/main.js", "/web/operator.js", "/favicon.ico"]
    routes += ["/aruco/DICT_4X4_50.json", "/operator/state.json", "/camera.mjpg", "/nope"]
    for path in routes:
        status, headers, body = await http_get(port, path)
        assert TOKEN not in body.decode("latin-1"), path
        assert all(TOKEN not in v for v in headers.values()), path
        assert "x-display-url" not in headers, path
    assert (await http_get(port, "/qr.svg"))[0] == 401
    status, headers, body = await http_get(port, f"/qr.svg?token={TOKEN}")
    assert status == 200 and headers["x-display-url"].endswith(f"?token={TOKEN}")
    status, _, _ = await http_get(port, "/qr.svg", {"Authorization": f"Bearer {TOKEN}"})
    assert status == 200


async def test_8_operator_routes_need_the_operator_token_and_the_own_origin(station):
    app, _, port = await station(operator_token="op-secret")
    base = f"http://127.0.0.1:{port}"
    for path in ("/operator/state.json", "/camera.mjpg", "/operator/plot.png", "/qr.svg"):
        assert (await http_get(port, path))[0] == 401, path
        # The display token is not the operator's when the station has its own.
        assert (await http_get(port, f"{path}?token={TOKEN}"))[0] == 401, path
    assert (await http_get(port, "/operator/state.json?token=op-secret"))[0] == 200
    status, _, _ = await http_get(
        port, "/operator/state.json?token=op-secret", {"Origin": "http://evil.example"}
    )
    assert status == 403
    async with aiohttp.ClientSession() as http:
        for url, origin, code in [
            (f"{base}/ws/operator", None, 4401),
            (f"{base}/ws/operator?token=guess", None, 4401),
            (f"{base}/ws/operator?token=op-secret", "http://evil.example", 4403),
        ]:
            headers = {"Origin": origin} if origin else {}
            async with http.ws_connect(url, headers=headers) as ws:
                msg = await ws.receive(timeout=5)
                assert msg.type == aiohttp.WSMsgType.CLOSE and msg.data == code, url
        async with http.ws_connect(f"{base}/ws/operator?token=op-secret") as ws:
            assert (await ws.receive_json(timeout=5))["type"] == "snapshot"


# --- item 2: DNS rebinding -------------------------------------------------------------


async def test_2_a_foreign_host_is_refused_on_every_route(station):
    _, hub, port = await station(public_hosts=["station.lan"])
    evil = {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}
    for path in ("/", "/display", f"/qr.svg?token={TOKEN}", f"/operator/state.json?token={TOKEN}"):
        status, _, body = await http_get(port, path, evil)
        assert status == 421 and TOKEN not in body.decode(), path
    status, _, writer = await raw_ws_open(port, f"/ws/display?token={TOKEN}", evil)
    writer.close()
    assert status == 421 and hub.connections == {}
    # The names the station was told about, and loopback names, are fine.
    for host in ("station.lan", "localhost", "127.0.0.1", "[::1]"):
        assert (await http_get(port, "/display", {"Host": f"{host}:{port}"}))[0] == 200, host


async def test_2_origin_must_be_an_allowed_host_on_this_port(station):
    _, _, port = await station()
    url = display_ws_url("127.0.0.1", port, TOKEN)
    for origin in ("http://evil.example", f"http://127.0.0.1:{port + 1}", "null"):
        async with connect(url, origin=origin) as ws:
            _, code, reason = await until_close(ws)
            assert code == 4403 and "forbidden origin" in reason, origin
    for origin in (f"http://127.0.0.1:{port}", f"http://localhost:{port}"):
        async with connect(url, origin=origin) as ws:
            await ws.send(hello(f"own-{origin[7:12]}"))
            assert json.loads(await asyncio.wait_for(ws.recv(), 5))["type"] == "welcome"


# --- item 7: limits before authentication --------------------------------------------


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


async def test_7_memory_stays_bounded_under_4_mib_frames_before_hello(station):
    app, hub, port = await station()
    chunk = b"a" * 65536
    size = 4 * 1024 * 1024
    codes: list = []

    async def one():
        status, reader, writer = await raw_ws_open(port)
        if status != 101:
            codes.append(status)
            writer.close()
            return
        try:
            # The header announces 4 MiB; the station must refuse before reading it all.
            writer.write(frame_header(0x1, size) + chunk)
            await writer.drain()
            code = await read_close_code(reader, 3.0)
            if code is None:  # not refused: send the rest of the frame
                for _ in range(size // len(chunk) - 1):
                    writer.write(chunk)
                    await asyncio.wait_for(writer.drain(), 2.0)
                code = await read_close_code(reader, 3.0)
        except (ConnectionError, TimeoutError):
            code = None
        codes.append(code)
        writer.close()

    rss0 = _rss_mb()
    await asyncio.gather(*(one() for _ in range(100)))
    assert _rss_mb() - rss0 < 60.0
    # 1009 when the close frame is read, None when the station's close reset the socket
    # (unread data makes the kernel send RST), 503 over the pre-auth cap, 0 when the TCP
    # cap closed it before the upgrade. The RSS bound above is what matters.
    assert len(codes) == 100 and set(codes) <= {1009, None, 503, 0}
    assert codes.count(503) + codes.count(0) >= 100 - 16  # the pre-auth cap per peer
    await asyncio.sleep(0.1)
    assert hub.connections == {} and app[SERVER_CONFIG_KEY].pre_auth == {}


async def test_7_pre_auth_sockets_are_capped_per_peer_and_closed_after_the_deadline(station):
    limits = DisplayLimits(pre_auth_timeout_s=0.5, max_pre_auth_per_peer=3, max_pre_auth=10)
    app, hub, port = await station(limits=limits)
    url = display_ws_url("127.0.0.1", port, None)
    held = [await connect(url) for _ in range(3)]
    with pytest.raises(InvalidStatus) as refused:
        await connect(url)
    assert refused.value.response.status_code == 503
    t0 = time.monotonic()
    for ws in held:
        _, code, reason = await until_close(ws)
        assert code == 4408 and "no accepted hello" in reason
    assert time.monotonic() - t0 < 2.0
    # An admitted display no longer counts against the cap and is not timed out.
    async with connect(display_ws_url("127.0.0.1", port, TOKEN)) as ws:
        await ws.send(hello("admitted"))
        assert json.loads(await asyncio.wait_for(ws.recv(), 5))["type"] == "welcome"
        await asyncio.sleep(0.8)
        assert app[SERVER_CONFIG_KEY].pre_auth == {} and len(hub.displays()) == 1
    assert app[SERVER_CONFIG_KEY].n_refused_pre_auth_cap == 1


async def test_7_tcp_connections_are_capped_per_peer(station):
    app, _, port = await station(guard_limits=GuardLimits(max_per_peer=4, header_timeout_s=5))
    conns = [await asyncio.open_connection("127.0.0.1", port) for _ in range(4)]
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    assert await asyncio.wait_for(reader.read(100), 2.0) == b""  # closed at once
    writer.close()
    assert app[GUARD_KEY].n_refused_cap == 1
    for _, w in conns:
        w.close()
    await asyncio.sleep(0.1)
    assert (await http_get(port, "/display"))[0] == 200  # room again


# --- item 11: slowloris, binary frames, wrong token in hello, infinite clock ------------


async def test_11_slowloris_is_closed_after_the_header_timeout(station):
    app, _, port = await station(guard_limits=GuardLimits(header_timeout_s=0.6))
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n".encode())
    t0 = time.monotonic()
    closed_after = None
    for _ in range(40):  # one byte every 0.1 s: never finishes its headers
        try:
            writer.write(b"X")
            await writer.drain()
            if await asyncio.wait_for(reader.read(100), 0.1) == b"":
                closed_after = time.monotonic() - t0
                break
        except TimeoutError:
            continue
        except ConnectionError:
            closed_after = time.monotonic() - t0
            break
    writer.close()
    assert closed_after is not None and 0.5 <= closed_after < 1.5
    assert app[GUARD_KEY].n_header_timeouts == 1
    assert (await http_get(port, "/display"))[0] == 200  # a normal request is unaffected


async def test_11_binary_frames_are_refused_with_1003(station):
    app, hub, port = await station()
    async with connect(display_ws_url("127.0.0.1", port, TOKEN)) as ws:
        await ws.send(hello("binary", token=TOKEN).encode())
        msgs, code, reason = await until_close(ws)
    assert code == 1003 and "binary" in reason and msgs == []
    assert hub.displays() == [] and app[SERVER_CONFIG_KEY].n_binary_refused == 1


async def test_11_a_wrong_token_in_hello_is_refused_even_with_the_right_url_token(station):
    _, hub, port = await station()
    async with connect(display_ws_url("127.0.0.1", port, TOKEN)) as ws:
        await ws.send(hello("mixed", token="not-the-token"))
        msgs, code, reason = await until_close(ws)
    assert code == 4401 and "wrong token in hello" in reason
    assert [m["code"] for m in msgs] == ["unauthorized"] and hub.displays() == []
    async with connect(display_ws_url("127.0.0.1", port, TOKEN)) as ws:  # right in both
        await ws.send(hello("both", token=TOKEN))
        assert json.loads(await asyncio.wait_for(ws.recv(), 5))["type"] == "welcome"


async def _admitted(port, display_id):
    ws = await connect(display_ws_url("127.0.0.1", port, TOKEN))
    await ws.send(hello(display_id))
    assert json.loads(await asyncio.wait_for(ws.recv(), 5))["type"] == "welcome"
    return ws


async def test_11_an_infinite_clock_sample_is_refused_and_the_socket_lives(station):
    _, hub, port = await station()
    ws = await _admitted(port, "clock-evil")
    try:
        ping = json.loads(await asyncio.wait_for(ws.recv(), 5))
        assert ping["type"] == "ping"
        pong = {"version": 1, "type": "pong", "ping_id": ping["ping_id"]}
        pong |= {"t1_station_s": ping["t1_station_s"], "t2_display_s": 1e308, "t3_display_s": 1e308}
        await ws.send(json.dumps(pong))
        await asyncio.sleep(0.2)
        (conn,) = hub.connections.values()
        assert conn.session.is_open and conn.n_internal_errors == 0
        assert conn.session.clock.n_rejected == 1 and conn.session.clock.offset_s is None
    finally:
        await ws.close()


async def test_11_a_displayed_time_that_overflows_is_refused_not_raised(station):
    _, hub, port = await station()
    ws = await _admitted(port, "overflow")
    try:
        cid = None
        while True:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if msg["type"] == "ping":
                # A clock offset of -8e307: finite, but a displayed time near the
                # largest float then maps to +inf in station time.
                pong = {"version": 1, "type": "pong", "ping_id": msg["ping_id"]}
                pong |= {"t1_station_s": msg["t1_station_s"], "t2_display_s": -8e307}
                pong["t3_display_s"] = -8e307
                await ws.send(json.dumps(pong))
                if cid is None:
                    await asyncio.sleep(0.05)
                    cid = hub.show(WhyCon(outer_diameter_mm=40, inner_diameter_mm=20))
            elif msg["type"] == "show":
                ack = {
                    "version": 1,
                    "type": "ack",
                    "seq": msg["seq"],
                    "config_id": msg["config_id"],
                }
                await ws.send(json.dumps(ack | {"stage": "displayed", "t_display_s": 1.7e308}))
            elif msg["type"] == "error":
                assert "not a finite station time" in msg["message"]
                break
        (conn,) = hub.connections.values()
        assert conn.session.is_open and conn.n_internal_errors == 0
        assert list(hub.records) == []
    finally:
        await ws.close()


async def test_11_any_exception_in_the_handler_closes_with_1011_and_a_frame(station):
    _, hub, port = await station()
    async with connect(display_ws_url("127.0.0.1", port, TOKEN)) as ws:
        (conn,) = hub.connections.values()

        def broken(text, now):
            raise RuntimeError("boom")

        conn.session.receive_text = broken
        await ws.send(hello())
        _, code, reason = await until_close(ws)
    assert code == 1011 and "internal error: RuntimeError" in reason
    assert conn.n_internal_errors == 1


# --- item 9: the flood close, and log lines per peer -----------------------------------


def test_9_flood_at_4x_the_rate_is_closed_although_tokens_refill():
    rate = TokenBucket(100.0, 10.0)
    s = StationSession("s1", 0.0, rate_limit=rate)
    bogus = '{"version":1,"type":"bogus"}'
    t = 0.0
    n_sent = 0
    while not s.closing and t < 30.0:
        t += 1.0 / 400.0  # 4x the rate: every 4th message refills a token
        s.receive_text(bogus, t)
        n_sent += 1
    assert s.closing and s.close_code == 4429
    # The budget: FLOOD_STREAK refusals, earning back FLOOD_STREAK per window.
    limit = session_base.FLOOD_STREAK
    assert limit <= s.n_rate_limited <= limit * (1 + t / session_base.FLOOD_WINDOW_S) + 1


async def test_9_a_paced_flood_over_a_real_socket_gets_4429(station):
    _, hub, port = await station(limits=DisplayLimits(pre_auth_timeout_s=30.0))
    hub.rate_per_s, hub.rate_burst = 100.0, 10.0
    # max_queue=None: the error replies must not stop this client from reading the close.
    async with connect(display_ws_url("127.0.0.1", port, None), max_queue=None) as ws:
        t0 = time.monotonic()
        with pytest.raises(ConnectionClosed) as closed:
            while time.monotonic() - t0 < 10.0:
                for _ in range(8):
                    await ws.send('{"version":1,"type":"ping","ping_id":1,"t1_station_s":0}')
                await asyncio.sleep(0.02)  # ~400/s
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4429


async def test_9_violation_log_lines_are_limited_per_peer_with_counts(station):
    _, hub, port = await station()
    q = hub.subscribe()
    n = 400
    async with connect(display_ws_url("127.0.0.1", port, None)) as ws:
        for _ in range(n):
            await ws.send("not json")
        await asyncio.sleep(0.5)  # the per-peer budget earns a line back ...
        await ws.send("not json")  # ... which says how many were left out
        await asyncio.sleep(0.2)
        (conn,) = hub.connections.values()
        assert conn.session.n_violations == n + 1  # every frame is counted
    events = []
    while not q.empty():
        events.append(q.get_nowait().event)
    lines = [e for e in events if isinstance(e, ProtocolViolation)]
    assert 20 <= len(lines) <= 30  # but only a burst of them became log lines
    left_out = [int(e.message.split("(+")[1].split()[0]) for e in lines if "(+" in e.message]
    assert left_out and "more from 127.0.0.1 not logged" in lines[-1].message
    assert len(lines) + sum(left_out) == n + 1


async def test_2_public_hosts_from_the_environment_pass_the_host_check(station, monkeypatch):
    monkeypatch.setenv("DYNMARKER_PUBLIC_HOSTS", "station-camera, ops.lan")
    _, _, port = await station()
    for host, status in (("station-camera", 200), ("ops.lan", 200), ("other", 421)):
        assert (await http_get(port, "/display", {"Host": f"{host}:{port}"}))[0] == status, host
