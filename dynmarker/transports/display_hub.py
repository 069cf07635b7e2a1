"""The station's displays: admits them, sends marker changes, collects timed changes.

One ``DisplayHub`` per station, on the station's event loop. ``show`` is
synchronous and never waits on a socket, so perception and control are never
stalled by a slow display. Each connection's events go to bounded subscriber
queues (a slow subscriber loses the oldest events, never blocks the hub).
Station time is ``clock()`` (default ``time.monotonic``), seconds.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dynmarker.markers.render import check_fits
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import MarkerSpec
from dynmarker.protocol import close_codes
from dynmarker.protocol.events import (
    ClockSynced,
    DisplayConnected,
    DisplayDisconnected,
    ShowDisplayed,
)
from dynmarker.protocol.ratelimit import TokenBucket
from dynmarker.protocol.station_session import StationSession, StationTimings
from dynmarker.transports.access import token_matches
from dynmarker.transports.display_connection import CloseSocket, DisplayConnection, SendText

#: Per-connection inbound limit. A display sends two acks per show and a pong
#: per ping; 10 000/s is far above any honest display and bounds a flood.
RATE_PER_S = 10_000.0
RATE_BURST = 5_000.0


@dataclass(frozen=True)
class HubEvent:
    """An event of one display's session (see dynmarker.protocol.events), or DisplayDisconnected."""

    display_id: str | None
    session_id: str
    event: Any


@dataclass(frozen=True)
class DisplayInfo:
    """A connected, admitted display."""

    display_id: str
    session_id: str
    agent: str
    screen: ScreenGeometry
    refresh_hz: float
    clock_offset_s: float | None
    clock_rtt_s: float | None
    clock_samples: int = 0


@dataclass(frozen=True)
class ChangeRecord:
    """One marker change on one display, all times station time (s)."""

    display_id: str
    config_id: int
    seq: int
    spec: MarkerSpec
    t0_s: float
    t_received_s: float | None
    tb_s: float
    tc_s: float
    d_ms_s: float
    d_mu_s: float
    clock_offset_s: float
    clock_rtt_s: float
    retransmits: int


class DisplayHub:
    """Holds the StationSessions of all connected displays."""

    def __init__(
        self,
        *,
        timings: StationTimings | None = None,
        clock: Callable[[], float] = time.monotonic,
        rate_per_s: float = RATE_PER_S,
        rate_burst: float = RATE_BURST,
        out_queue_max: int = 256,
        event_queue_max: int = 4096,
        records_max: int = 100_000,
    ) -> None:
        self.timings = timings or StationTimings()
        self.clock = clock
        self.rate_per_s = rate_per_s
        self.rate_burst = rate_burst
        self.out_queue_max = out_queue_max
        self.event_queue_max = event_queue_max
        self.connections: dict[str, DisplayConnection] = {}
        self.current_config: tuple[int, MarkerSpec] | None = None
        self.records: deque[ChangeRecord] = deque(maxlen=records_max)
        self.n_events_dropped = 0
        self._specs: dict[int, MarkerSpec] = {}
        self._subscribers: list[asyncio.Queue[HubEvent]] = []
        self._next_config_id = 1
        self._session_ids = itertools.count(1)
        self._changed = asyncio.Event()
        # (config_id, display_id or None) -> newest record: wait_displayed without a scan.
        self._latest: dict[tuple[int, str | None], ChangeRecord] = {}
        self._displayed_waiters: dict[tuple[int, str | None], list[asyncio.Future]] = {}

    # --- for the server -----------------------------------------------------

    def connect(
        self,
        send: SendText,
        close: CloseSocket,
        *,
        required_token: str | None = None,
        peer: str | None = None,
    ) -> DisplayConnection:
        """Register a new socket. ``required_token``: the hello must carry it (URL had none)."""
        session = StationSession(
            f"s{next(self._session_ids)}",
            self.clock(),
            timings=self.timings,
            auto_accept=False,
            rate_limit=TokenBucket(self.rate_per_s, self.rate_burst),
        )
        conn = DisplayConnection(
            session,
            send,
            close,
            self.clock,
            self._dispatch,
            out_queue_max=self.out_queue_max,
            required_token=required_token,
            peer=peer,
        )
        self.connections[session.session_id] = conn
        return conn

    async def disconnect(self, conn: DisplayConnection) -> None:
        """Forget a socket that closed."""
        if self.connections.pop(conn.session_id, None) is None:
            return
        await conn.aclose()
        self._publish(
            conn,
            DisplayDisconnected(conn.display_id, conn.session_id, self.clock()),
        )
        self._notify()

    async def aclose(
        self, code: int = close_codes.GOING_AWAY, reason: str = "station stops"
    ) -> None:
        """Close every display's socket (on shutdown)."""
        for conn in list(self.connections.values()):
            conn.close(code, reason)
        await asyncio.sleep(0)

    # --- for the station ------------------------------------------------------

    def displays(self) -> list[DisplayInfo]:
        """The admitted (controlling) displays."""
        out = []
        for conn in self.connections.values():
            s = conn.session
            if s.is_open and s.hello is not None:
                out.append(
                    DisplayInfo(
                        s.hello.display_id,
                        s.session_id,
                        s.hello.agent,
                        s.hello.screen,
                        s.hello.refresh_hz,
                        s.clock.offset_s,
                        s.clock.rtt_s,
                        s.clock.n_samples,
                    )
                )
        return out

    async def wait_for_display(
        self,
        timeout_s: float = 10.0,
        display_id: str | None = None,
        *,
        synced: bool = True,
        min_clock_samples: int = 3,
    ) -> DisplayInfo:
        """Wait until a display (``display_id`` or any) is admitted and, by default, clock-synced.

        Synced means ``min_clock_samples`` pongs are in (the first ping burst
        takes ~60 ms): the very first sample of a display that is still
        starting up can be slow, and its rtt / 2 bounds the error of every tb.
        Raises TimeoutError saying what was missing.
        """
        need = max(1, min_clock_samples)

        def ready() -> DisplayInfo | None:
            for info in self.displays():
                if display_id is not None and info.display_id != display_id:
                    continue
                if not synced or info.clock_samples >= need:
                    return info
            return None

        return await self._wait(ready, timeout_s, f"display {display_id or '(any)'} connected")

    def show(
        self, spec: MarkerSpec, config_id: int | None = None, *, display_id: str | None = None
    ) -> int:
        """Show ``spec`` on every admitted display (or only ``display_id``). Returns config_id.

        Never waits. The config becomes ``current_config`` and is re-sent to a
        display that (re)connects later. Raises SpecDoesNotFitError (a
        ValueError) before sending anything when a display cannot show it.
        """
        targets = [
            c
            for c in self.connections.values()
            if c.session.is_open and (display_id is None or c.display_id == display_id)
        ]
        for conn in targets:
            assert conn.session.hello is not None
            check_fits(spec, conn.session.hello.screen)
        if config_id is None:
            config_id = self._next_config_id
        self._next_config_id = max(self._next_config_id, config_id + 1)
        self._specs[config_id] = spec
        if len(self._specs) > 4096:
            self._specs.pop(next(iter(self._specs)))
        self.current_config = (config_id, spec)
        for conn in targets:
            conn.show(config_id, spec)
        return config_id

    async def wait_displayed(
        self, config_id: int, timeout_s: float = 10.0, display_id: str | None = None
    ) -> ChangeRecord:
        """Wait for the record of ``config_id`` on screen (newest first); TimeoutError otherwise.

        Config ids allocated by ``show`` are unique; with ids of your own, a
        repeated id may return the record of its earlier showing.
        """
        rec = self._latest.get((config_id, display_id))
        if rec is not None:
            return rec
        fut: asyncio.Future[ChangeRecord] = asyncio.get_running_loop().create_future()
        key = (config_id, display_id)
        self._displayed_waiters.setdefault(key, []).append(fut)
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            raise TimeoutError(
                f"timed out after {timeout_s:g} s waiting for config {config_id} displayed"
            ) from None
        finally:
            waiters = self._displayed_waiters.get(key)
            if waiters is not None and fut in waiters:
                waiters.remove(fut)
                if not waiters:
                    del self._displayed_waiters[key]

    def subscribe(self, maxsize: int | None = None) -> asyncio.Queue[HubEvent]:
        """A queue of every HubEvent from now on; bounded, the oldest dropped when full."""
        q: asyncio.Queue[HubEvent] = asyncio.Queue(maxsize=maxsize or self.event_queue_max)
        self._subscribers.append(q)
        return q

    def unsubscribe(self, q: asyncio.Queue[HubEvent]) -> None:
        if q in self._subscribers:
            self._subscribers.remove(q)

    # --- internals ------------------------------------------------------------

    def _dispatch(self, conn: DisplayConnection, events: list) -> None:
        for event in events:
            if isinstance(event, DisplayConnected):
                self._admit(conn, event)
            elif isinstance(event, ShowDisplayed):
                self._record(conn, event)
            elif isinstance(event, ClockSynced):
                conn.synced = True
            self._publish(conn, event)
        if events:
            self._notify()

    def _admit(self, conn: DisplayConnection, hello: DisplayConnected) -> None:
        s = conn.session
        if conn.required_token is not None and not token_matches(hello.token, conn.required_token):
            why = "token missing" if hello.token is None else "wrong token"
            s.refuse(
                "unauthorized",
                f"{why}: open the URL the station printed (it carries ?token=)",
                close_codes.UNAUTHORIZED,
            )
        elif self._controller_alive(conn, hello.display_id):
            s.refuse(
                "duplicate_display",
                f"display id {hello.display_id!r} is already connected and controlling; "
                "close it first or use another --display-id",
                close_codes.DUPLICATE_DISPLAY,
            )
        else:
            s.accept(self.clock())
            if self.current_config is not None:
                config_id, spec = self.current_config
                try:
                    s.show(config_id, spec, self.clock())
                except ValueError:
                    pass  # does not fit this screen: the next show will say so to the caller
        conn.flush()

    def _controller_alive(self, newcomer: DisplayConnection, display_id: str) -> bool:
        """Is another live connection controlling ``display_id``? Closes a silent one.

        A display that lost its Wi-Fi comes back on a new connection while the
        old one may linger half-open until the heartbeat notices. The old one
        answers pings every ``ping_interval_s``; silent for 2.5 of them, it is
        dead, and the newcomer (which passed the same access checks) takes over.
        """
        now = self.clock()
        stale_after_s = 2.5 * self.timings.ping_interval_s
        for c in list(self.connections.values()):
            if c is newcomer or not c.session.is_open or c.display_id != display_id:
                continue
            last = c.session.t_last_received_s
            if last is not None and now - last > stale_after_s:
                c.session.refuse(
                    "duplicate_display",
                    f"silent for {now - last:.1f} s, replaced by a new connection",
                    close_codes.DUPLICATE_DISPLAY,
                )
                c.flush()
                continue
            return True
        return False

    def _record(self, conn: DisplayConnection, ev: ShowDisplayed) -> None:
        spec = self._specs.get(ev.config_id)
        if spec is None or conn.display_id is None:
            return
        self.records.append(
            ChangeRecord(
                conn.display_id,
                ev.config_id,
                ev.seq,
                spec,
                ev.t0_s,
                ev.t_received_s,
                ev.tb_s,
                ev.tc_s,
                ev.d_ms_s,
                ev.d_mu_s,
                ev.clock_offset_s,
                ev.clock_rtt_s,
                ev.retransmits,
            )
        )
        record = self.records[-1]
        for key in ((ev.config_id, None), (ev.config_id, conn.display_id)):
            self._latest.pop(key, None)  # re-insert: the dict's order is the eviction order
            self._latest[key] = record
        while len(self._latest) > 2 * (self.records.maxlen or 100_000):
            self._latest.pop(next(iter(self._latest)))
        for key in ((ev.config_id, None), (ev.config_id, conn.display_id)):
            for fut in self._displayed_waiters.pop(key, []):
                if not fut.done():
                    fut.set_result(record)

    def _publish(self, conn: DisplayConnection, event: Any) -> None:
        hub_event = HubEvent(conn.display_id, conn.session_id, event)
        for q in self._subscribers:
            if q.full():
                q.get_nowait()
                self.n_events_dropped += 1
            q.put_nowait(hub_event)

    def _notify(self) -> None:
        changed, self._changed = self._changed, asyncio.Event()
        changed.set()

    async def _wait(self, predicate: Callable[[], Any], timeout_s: float, what: str) -> Any:
        deadline = self.clock() + timeout_s
        while True:
            result = predicate()
            if result is not None:
                return result
            remaining = deadline - self.clock()
            if remaining <= 0:
                raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
            try:
                await asyncio.wait_for(self._changed.wait(), remaining)
            except TimeoutError:
                pass
