"""Limits in front of the station's HTTP server: connection caps and request deadlines.

Before a request has shown a token it costs the station memory and a file
descriptor, so unauthenticated clients get little of either:

* at most ``max_connections`` TCP connections in total and
  ``max_per_peer`` from one address; more are closed at once;
* each request's headers must be complete within ``header_timeout_s`` of the
  connection opening (or of the previous response): a slowloris client that
  drips a byte a second is closed;
* an idle keep-alive connection is closed after the same time.

``GuardedTCPSite`` is aiohttp's ``TCPSite`` with its protocol factory wrapped;
``guard_middleware`` tells the guard when a request's headers are in (and
when its handler is done). The WebSocket routes keep their own, stricter
limits (see ``transports.server``).
"""

from __future__ import annotations

import asyncio
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from aiohttp import web


@dataclass(frozen=True)
class GuardLimits:
    max_connections: int = 512
    max_per_peer: int = 64
    header_timeout_s: float = 5.0


class ConnectionGuard:
    """Counts open connections per peer and enforces the header deadline."""

    def __init__(self, limits: GuardLimits | None = None) -> None:
        self.limits = limits or GuardLimits()
        self.per_peer: Counter[str] = Counter()
        self.n_open = 0
        self.n_refused_cap = 0
        self.n_header_timeouts = 0
        self._by_handler: dict[object, _GuardedProtocol] = {}

    def protocol_factory(self, inner_factory: Callable[[], asyncio.Protocol]):
        def factory() -> asyncio.Protocol:
            return _GuardedProtocol(self, inner_factory())

        return factory

    def request_started(self, handler: object) -> None:
        conn = self._by_handler.get(handler)
        if conn is not None:
            conn.in_flight += 1
            conn.disarm()

    def request_finished(self, handler: object) -> None:
        conn = self._by_handler.get(handler)
        if conn is not None:
            conn.in_flight = max(0, conn.in_flight - 1)
            if conn.in_flight == 0:
                conn.arm()


class _GuardedProtocol(asyncio.Protocol):
    """Passes everything to aiohttp's handler; refuses over the caps; closes on deadline."""

    def __init__(self, guard: ConnectionGuard, inner: asyncio.Protocol) -> None:
        self.guard = guard
        self.inner = inner
        self.peer = "?"
        self.in_flight = 0
        self.transport: asyncio.Transport | None = None
        self._admitted = False
        self._timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport) -> None:  # type: ignore[override]
        g = self.guard
        peername = transport.get_extra_info("peername")
        self.peer = str(peername[0]) if isinstance(peername, tuple) and peername else "?"
        self.transport = transport
        if g.n_open >= g.limits.max_connections or g.per_peer[self.peer] >= g.limits.max_per_peer:
            g.n_refused_cap += 1
            transport.abort()  # before any byte is read: costs nothing
            return
        self._admitted = True
        g.n_open += 1
        g.per_peer[self.peer] += 1
        g._by_handler[self.inner] = self
        self.inner.connection_made(transport)
        self.arm()

    def connection_lost(self, exc: BaseException | None) -> None:
        if not self._admitted:
            return
        self._admitted = False
        self.disarm()
        g = self.guard
        g.n_open -= 1
        g.per_peer[self.peer] -= 1
        if g.per_peer[self.peer] <= 0:
            del g.per_peer[self.peer]
        g._by_handler.pop(self.inner, None)
        self.inner.connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        if self._admitted:
            self.inner.data_received(data)

    def eof_received(self) -> bool | None:
        return self.inner.eof_received() if self._admitted else None

    def pause_writing(self) -> None:
        if self._admitted:
            self.inner.pause_writing()

    def resume_writing(self) -> None:
        if self._admitted:
            self.inner.resume_writing()

    def arm(self) -> None:
        self.disarm()
        loop = asyncio.get_running_loop()
        self._timer = loop.call_later(self.guard.limits.header_timeout_s, self._deadline)

    def disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _deadline(self) -> None:
        self._timer = None
        if self.in_flight != 0 or self.transport is None or not self._admitted:
            return
        if self.transport.get_write_buffer_size() > 0:
            self.arm()  # a response is still going out: not idle
            return
        self.guard.n_header_timeouts += 1
        self.transport.abort()


class GuardedTCPSite(web.TCPSite):
    """``web.TCPSite`` whose connections go through ``guard`` first."""

    __slots__ = ("_guard",)

    def __init__(self, runner: web.BaseRunner, *args, guard: ConnectionGuard, **kw) -> None:
        super().__init__(runner, *args, **kw)
        self._guard = guard

    async def start(self) -> None:
        self._runner._reg_site(self)
        server = self._runner.server
        assert server is not None
        loop = asyncio.get_running_loop()
        self._server = await loop.create_server(
            self._guard.protocol_factory(server),
            self._host,
            self._port,
            ssl=self._ssl_context,
            backlog=self._backlog,
            reuse_address=self._reuse_address,
            reuse_port=self._reuse_port,
        )
        self._bound_port = self._server.sockets[0].getsockname()[1]


GUARD_KEY = web.AppKey("dynmarker_connection_guard", ConnectionGuard)


def guard_middleware(guard: ConnectionGuard):
    """Marks each request's headers as in (stopping the deadline) and its end (restarting it)."""

    @web.middleware
    async def middleware(
        request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
    ) -> web.StreamResponse:
        guard.request_started(request.protocol)
        try:
            return await handler(request)
        finally:
            guard.request_finished(request.protocol)

    return middleware
