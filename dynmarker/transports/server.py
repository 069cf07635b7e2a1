"""The station's aiohttp application: the display WebSocket, plus the pages if present.

``make_app(hub)`` builds it; ``start_server(app)`` runs it (port 0 picks a
free port and reports it). Displays connect to ``/ws/display?token=...``.

What every request goes through (see ``transports.access`` and ``guard``):
connection caps and a header deadline at the TCP level, then the Host
allow-list (HTTP 421 for a foreign Host: DNS rebinding). On the display
socket, refusals of a browser-visible kind (token, Origin) are an upgrade
followed by a close frame with a 4xxx code and a reason, because a page can
read those but never an HTTP status. Before its hello is admitted a socket
may send only small frames (``pre_hello_max_bytes``) for a short time
(``pre_auth_timeout_s``), and only so many such sockets may be open per peer
and in total. Binary frames are not part of the protocol: closed with 1003.

If ``dynmarker.transports.web_routes`` exists, its ``add_web_routes(app)``
adds the display and operator pages.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import importlib.util
import os
import ssl
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

from aiohttp import WSMsgType, web

from dynmarker.protocol import close_codes
from dynmarker.protocol.messages import Error, encode_message
from dynmarker.transports.access import AccessPolicy
from dynmarker.transports.display_connection import DisplayConnection, TokenCheck
from dynmarker.transports.display_hub import DisplayHub
from dynmarker.transports.guard import (
    GUARD_KEY,
    ConnectionGuard,
    GuardedTCPSite,
    GuardLimits,
    guard_middleware,
)
from dynmarker.transports.http_auth import ACCESS_KEY, host_check_middleware
from dynmarker.transports.log_limit import PeerLogLimiter

DISPLAY_WS_PATH = "/ws/display"
#: Largest frame a display may send once admitted; bigger ones close the socket with
#: 1009. Nothing a display sends (hello, ack, pong, error) comes near it.
MAX_FRAME_BYTES = 64 * 1024
#: Largest frame before the hello is admitted (a hello is a few hundred bytes).
PRE_HELLO_MAX_BYTES = 4 * 1024
#: WebSocket close codes of RFC 6455 used here.
MESSAGE_TOO_BIG = 1009
UNSUPPORTED_DATA = 1003


@dataclass(frozen=True)
class DisplayLimits:
    """Limits on display sockets that have not been admitted yet (no accepted hello)."""

    pre_hello_max_bytes: int = PRE_HELLO_MAX_BYTES
    pre_auth_timeout_s: float = 5.0
    max_pre_auth_per_peer: int = 16
    max_pre_auth: int = 64


@dataclass
class ServerConfig:
    policy: AccessPolicy
    max_frame_bytes: int = MAX_FRAME_BYTES
    heartbeat_s: float | None = 10.0
    limits: DisplayLimits = field(default_factory=DisplayLimits)
    log_limiter: PeerLogLimiter = field(default_factory=PeerLogLimiter)
    #: display sockets not yet admitted, per peer address
    pre_auth: Counter[str] = field(default_factory=Counter)
    n_refused_pre_auth_cap: int = 0
    n_pre_auth_timeouts: int = 0
    n_binary_refused: int = 0
    n_oversized_pre_hello: int = 0

    @property
    def token(self) -> str | None:
        return self.policy.display_token


HUB_KEY = web.AppKey("dynmarker_hub", DisplayHub)
SERVER_CONFIG_KEY = web.AppKey("dynmarker_server_config", ServerConfig)


def make_app(
    hub: DisplayHub,
    *,
    token: str | None = None,
    operator_token: str | None = None,
    allowed_origins: Iterable[str] | None = None,
    public_hosts: Iterable[str] = (),
    max_frame_bytes: int = MAX_FRAME_BYTES,
    heartbeat_s: float | None = 10.0,
    limits: DisplayLimits | None = None,
    guard_limits: GuardLimits | None = None,
    web_routes: bool = True,
) -> web.Application:
    """The station app. ``token`` None: no token needed (only sensible on loopback).

    ``operator_token``: what the operator routes (camera, detections, QR code)
    need; None means the display token. ``allowed_origins``: browser origins
    allowed besides the station's own pages. ``public_hosts``: names a client
    may use for the station besides the addresses it binds (``--public-host``;
    ``$DYNMARKER_PUBLIC_HOSTS`` adds more).
    """
    policy = AccessPolicy(
        display_token=token,
        operator_token=operator_token,
        allowed_origins=frozenset(allowed_origins or ()),
    )
    policy.allow_hosts(public_hosts)
    policy.allow_hosts(env_public_hosts())
    guard = ConnectionGuard(guard_limits)
    app = web.Application(middlewares=[guard_middleware(guard), host_check_middleware])
    app[HUB_KEY] = hub
    app[ACCESS_KEY] = policy
    app[GUARD_KEY] = guard
    app[SERVER_CONFIG_KEY] = ServerConfig(
        policy, max_frame_bytes, heartbeat_s, limits or DisplayLimits()
    )
    app.router.add_get(DISPLAY_WS_PATH, _display_ws)
    app.on_shutdown.append(_close_displays)
    if web_routes and importlib.util.find_spec("dynmarker.transports.web_routes") is not None:
        module = importlib.import_module("dynmarker.transports.web_routes")
        add = getattr(module, "add_web_routes", None)
        if add is not None:
            add(app)
    return app


def env_public_hosts() -> list[str]:
    """``$DYNMARKER_PUBLIC_HOSTS``: comma-separated names every station command accepts in
    the Host header besides its own addresses (a container's service name, a proxy)."""
    return [h.strip() for h in os.environ.get("DYNMARKER_PUBLIC_HOSTS", "").split(",") if h.strip()]


def bound_hosts(host: str) -> list[str]:
    """The names a client may use for a server bound to ``host`` (every interface for a
    wildcard)."""
    if host in ("0.0.0.0", "::", ""):
        from dynmarker.transports.tls import station_addresses

        return station_addresses(None)
    return [host]


async def start_server(
    app: web.Application,
    host: str = "127.0.0.1",
    port: int = 0,
    *,
    ssl_context: ssl.SSLContext | None = None,
) -> tuple[web.AppRunner, int]:
    """Run ``app`` on host:port; returns the runner (``await runner.cleanup()``) and the port.

    The bound addresses join the app's Host allow-list.
    """
    guard = app.get(GUARD_KEY)
    policy = app.get(ACCESS_KEY)
    if policy is not None:
        policy.allow_hosts(bound_hosts(host))
    # aiohttp's own idle timeout is only the backstop: the guard closes idle connections.
    timeout = 2 * guard.limits.header_timeout_s if guard is not None else 75.0
    runner = web.AppRunner(app, handle_signals=False, keepalive_timeout=timeout)
    await runner.setup()
    if guard is not None:
        site: web.TCPSite = GuardedTCPSite(runner, host, port, ssl_context=ssl_context, guard=guard)
    else:
        site = web.TCPSite(runner, host, port, ssl_context=ssl_context)
    try:
        await site.start()
    except OSError:
        await runner.cleanup()
        raise
    # The runner's public list of bound (host, port, ...) tuples: port 0 becomes the real one.
    bound = runner.addresses
    actual = bound[0][1] if bound else port
    return runner, int(actual)


def display_ws_url(host: str, port: int, token: str | None, *, tls: bool = False) -> str:
    """The URL a headless agent is given."""
    h = f"[{host}]" if ":" in host else host
    query = f"?token={token}" if token else ""
    return f"{'wss' if tls else 'ws'}://{h}:{port}{DISPLAY_WS_PATH}{query}"


def _refusal(request: web.Request, cfg: ServerConfig) -> tuple[int, str, str] | None:
    """(close code, error code, reason) when the request must be refused, else None."""
    origin = request.headers.get("Origin")
    why = cfg.policy.origin_refusal(origin, request.headers.get("Host"))
    if why is not None:
        return (
            close_codes.FORBIDDEN_ORIGIN,
            "unauthorized",
            f"{why} may not open the display socket",
        )
    given = request.query.get("token")
    if given is not None and not cfg.policy.display_token_ok(given):
        return (close_codes.UNAUTHORIZED, "unauthorized", "unauthorized: wrong token in the URL")
    return None


async def _display_ws(request: web.Request) -> web.StreamResponse:
    cfg = request.app[SERVER_CONFIG_KEY]
    hub = request.app[HUB_KEY]
    limits = cfg.limits
    peer = request.remote or "?"
    if (
        cfg.pre_auth[peer] >= limits.max_pre_auth_per_peer
        or sum(cfg.pre_auth.values()) >= limits.max_pre_auth
    ):
        # Before the upgrade, so it costs no WebSocket state; only floods get here.
        cfg.n_refused_pre_auth_cap += 1
        raise web.HTTPServiceUnavailable(text="too many unauthenticated display connections")
    # No permessage-deflate: frames are a few hundred bytes, compressing them only adds latency.
    ws = web.WebSocketResponse(
        max_msg_size=cfg.max_frame_bytes, heartbeat=cfg.heartbeat_s, compress=False
    )
    cfg.pre_auth[peer] += 1
    counted = True

    def admitted() -> None:
        nonlocal counted
        if counted:
            counted = False
            cfg.pre_auth[peer] -= 1
            if cfg.pre_auth[peer] <= 0:
                del cfg.pre_auth[peer]

    try:
        await ws.prepare(request)
        refusal = _refusal(request, cfg)
        if refusal is not None:
            close_code, error_code, reason = refusal
            await ws.send_str(encode_message(Error(code=error_code, message=reason)))
            await ws.close(code=close_code, message=reason.encode("utf-8")[:120])
            return ws
        url_ok = request.query.get("token") is not None  # wrong ones were refused above
        await _serve_display(ws, hub, cfg, TokenCheck(cfg.token, url_ok), peer, admitted)
    finally:
        admitted()  # the socket is gone: it no longer counts against the caps
    return ws


async def _serve_display(ws, hub: DisplayHub, cfg: ServerConfig, check, peer, admitted) -> None:
    async def close(code: int, reason: str) -> None:
        await ws.close(code=code, message=reason.encode("utf-8")[:120])

    conn: DisplayConnection = hub.connect(ws.send_str, close, required_token=None, peer=peer)
    conn.token_check = check
    conn.log_limiter = cfg.log_limiter
    deadline = asyncio.get_running_loop().call_later(
        cfg.limits.pre_auth_timeout_s, _pre_auth_expired, conn, cfg
    )
    try:
        async for msg in ws:
            if msg.type == WSMsgType.TEXT:
                if not conn.admitted and len(msg.data) > cfg.limits.pre_hello_max_bytes:
                    cfg.n_oversized_pre_hello += 1
                    conn.close(
                        MESSAGE_TOO_BIG,
                        f"frame of {len(msg.data)} bytes before hello "
                        f"(limit {cfg.limits.pre_hello_max_bytes})",
                    )
                    continue
                conn.data_received(msg.data)
                if conn.admitted:
                    admitted()
                    deadline.cancel()
            elif msg.type == WSMsgType.BINARY:
                cfg.n_binary_refused += 1
                conn.close(UNSUPPORTED_DATA, "binary frames are not part of the protocol")
            elif msg.type == WSMsgType.ERROR:
                break
    finally:
        deadline.cancel()
        with contextlib.suppress(Exception):
            await hub.disconnect(conn)


def _pre_auth_expired(conn: DisplayConnection, cfg: ServerConfig) -> None:
    if not conn.admitted:
        cfg.n_pre_auth_timeouts += 1
        t = cfg.limits.pre_auth_timeout_s
        conn.close(close_codes.HELLO_TIMEOUT, f"no accepted hello within {t:g} s")


async def _close_displays(app: web.Application) -> None:
    await app[HUB_KEY].aclose()
