"""One display's WebSocket as the station's asyncio layer drives it.

Wraps a sans-I/O ``StationSession``: ``data_received`` feeds it and hands the
events to the hub; a writer task drains a bounded queue to the socket (so
``show`` never awaits a slow display); a timer task calls ``handle_timer``
when ``get_timer`` says. Knows nothing of aiohttp: the server passes in
``send`` and ``close`` coroutines.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
from collections.abc import Awaitable, Callable
from typing import Any

from dynmarker.markers.specs import MarkerSpec
from dynmarker.protocol import close_codes
from dynmarker.protocol.events import DisplayConnected, ProtocolViolation
from dynmarker.protocol.station_session import StationSession
from dynmarker.transports.access import token_matches
from dynmarker.transports.log_limit import PeerLogLimiter

log = logging.getLogger("dynmarker.station")

SendText = Callable[[str], Awaitable[Any]]
CloseSocket = Callable[[int, str], Awaitable[Any]]
_CLOSE = object()
#: WebSocket close code for "the server hit an unexpected condition" (RFC 6455).
INTERNAL_ERROR = 1011


@dataclasses.dataclass(frozen=True)
class TokenCheck:
    """What a hello must show: ``token`` (None: no token needed).

    ``url_ok``: the URL carried the right token already, so a hello without
    one is fine; a hello *with* a token must still carry the right one (a
    wrong token is never ignored).
    """

    token: str | None
    url_ok: bool

    def refusal(self, given: str | None) -> str | None:
        if self.token is None:
            return None
        if given is not None:
            return None if token_matches(given, self.token) else "wrong token in hello"
        return None if self.url_ok else "token missing"


class DisplayConnection:
    """A connected display: its session, bounded outgoing queue, writer task and timer."""

    def __init__(
        self,
        session: StationSession,
        send: SendText,
        close: CloseSocket,
        clock: Callable[[], float],
        on_events: Callable[[DisplayConnection, list], None],
        *,
        out_queue_max: int = 256,
        required_token: str | None = None,
        peer: str | None = None,
    ) -> None:
        self.session = session
        self.clock = clock
        self.required_token = required_token
        self.peer = peer
        self.n_dropped_out = 0
        self.synced = False
        self._send = send
        self._close = close
        self._on_events = on_events
        self._queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=out_queue_max)
        self._close_args: tuple[int, str] | None = None
        self._loop = asyncio.get_running_loop()
        # The session's timer as one loop callback, moved only when its deadline moves.
        self._timer_handle: asyncio.TimerHandle | None = None
        self._timer_deadline: float | None = None
        self._closed = False
        #: Set by the server: the hello's token rule, and the per-peer limit on log lines.
        self.token_check: TokenCheck | None = None
        self.log_limiter: PeerLogLimiter | None = None
        self.n_internal_errors = 0
        self._tasks = [
            asyncio.create_task(self._writer(), name=f"ws-writer-{session.session_id}"),
        ]
        self._schedule_timer()

    @property
    def session_id(self) -> str:
        return self.session.session_id

    @property
    def display_id(self) -> str | None:
        return self.session.display_id

    @property
    def admitted(self) -> bool:
        """The hello was accepted (the session is open)."""
        return self.session.is_open

    def data_received(self, text: str | bytes) -> None:
        """Feed one frame; the four steps of every sans-I/O layer.

        Nothing a peer sends may escape as an exception (that would drop the
        socket without a close frame): an unexpected error closes with 1011.
        """
        try:
            self.session.receive_text(text, self.clock())
            events = self._screen(self.session.events_received())
            self.flush()
            self._on_events(self, events)
        except Exception as exc:
            self._internal_error(exc)

    def _screen(self, events: list) -> list:
        """Refuse a hello with a wrong or missing token; rate-limit violation log lines."""
        out = []
        for ev in events:
            if isinstance(ev, DisplayConnected) and self.token_check is not None:
                why = self.token_check.refusal(ev.token)
                if why is not None:
                    self.session.refuse(
                        "unauthorized",
                        f"{why}: open the URL the station printed (it carries ?token=)",
                        close_codes.UNAUTHORIZED,
                    )
                    continue  # the hub never sees this hello
            if isinstance(ev, ProtocolViolation) and self.log_limiter is not None:
                dropped = self.log_limiter.admit(self.peer, ev.t_s)
                if dropped is None:
                    continue  # counted by the session (n_violations), not logged
                if dropped:
                    ev = dataclasses.replace(
                        ev, message=f"{ev.message} (+{dropped} more from {self.peer} not logged)"
                    )
            out.append(ev)
        return out

    def _internal_error(self, exc: Exception) -> None:
        self.n_internal_errors += 1
        if self.log_limiter is None or self.log_limiter.admit(self.peer, self.clock()) is not None:
            log.error("display %s (%s): internal error: %r", self.session_id, self.peer, exc)
        with contextlib.suppress(Exception):
            self.session.texts_to_send()  # half-made replies are not sent
        self.close(INTERNAL_ERROR, f"internal error: {type(exc).__name__}")

    def show(self, config_id: int, spec: MarkerSpec) -> int:
        """Queue a show now; never waits on the socket. Returns the seq."""
        seq = self.session.show(config_id, spec, self.clock())
        self.flush()
        return seq

    def flush(self) -> None:
        """Move the session's texts into the bounded queue; start closing if it asked to."""
        for text in self.session.texts_to_send():
            try:
                self._queue.put_nowait(text)
            except asyncio.QueueFull:
                # The display is not reading. Dropping is safe: the newest show is
                # retransmitted by the session's timer, pings are periodic.
                self.n_dropped_out += 1
        if self.session.closing and self._close_args is None:
            self.close(self.session.close_code or 1000, self.session.close_reason)
        self._schedule_timer()

    def close(self, code: int, reason: str) -> None:
        """Send what is queued, then close the socket with ``code`` and ``reason``."""
        if self._close_args is not None:
            return
        self._close_args = (code, reason)
        while True:
            try:
                self._queue.put_nowait(_CLOSE)
                return
            except asyncio.QueueFull:
                self._queue.get_nowait()  # the close matters more than a stale frame

    async def aclose(self) -> None:
        """Stop the tasks and the timer (the socket itself is the server's)."""
        if self._timer_handle is not None:
            self._timer_handle.cancel()
            self._timer_handle = None
        self._closed = True
        writer = self._tasks[0]
        if self._close_args is not None and not writer.done():
            # The writer is mid-close: aiohttp's close() ends the reader's loop (which
            # brings us here) and then finishes sending the close frame. Let it.
            await asyncio.wait([writer], timeout=2.0)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def _writer(self) -> None:
        while True:
            item = await self._queue.get()
            if item is _CLOSE:
                assert self._close_args is not None
                try:
                    await self._close(*self._close_args)
                except Exception as exc:  # the socket is gone already
                    log.debug("closing %s failed: %r", self.peer, exc)
                return
            try:
                await self._send(item)
            except (ConnectionError, RuntimeError) as exc:  # the socket went away
                log.debug("send to %s failed: %s", self.peer, exc)
                return

    def _schedule_timer(self) -> None:
        deadline = None if self._closed else self.session.get_timer()
        if deadline == self._timer_deadline:
            return
        if self._timer_handle is not None:
            self._timer_handle.cancel()
            self._timer_handle = None
        self._timer_deadline = deadline
        if deadline is not None:
            # The loop's clock is time.monotonic too, but the hub's clock may differ: use a delay.
            delay = max(0.0, deadline - self.clock())
            self._timer_handle = self._loop.call_later(delay, self._on_timer)

    def _on_timer(self) -> None:
        self._timer_handle = None
        self._timer_deadline = None
        if self._closed:
            return
        try:
            self.session.handle_timer(self.clock())
            events = self._screen(self.session.events_received())
            self.flush()
            self._on_events(self, events)
        except Exception as exc:
            self._internal_error(exc)
