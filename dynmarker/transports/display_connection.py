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
import logging
from collections.abc import Awaitable, Callable
from typing import Any

from dynmarker.markers.specs import MarkerSpec
from dynmarker.protocol.station_session import StationSession

log = logging.getLogger("dynmarker.station")

SendText = Callable[[str], Awaitable[Any]]
CloseSocket = Callable[[int, str], Awaitable[Any]]
_CLOSE = object()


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

    def data_received(self, text: str | bytes) -> None:
        """Feed one frame; the four steps of every sans-I/O layer."""
        self.session.receive_text(text, self.clock())
        events = self.session.events_received()
        self.flush()
        self._on_events(self, events)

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
        self.session.handle_timer(self.clock())
        events = self.session.events_received()
        self.flush()
        self._on_events(self, events)
