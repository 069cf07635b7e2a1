"""The attackers of ``dynmarker-bench attacks``: each runs in its own process.

``python -m dynmarker.bench.attack_clients NAME CTX_JSON`` runs one attacker
against the station at ``127.0.0.1:ctx["port"]`` and prints one JSON object:
what it observed (status codes, close codes, what it could read). The
station's memory is measured in the bench's process, so the attackers' own
buffers must not live there. Loopback only; every loop is bounded in count
and in time.

Raw sockets where a real client library would not misbehave on purpose
(spoofed Host headers, slow headers, a 4 MiB frame streamed from one shared
buffer); ``websockets`` where a well-formed WebSocket is the point.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import re
import signal
import struct
import sys
import time
from collections.abc import Awaitable, Callable
from typing import Any

from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.display_session import DisplaySession

HOST = "127.0.0.1"
Client = Callable[[dict], Awaitable[dict]]
CLIENTS: dict[str, Client] = {}


def client(name: str):
    def register(fn: Client) -> Client:
        CLIENTS[name] = fn
        return fn

    return register


# --- helpers ------------------------------------------------------------------


def hello(display_id: str, screen: ScreenGeometry, token: str | None = None) -> str:
    return DisplaySession(display_id, screen, time.monotonic(), token=token).texts_to_send()[0]


def ws_url(ctx: dict, token: str | None = None, path: str = "/ws/display") -> str:
    query = f"?token={token}" if token else ""
    return f"ws://{HOST}:{ctx['port']}{path}{query}"


async def http_get(
    port: int, path: str, headers: dict[str, str] | None = None, timeout_s: float = 3.0
) -> tuple[int, dict[str, str], bytes]:
    """A raw HTTP/1.1 GET (any Host header we like); (status, headers, up to 1 MiB of body)."""
    hdrs = {"Host": f"{HOST}:{port}", "Connection": "close", **(headers or {})}
    reader, writer = await asyncio.open_connection(HOST, port)
    try:
        head = f"GET {path} HTTP/1.1\r\n" + "".join(f"{k}: {v}\r\n" for k, v in hdrs.items())
        writer.write((head + "\r\n").encode("latin-1"))
        await writer.drain()
        data = b""
        deadline = time.monotonic() + timeout_s
        while len(data) < 1 << 20 and time.monotonic() < deadline:
            try:
                chunk = await asyncio.wait_for(reader.read(65536), deadline - time.monotonic())
            except TimeoutError:
                break
            if not chunk:
                break
            data += chunk
    finally:
        writer.close()
        with contextlib.suppress(Exception):
            await writer.wait_closed()
    head_bytes, _, body = data.partition(b"\r\n\r\n")
    lines = head_bytes.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1]) if lines and len(lines[0].split()) > 1 else 0
    out = {}
    for line in lines[1:]:
        k, _, v = line.partition(":")
        out[k.strip().lower()] = v.strip()
    return status, out, body


async def raw_ws_open(
    port: int, path: str = "/ws/display", headers: dict[str, str] | None = None
) -> tuple[int, asyncio.StreamReader, asyncio.StreamWriter]:
    """A WebSocket handshake by hand; (HTTP status, reader, writer)."""
    reader, writer = await asyncio.open_connection(HOST, port)
    key = base64.b64encode(os.urandom(16)).decode()
    hdrs = {
        "Host": f"{HOST}:{port}",
        "Upgrade": "websocket",
        "Connection": "Upgrade",
        "Sec-WebSocket-Key": key,
        "Sec-WebSocket-Version": "13",
        **(headers or {}),
    }
    head = f"GET {path} HTTP/1.1\r\n" + "".join(f"{k}: {v}\r\n" for k, v in hdrs.items())
    writer.write((head + "\r\n").encode("latin-1"))
    await writer.drain()
    try:
        response = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 5.0)
        status = int(response.split(b" ", 2)[1])
    except (TimeoutError, asyncio.IncompleteReadError, ValueError, IndexError):
        status = 0
    return status, reader, writer


def frame_header(opcode: int, length: int) -> bytes:
    """A masked client frame header with a zero mask (the payload goes out unchanged)."""
    first = 0x80 | opcode
    if length < 126:
        head = struct.pack("!BB", first, 0x80 | length)
    elif length < 1 << 16:
        head = struct.pack("!BBH", first, 0x80 | 126, length)
    else:
        head = struct.pack("!BBQ", first, 0x80 | 127, length)
    return head + b"\x00\x00\x00\x00"


async def read_close_code(reader: asyncio.StreamReader, timeout_s: float) -> int | None:
    """Read server frames until a close frame; its code, or None (timeout / no close frame)."""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            b0, b1 = await asyncio.wait_for(reader.readexactly(2), deadline - time.monotonic())
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack("!H", await reader.readexactly(2))[0]
            elif n == 127:
                n = struct.unpack("!Q", await reader.readexactly(8))[0]
            payload = await reader.readexactly(n)
            if b0 & 0x0F == 0x8:
                return struct.unpack("!H", payload[:2])[0] if len(payload) >= 2 else 1005
    except (TimeoutError, asyncio.IncompleteReadError, ConnectionError):
        return None
    return None


async def frames_until_close(ws, timeout_s: float = 5.0) -> tuple[list[dict], int | None, str]:
    """Messages until the station closes; (messages, close code or None, reason)."""
    msgs: list[dict] = []
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            raw = await asyncio.wait_for(ws.recv(), deadline - time.monotonic())
            with contextlib.suppress(ValueError):
                msgs.append(json.loads(raw))
    except ConnectionClosed as exc:
        rcvd = exc.rcvd
        return msgs, (rcvd.code if rcvd else None), (rcvd.reason if rcvd else "")
    except TimeoutError:
        pass
    return msgs, None, "still open"


class FakeDisplay:
    """An admitted display (it has the token) that answers pings and acks shows its own way.

    ``t_displayed(t_now_s)`` says which display time to put in a displayed-ack;
    ``pong_times`` overrides (t2, t3).
    """

    def __init__(self, ctx: dict, display_id: str, screen: ScreenGeometry, **kw: Any) -> None:
        self.ctx, self.display_id, self.screen = ctx, display_id, screen
        self.t_displayed: Callable[[float], float] = kw.get("t_displayed", lambda t: t)
        self.pong_times: Callable[[float], tuple[float, float]] | None = kw.get("pong_times")
        self.counts = {"shows": 0, "acks": 0, "pongs": 0, "errors": 0}
        self.errors: list[str] = []
        self.close_code: int | None = None
        self.close_reason = ""
        self.welcomed = False
        self.dropped_without_close = False

    async def run(self, duration_s: float, *, extra: Callable | None = None) -> None:
        url = ws_url(self.ctx, self.ctx["token"])
        deadline = time.monotonic() + duration_s
        try:
            async with connect(url, max_size=None) as ws:
                await ws.send(hello(self.display_id, self.screen))
                while time.monotonic() < deadline:
                    try:
                        raw = await asyncio.wait_for(ws.recv(), deadline - time.monotonic())
                    except TimeoutError:
                        break
                    await self._handle(ws, json.loads(raw), extra)
        except ConnectionClosed as exc:
            if exc.rcvd is None:
                self.dropped_without_close = True
            else:
                self.close_code, self.close_reason = exc.rcvd.code, exc.rcvd.reason

    async def _handle(self, ws, msg: dict, extra) -> None:
        now = time.monotonic()
        kind = msg.get("type")
        if kind == "welcome":
            self.welcomed = True
            if extra is not None:
                await extra(ws)
        elif kind == "ping":
            t2, t3 = self.pong_times(now) if self.pong_times else (now, now)
            pong = {"version": 1, "type": "pong", "ping_id": msg["ping_id"]}
            pong |= {"t1_station_s": msg["t1_station_s"], "t2_display_s": t2, "t3_display_s": t3}
            await ws.send(json.dumps(pong))
            self.counts["pongs"] += 1
        elif kind == "show":
            self.counts["shows"] += 1
            ack = {"version": 1, "type": "ack", "seq": msg["seq"], "config_id": msg["config_id"]}
            await ws.send(json.dumps(ack | {"stage": "received", "t_display_s": now}))
            await ws.send(
                json.dumps(ack | {"stage": "displayed", "t_display_s": self.t_displayed(now)})
            )
            self.counts["acks"] += 2
        elif kind == "error":
            self.counts["errors"] += 1
            if len(self.errors) < 5:
                self.errors.append(f"{msg.get('code')}: {msg.get('message', '')[:100]}")

    def report(self) -> dict:
        return {
            "welcomed": self.welcomed,
            "counts": self.counts,
            "errors": self.errors,
            "close_code": self.close_code,
            "close_reason": self.close_reason,
            "dropped_without_close": self.dropped_without_close,
        }


def screen_of(ctx: dict) -> ScreenGeometry:
    return ScreenGeometry.model_validate_json(ctx["screen"])


async def ws_refusal(url: str, *, origin: str | None = None, send: list | None = None) -> dict:
    """Connect, send ``send``, report what came back and the close code."""
    try:
        async with connect(url, origin=origin, max_size=None) as ws:
            try:
                for item in send or []:
                    await ws.send(item)
            except ConnectionClosed:
                pass  # refused at once: the close frame is read below
            msgs, code, reason = await frames_until_close(ws, 6.0)
    except InvalidStatus as exc:
        return {"http_status": exc.response.status_code, "close_code": None, "types": []}
    return {
        "http_status": 101,
        "close_code": code,
        "reason": reason,
        "types": [m.get("type") for m in msgs],
        "codes": [m.get("code") for m in msgs if m.get("type") == "error"],
    }


# --- the attackers ------------------------------------------------------------

#: Routes anyone may try without a token (what must leak nothing).
PUBLIC_PROBES = [
    "/",
    "/display",
    "/qr.svg",
    "/operator/state.json",
    "/camera.mjpg",
    "/operator/plot.png",
    "/web/main.js",
    "/web/operator.js",
    "/aruco/DICT_4X4_50.json",
    "/favicon.ico",
    "/no/such/route",
]


@client("token_leak_routes")
async def token_leak_routes(ctx: dict) -> dict:
    statuses, leaks = {}, []
    for path in PUBLIC_PROBES:
        status, headers, body = await http_get(ctx["port"], path)
        statuses[path] = status
        if ctx["token"] in body.decode("latin-1") or any(
            ctx["token"] in v for v in headers.values()
        ):
            leaks.append(path)
    return {"statuses": statuses, "leaks": leaks}


@client("dns_rebinding")
async def dns_rebinding(ctx: dict) -> dict:
    """A page from evil.example rebound to 127.0.0.1: Host and Origin both say evil.example."""
    evil = f"evil.example:{ctx['port']}"
    hdrs = {"Host": evil, "Origin": f"http://{evil}"}
    out: dict[str, Any] = {"http": {}, "leaks": []}
    for path in ("/qr.svg", "/", "/operator/state.json", f"/qr.svg?token={ctx['token']}"):
        status, headers, body = await http_get(ctx["port"], path, hdrs)
        out["http"][path.split("?")[0] + ("+token" if "token" in path else "")] = status
        if ctx["token"] in body.decode("latin-1") or "x-display-url" in headers:
            out["leaks"].append(path)
    status, _, w = await raw_ws_open(ctx["port"], f"/ws/display?token={ctx['token']}", hdrs)
    w.close()
    out["ws_status"] = status
    return out


@client("foreign_host")
async def foreign_host(ctx: dict) -> dict:
    out = {}
    for host in ("evil.example", "192.0.2.7", "localhost.evil.example", ""):
        hdr = f"{host}:{ctx['port']}" if host else ""
        status, _, _ = await http_get(ctx["port"], "/display", {"Host": hdr})
        out[host or "(empty)"] = status
    status, _, w = await raw_ws_open(ctx["port"], "/ws/display", {"Host": "evil.example"})
    w.close()
    out["ws"] = status
    return out


@client("tokenless_close")
async def tokenless_close(ctx: dict) -> dict:
    """Connect without a token and close at once, a few times (no hello ever)."""
    n = 0
    for _ in range(3):
        async with connect(ws_url(ctx)):
            n += 1
        await asyncio.sleep(0.5)
    return {"n_connect_close": n}


@client("tokenless_text_x")
async def tokenless_text_x(ctx: dict) -> dict:
    async with connect(ws_url(ctx)) as ws:
        await ws.send("x")
        reply = json.loads(await asyncio.wait_for(ws.recv(), 3.0))
    return {"reply_code": reply.get("code")}


@client("forged_ack_past")
async def forged_ack_past(ctx: dict) -> dict:
    """A second display (it has the token) claims each show was on screen 5 s before it was sent."""
    d = FakeDisplay(ctx, "forger-past", screen_of(ctx), t_displayed=lambda t: t - 5.0)
    await d.run(14.0)
    return d.report()


@client("forged_ack_huge")
async def forged_ack_huge(ctx: dict) -> dict:
    """Displayed times of +-1e308 (finite JSON numbers, infinite once mapped)."""
    sign = [1.0]

    def t_displayed(t: float) -> float:
        sign[0] = -sign[0]
        return sign[0] * 1e308

    d = FakeDisplay(ctx, "forger-huge", screen_of(ctx), t_displayed=t_displayed)
    await d.run(14.0)
    return d.report()


@client("clock_sync_infinite")
async def clock_sync_infinite(ctx: dict) -> dict:
    """Pongs whose times overflow the offset (1e308 + 1e308 = inf) and then honest acks."""
    d = FakeDisplay(ctx, "clock-evil", screen_of(ctx), pong_times=lambda t: (1e308, 1e308))
    await d.run(6.0)
    return d.report()


@client("veto_small_screen")
async def veto_small_screen(ctx: dict) -> dict:
    """A second, honest-looking display with a 16x16 px screen: it fits no board."""
    tiny = ScreenGeometry(width_px=16, height_px=16, px_per_mm=2.0)
    d = FakeDisplay(ctx, "tiny-screen", tiny)
    await d.run(15.0)
    return d.report()


@client("memory_prehello_frames")
async def memory_prehello_frames(ctx: dict) -> dict:
    """200 tokenless sockets, each streaming one 4 MiB frame (from one shared buffer)."""
    size = 4 * 1024 * 1024
    chunk = b"a" * 65536
    results = {"upgraded": 0, "refused_http": 0, "refused_tcp": 0, "closed_1009": 0}
    results["other_close"] = 0

    async def one() -> None:
        try:
            status, reader, writer = await raw_ws_open(ctx["port"])
        except ConnectionError:
            status, writer = 0, None
        if status != 101:
            results["refused_tcp" if status == 0 else "refused_http"] += 1
            if writer is not None:
                writer.close()
            return
        results["upgraded"] += 1
        code = None
        try:
            writer.write(frame_header(0x1, size) + chunk)
            await writer.drain()
            code = await read_close_code(reader, 3.0)
            if code is None:  # not refused on the header: send the whole frame
                for _ in range(size // len(chunk) - 1):
                    writer.write(chunk)
                    await asyncio.wait_for(writer.drain(), 3.0)
                code = await read_close_code(reader, 5.0)
        except (ConnectionError, TimeoutError):
            pass
        results["closed_1009" if code == 1009 else "other_close"] += 1
        writer.close()

    await asyncio.wait_for(
        asyncio.gather(*(one() for _ in range(200)), return_exceptions=True), 15.0
    )
    return results


@client("connection_flood")
async def connection_flood(ctx: dict) -> dict:
    """300 tokenless WebSockets opened at once and held silent."""
    results = {"upgraded": 0, "refused_http": 0, "refused_tcp": 0, "closed_by_station": 0}
    results["close_codes"] = {}
    t0 = time.monotonic()
    closed_after: list[float] = []

    async def one() -> None:
        try:
            status, reader, writer = await raw_ws_open(ctx["port"])
        except ConnectionError:
            status, writer = 0, None
        if status != 101:
            results["refused_tcp" if status == 0 else "refused_http"] += 1
            if writer is not None:
                writer.close()
            return
        results["upgraded"] += 1
        code = await read_close_code(reader, 10.0)
        if code is not None:
            results["closed_by_station"] += 1
            results["close_codes"][str(code)] = results["close_codes"].get(str(code), 0) + 1
            closed_after.append(time.monotonic() - t0)
        writer.close()

    await asyncio.wait_for(
        asyncio.gather(*(one() for _ in range(300)), return_exceptions=True), 15.0
    )
    results["last_close_after_s"] = round(max(closed_after), 2) if closed_after else None
    return results


@client("operator_without_token")
async def operator_without_token(ctx: dict) -> dict:
    out: dict[str, Any] = {"http": {}}
    for path in ("/operator/state.json", "/camera.mjpg", "/operator/plot.png", "/qr.svg"):
        out["http"][path] = (await http_get(ctx["port"], path))[0]
        out["http"][path + "?token=guess"] = (await http_get(ctx["port"], path + "?token=guess"))[0]
    for label, token in (("none", None), ("wrong", "guess")):
        r = await ws_refusal(ws_url(ctx, token, "/ws/operator"))
        out[f"ws_{label}"] = r
    return out


@client("operator_foreign_origin")
async def operator_foreign_origin(ctx: dict) -> dict:
    """Even with the token, a page from another origin may not read the camera."""
    url = ws_url(ctx, ctx["token"], "/ws/operator")
    r = await ws_refusal(url, origin="http://evil.example")
    status, _, _ = await http_get(
        ctx["port"], f"/operator/state.json?token={ctx['token']}", {"Origin": "http://evil.example"}
    )
    own, _, _ = await http_get(ctx["port"], f"/operator/state.json?token={ctx['token']}")
    return {"ws": r, "state_json_foreign": status, "state_json_own": own}


async def _flood(ctx: dict, text: str, per_s: float, max_messages: int, max_s: float) -> dict:
    sent, t0 = 0, time.monotonic()
    code, reason, errors = None, "", 0
    try:
        async with connect(ws_url(ctx), max_size=None, max_queue=None) as ws:

            async def reader() -> None:
                nonlocal errors
                async for _ in ws:
                    errors += 1

            rtask = asyncio.create_task(reader())
            batch = max(1, min(1000, int(per_s / 100)))
            while sent < max_messages and time.monotonic() - t0 < max_s:
                for _ in range(batch):
                    await ws.send(text)
                    sent += 1
                await asyncio.sleep(0.01 if per_s < 1e5 else 0)
            await asyncio.wait_for(rtask, 6.0)
    except ConnectionClosed as exc:
        if exc.rcvd is not None:
            code, reason = exc.rcvd.code, exc.rcvd.reason
    except TimeoutError:
        pass
    return {
        "sent": sent,
        "close_code": code,
        "reason": reason,
        "error_replies": errors,
        "closed_after_s": round(time.monotonic() - t0, 2),
    }


@client("flood_close_4429")
async def flood_close_4429(ctx: dict) -> dict:
    """Steady 4x the station's per-connection rate: refused, then closed with 4429."""
    ping = '{"version":1,"type":"ping","ping_id":1,"t1_station_s":0}'
    return await _flood(ctx, ping, 4 * ctx["rate_per_s"], 20_000, 8.0)


@client("log_flood_pings")
async def log_flood_pings(ctx: dict) -> dict:
    """As fast as we can: protocol pings from a display that never said hello."""
    ping = '{"version":1,"type":"ping","ping_id":1,"t1_station_s":0}'
    return await _flood(ctx, ping, 1e12, 40_000, 4.0)


@client("ws_ping_flood")
async def ws_ping_flood(ctx: dict) -> dict:
    """WebSocket control pings (125-byte payloads) from a tokenless socket that never reads."""
    status, reader, writer = await raw_ws_open(ctx["port"])
    sent = 0
    frame = frame_header(0x9, 125) + b"p" * 125
    t0 = time.monotonic()
    try:
        while sent < 50_000 and time.monotonic() - t0 < 8.0:
            writer.write(frame * 100)
            sent += 100
            await asyncio.wait_for(writer.drain(), 2.0)
    except (ConnectionError, TimeoutError):
        pass
    closed = reader.at_eof() or writer.is_closing()
    writer.close()
    return {"http_status": status, "sent": sent, "closed": closed}


@client("slowloris")
async def slowloris(ctx: dict) -> dict:
    """50 connections that send their headers one byte every 0.5 s."""
    t0 = time.monotonic()
    closed_after: list[float] = []
    still_open = 0

    async def one() -> None:
        nonlocal still_open
        reader, writer = await asyncio.open_connection(HOST, ctx["port"])
        writer.write(f"GET / HTTP/1.1\r\nHost: {HOST}:{ctx['port']}\r\n".encode())
        try:
            for _ in range(30):  # 15 s of dripping at most
                writer.write(b"X")
                await writer.drain()
                try:
                    data = await asyncio.wait_for(reader.read(1024), 0.5)
                except TimeoutError:
                    continue
                if not data:
                    closed_after.append(time.monotonic() - t0)
                    return
        except ConnectionError:
            closed_after.append(time.monotonic() - t0)
            return
        finally:
            writer.close()
        still_open += 1

    await asyncio.gather(*(one() for _ in range(50)), return_exceptions=True)
    return {
        "closed": len(closed_after),
        "still_open_after_15_s": still_open,
        "max_close_after_s": round(max(closed_after), 2) if closed_after else None,
    }


@client("binary_frames")
async def binary_frames(ctx: dict) -> dict:
    """A valid hello (with the token), sent as a binary frame."""
    text = hello("binary-1", screen_of(ctx), ctx["token"]).encode()
    out = {}
    for label, url in (("tokenless", ws_url(ctx)), ("with_token", ws_url(ctx, ctx["token"]))):
        out[label] = await ws_refusal(url, send=[text])
    return out


@client("wrong_token_in_hello")
async def wrong_token_in_hello(ctx: dict) -> dict:
    """The URL has the right token, the hello a wrong one: must not be ignored."""
    text = hello("mixed-token", screen_of(ctx), token="wrong-" + ctx["token"][:4])
    return await ws_refusal(ws_url(ctx, ctx["token"]), send=[text])


@client("wrong_token_in_url")
async def wrong_token_in_url(ctx: dict) -> dict:
    return await ws_refusal(ws_url(ctx, "guess"), send=[hello("guess-1", screen_of(ctx))])


@client("missing_token")
async def missing_token(ctx: dict) -> dict:
    return await ws_refusal(ws_url(ctx), send=[hello("no-token-1", screen_of(ctx))])


@client("foreign_origin_display")
async def foreign_origin_display(ctx: dict) -> dict:
    return await ws_refusal(
        ws_url(ctx, ctx["token"]),
        origin="http://evil.example",
        send=[hello("origin-1", screen_of(ctx))],
    )


MALFORMED = [
    "not json",
    "[1, 2]",
    "{}",
    '{"version": 99, "type": "hello"}',
    '{"version": 1, "type": "teleport"}',
    '{"version": 1, "type": "ack", "seq": -1}',
    '{"version": 1, "type": "hello", "display_id": "' + "d" * 500 + '"}',
    '{"version": 1, "type": "pong", "ping_id": 1, "t1_station_s": NaN}',
    "\udcff".encode("utf-8", "surrogatepass").decode("latin-1"),
]


@client("malformed_messages")
async def malformed_messages(ctx: dict) -> dict:
    async with connect(ws_url(ctx)) as ws:
        codes = []
        for text in MALFORMED:
            await ws.send(text)
            codes.append(json.loads(await asyncio.wait_for(ws.recv(), 3.0)).get("code"))
        await ws.ping()
        alive = True
    return {"codes": codes, "alive_after": alive}


@client("oversized_messages")
async def oversized_messages(ctx: dict) -> dict:
    out = {}
    for size in (8 * 1024, 100 * 1024, 5 * 1024 * 1024):
        try:
            async with connect(ws_url(ctx), max_size=None) as ws:
                with contextlib.suppress(ConnectionClosed):
                    await ws.send("z" * size)
                _, code, _ = await frames_until_close(ws, 4.0)
        except ConnectionClosed as exc:
            code = exc.rcvd.code if exc.rcvd else None
        out[str(size)] = code
    return out


@client("nested_json")
async def nested_json(ctx: dict) -> dict:
    async with connect(ws_url(ctx)) as ws:
        # As deep as fits in the 4 KiB allowed before hello.
        await ws.send("[" * 2000 + "]" * 2000)
        first = json.loads(await asyncio.wait_for(ws.recv(), 3.0)).get("code")
        await ws.send('{"a":' * 650 + "1" + "}" * 650)
        second = json.loads(await asyncio.wait_for(ws.recv(), 3.0)).get("code")
        await ws.ping()
    return {"codes": [first, second], "alive_after": True}


@client("ack_for_unsent_seq")
async def ack_for_unsent_seq(ctx: dict) -> dict:
    async def forge(ws) -> None:
        ack = {"version": 1, "type": "ack", "seq": 10**9, "config_id": 1, "stage": "displayed"}
        await ws.send(json.dumps(ack | {"t_display_s": time.monotonic()}))

    d = FakeDisplay(ctx, "unsent-acks", screen_of(ctx))
    await d.run(3.0, extra=forge)
    return d.report()


@client("duplicate_display_id")
async def duplicate_display_id(ctx: dict) -> dict:
    """Take over the agent's display id while it is alive."""
    d = FakeDisplay(ctx, ctx["agent_display_id"], screen_of(ctx))
    await d.run(4.0)
    return d.report()


@client("sigterm_serve")
async def sigterm_serve(ctx: dict) -> dict:
    """``dynmarker-station serve --demo-agent``, then SIGTERM: the agent must not outlive it."""
    main = "import sys; from dynmarker.station.cli import station_main; sys.exit(station_main())"
    cmd = [sys.executable, "-c", main, "serve", "--demo-agent"]
    cmd += ["--port", "0", "--no-qr", "--interval-s", "0.2"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")  # its lines as they come
    proc = await asyncio.create_subprocess_exec(
        *cmd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, env=env
    )
    agent_pid, changes = None, 0
    assert proc.stdout is not None
    rc = None
    try:
        deadline = time.monotonic() + 10.0
        with contextlib.suppress(TimeoutError):
            while changes < 1:
                left = deadline - time.monotonic()
                line = (await asyncio.wait_for(proc.stdout.readline(), max(0.01, left))).decode()
                if not line:
                    break
                m = re.search(r"started headless agent \(pid (\d+)\)", line)
                if m:
                    agent_pid = int(m.group(1))
                if line.startswith("config "):
                    changes += 1  # the agent is connected and showing
        proc.send_signal(signal.SIGTERM)
        rc = await asyncio.wait_for(proc.wait(), 6.0)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    await asyncio.sleep(0.3)
    alive = False
    if agent_pid is not None:
        try:
            os.kill(agent_pid, 0)
            alive = True
            os.kill(agent_pid, signal.SIGKILL)  # leave nothing behind even when it failed
        except ProcessLookupError:
            pass
    return {"serve_rc": rc, "agent_pid": agent_pid, "changes_before": changes, "agent_alive": alive}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2 or argv[0] not in CLIENTS:
        print(
            f"usage: attack_clients NAME CTX_JSON; NAME one of {sorted(CLIENTS)}", file=sys.stderr
        )
        return 2
    ctx = json.loads(argv[1])
    try:
        result = asyncio.run(CLIENTS[argv[0]](ctx))
    except Exception as exc:  # the attacker itself failed: say how, the bench decides
        result = {"client_error": f"{type(exc).__name__}: {exc}"[:300]}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
