"""The station's aiohttp application: the display WebSocket, plus the pages if present.

``make_app(hub)`` builds it; ``start_server(app)`` runs it (port 0 picks a
free port and reports it). Displays connect to ``/ws/display?token=...``.
Refusals (token, Origin) are an upgrade followed by a close frame with a
4xxx code and a reason, because a browser page can read those but never an
HTTP status. If ``dynmarker.transports.web_routes`` exists, its
``add_web_routes(app)`` adds the display and operator pages.
"""

from __future__ import annotations

import importlib
import importlib.util
import ssl
from dataclasses import dataclass

from aiohttp import WSMsgType, web

from dynmarker.protocol import close_codes
from dynmarker.protocol.messages import MAX_MESSAGE_BYTES, Error, encode_message
from dynmarker.transports.access import origin_allowed, token_matches
from dynmarker.transports.display_hub import DisplayHub

DISPLAY_WS_PATH = "/ws/display"
#: Frames up to this size are read and refused with a ``too_large`` error (the
#: connection survives); larger ones make aiohttp close the socket with 1009.
MAX_FRAME_BYTES = 16 * MAX_MESSAGE_BYTES


@dataclass(frozen=True)
class ServerConfig:
    token: str | None = None
    allowed_origins: frozenset[str] | None = None
    max_frame_bytes: int = MAX_FRAME_BYTES
    heartbeat_s: float | None = 10.0


HUB_KEY = web.AppKey("dynmarker_hub", DisplayHub)
SERVER_CONFIG_KEY = web.AppKey("dynmarker_server_config", ServerConfig)


def make_app(
    hub: DisplayHub,
    *,
    token: str | None = None,
    allowed_origins: set[str] | frozenset[str] | None = None,
    max_frame_bytes: int = MAX_FRAME_BYTES,
    heartbeat_s: float | None = 10.0,
    web_routes: bool = True,
) -> web.Application:
    """The station app. ``token`` None: no token needed (only sensible on loopback).

    ``allowed_origins``: browser origins allowed besides none at all; None
    means the station's own origin only.
    """
    app = web.Application()
    app[HUB_KEY] = hub
    app[SERVER_CONFIG_KEY] = ServerConfig(
        token,
        None if allowed_origins is None else frozenset(allowed_origins),
        max_frame_bytes,
        heartbeat_s,
    )
    app.router.add_get(DISPLAY_WS_PATH, _display_ws)
    app.on_shutdown.append(_close_displays)
    if web_routes and importlib.util.find_spec("dynmarker.transports.web_routes") is not None:
        module = importlib.import_module("dynmarker.transports.web_routes")
        add = getattr(module, "add_web_routes", None)
        if add is not None:
            add(app)
    return app


async def start_server(
    app: web.Application,
    host: str = "127.0.0.1",
    port: int = 0,
    *,
    ssl_context: ssl.SSLContext | None = None,
) -> tuple[web.AppRunner, int]:
    """Run ``app`` on host:port; returns the runner (``await runner.cleanup()``) and the port."""
    runner = web.AppRunner(app, handle_signals=False)
    await runner.setup()
    site = web.TCPSite(runner, host, port, ssl_context=ssl_context)
    try:
        await site.start()
    except OSError:
        await runner.cleanup()
        raise
    actual = runner.addresses[0][1]
    return runner, int(actual)


def display_ws_url(host: str, port: int, token: str | None, *, tls: bool = False) -> str:
    """The URL a headless agent is given."""
    h = f"[{host}]" if ":" in host else host
    query = f"?token={token}" if token else ""
    return f"{'wss' if tls else 'ws'}://{h}:{port}{DISPLAY_WS_PATH}{query}"


def _refusal(request: web.Request, cfg: ServerConfig) -> tuple[int, str, str] | None:
    """(close code, error code, reason) when the request must be refused, else None."""
    origin = request.headers.get("Origin")
    own = f"{request.scheme}://{request.host}"
    if not origin_allowed(origin, own, cfg.allowed_origins):
        return (
            close_codes.FORBIDDEN_ORIGIN,
            "unauthorized",
            f"forbidden origin: {origin} may not open the display socket (allowed: {own})",
        )
    given = request.query.get("token")
    if cfg.token is not None and given is not None and not token_matches(given, cfg.token):
        return (close_codes.UNAUTHORIZED, "unauthorized", "unauthorized: wrong token in the URL")
    return None


async def _display_ws(request: web.Request) -> web.WebSocketResponse:
    cfg = request.app[SERVER_CONFIG_KEY]
    hub = request.app[HUB_KEY]
    # No permessage-deflate: frames are a few hundred bytes, compressing them only adds latency.
    ws = web.WebSocketResponse(
        max_msg_size=cfg.max_frame_bytes, heartbeat=cfg.heartbeat_s, compress=False
    )
    await ws.prepare(request)
    refusal = _refusal(request, cfg)
    if refusal is not None:
        close_code, error_code, reason = refusal
        await ws.send_str(encode_message(Error(code=error_code, message=reason)))
        await ws.close(code=close_code, message=reason.encode("utf-8")[:120])
        return ws
    url_ok = cfg.token is None or request.query.get("token") is not None

    async def close(code: int, reason: str) -> None:
        await ws.close(code=code, message=reason.encode("utf-8")[:120])

    conn = hub.connect(
        ws.send_str, close, required_token=None if url_ok else cfg.token, peer=request.remote
    )
    try:
        async for msg in ws:
            if msg.type in (WSMsgType.TEXT, WSMsgType.BINARY):
                conn.data_received(msg.data)
            elif msg.type == WSMsgType.ERROR:
                break
    finally:
        await hub.disconnect(conn)
    return ws


async def _close_displays(app: web.Application) -> None:
    await app[HUB_KEY].aclose()
