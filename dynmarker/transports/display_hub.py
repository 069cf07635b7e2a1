"""The station's displays on aiohttp: a thin driver of the display-policy core.

Every decision (admission, which display controls, the resend on reconnect,
fitting, which acks count, display down, an overdue change) is
``station.display_policy.DisplayPolicy``'s; this module feeds it the
sockets' events with ``clock()`` (default ``time.monotonic``, seconds), carries
out its actions on the ``DisplayConnection``s, and keeps the asyncio side:
waiters, records, subscriber queues. ``show`` is synchronous and never waits on
a socket, so perception and control are never stalled by a slow display. Each
subscriber queue is bounded (a slow subscriber loses the oldest events, never
blocks the hub); ``subscribe(pipeline_only=True)`` gives only what the policy
reports to the pipeline (the controlling display's events, display down,
overdue changes).
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dynmarker.markers.render import SpecDoesNotFitError
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import MarkerSpec
from dynmarker.protocol import close_codes
from dynmarker.protocol import display_policy as dp
from dynmarker.protocol.events import (
    ClockSynced,
    DisplayConnected,
    DisplayDisconnected,
    ShowDisplayed,
    ShowNotShown,
    ShowRejected,
)
from dynmarker.protocol.ratelimit import TokenBucket
from dynmarker.protocol.station_session import StationSession, StationTimings
from dynmarker.transports.access import token_matches
from dynmarker.transports.display_connection import CloseSocket, DisplayConnection, SendText

log = logging.getLogger("dynmarker.station")


class ShowRejectedError(ValueError):
    """The display refused the show with an ``error`` (e.g. ``spec_does_not_fit``)."""

    def __init__(self, config_id: int, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.config_id = config_id
        self.code = code


#: Per-connection inbound limit. A display sends two acks per show and a pong
#: per ping; 10 000/s is far above any honest display and bounds a flood.
RATE_PER_S = 10_000.0
RATE_BURST = 5_000.0


@dataclass(frozen=True)
class HubEvent:
    """An event of one display's session, or of the policy (see dynmarker.protocol.events).

    ``to_pipeline``: the policy reports it to the pipeline (the controlling
    display's events, its loss, an overdue change); the rest is for logs.
    """

    display_id: str | None
    session_id: str
    event: Any
    to_pipeline: bool = False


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
    #: The display whose screen the station models (display_policy): the others mirror.
    controlling: bool = False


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
        policy: dp.PolicyConfig | None = None,
    ) -> None:
        self.timings = timings or StationTimings()
        self.clock = clock
        self.rate_per_s = rate_per_s
        self.rate_burst = rate_burst
        self.out_queue_max = out_queue_max
        self.event_queue_max = event_queue_max
        self.connections: dict[str, DisplayConnection] = {}
        self.policy = dp.DisplayPolicy(
            policy or dp.PolicyConfig(stale_after_s=2.5 * self.timings.ping_interval_s)
        )
        self.records: deque[ChangeRecord] = deque(maxlen=records_max)
        self.n_events_dropped = 0
        self._specs: dict[int, MarkerSpec] = {}
        self._subscribers: list[tuple[asyncio.Queue[HubEvent], bool]] = []
        self._policy_timer: asyncio.TimerHandle | None = None
        self._policy_deadline: float | None = None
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
        self._feed(conn, dp.SocketOpened(session.session_id))
        return conn

    async def disconnect(self, conn: DisplayConnection) -> None:
        """Forget a socket that closed."""
        if self.connections.pop(conn.session_id, None) is None:
            return
        await conn.aclose()
        reported = self._feed(conn, dp.SocketClosed(conn.session_id))
        if not any(isinstance(e, DisplayDisconnected) for e in reported):
            # Not the controlling display (or never a display): for the logs only.
            gone = DisplayDisconnected(conn.display_id, conn.session_id, self.clock())
            self._publish(conn, gone, to_pipeline=False)
        self._notify()

    async def aclose(
        self, code: int = close_codes.GOING_AWAY, reason: str = "station stops"
    ) -> None:
        """Close every display's socket (on shutdown)."""
        if self._policy_timer is not None:
            self._policy_timer.cancel()
            self._policy_timer = None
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
                        self.policy.is_controlling(s.session_id),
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

    @property
    def current_config(self) -> tuple[int, MarkerSpec] | None:
        """The config a display that (re)connects is sent."""
        return self.policy.current

    def show(
        self, spec: MarkerSpec, config_id: int | None = None, *, display_id: str | None = None
    ) -> int:
        """Show ``spec`` on every admitted display (or only ``display_id``). Returns config_id.

        Never waits. The config becomes ``current_config`` and is re-sent to a
        display that (re)connects later. The controlling display decides the
        fit: if it cannot show the spec, nothing is sent anywhere and
        SpecDoesNotFitError (a ValueError) is raised; a mirror that cannot
        show it gets nothing.
        """
        if config_id is None:
            config_id = self._next_config_id
        self._next_config_id = max(self._next_config_id, config_id + 1)
        self._specs[config_id] = spec
        if len(self._specs) > 4096:
            self._specs.pop(next(iter(self._specs)))
        reported = self._feed(None, dp.ShowRequested(config_id, spec, display_id))
        for ev in reported:
            if isinstance(ev, ShowNotShown):
                raise SpecDoesNotFitError(ev.reason)
        return config_id

    async def wait_displayed(
        self, config_id: int, timeout_s: float = 10.0, display_id: str | None = None
    ) -> ChangeRecord:
        """Wait for the record of ``config_id`` on screen (newest first); TimeoutError otherwise.

        Raises ShowRejectedError at once when the display refuses the show (an
        ``error`` naming its seq, e.g. ``spec_does_not_fit``): nothing will come.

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

    async def wait_until(
        self, predicate: Callable[[], Any], timeout_s: float = 10.0, what: str = "a condition"
    ) -> Any:
        """Wait until ``predicate()`` (re-checked at every display event) is not None.

        ``timeout_s`` may be ``math.inf``. Raises TimeoutError naming ``what``.
        """
        return await self._wait(predicate, timeout_s, what)

    def subscribe(
        self, maxsize: int | None = None, *, pipeline_only: bool = False
    ) -> asyncio.Queue[HubEvent]:
        """A queue of every HubEvent from now on (``pipeline_only``: those the policy
        reports to the pipeline); bounded, the oldest dropped when full."""
        q: asyncio.Queue[HubEvent] = asyncio.Queue(maxsize=maxsize or self.event_queue_max)
        self._subscribers.append((q, pipeline_only))
        return q

    def unsubscribe(self, q: asyncio.Queue[HubEvent]) -> None:
        self._subscribers = [(s, p) for s, p in self._subscribers if s is not q]

    # --- internals: feed the policy, carry out its actions -----------------------

    def _dispatch(self, conn: DisplayConnection, events: list) -> None:
        sid = conn.session_id
        t_heard = conn.session.t_last_received_s  # None, or the last frame's (not a timer's)
        if t_heard is not None:
            self.policy.handle(dp.FrameHeard(sid), t_heard)
        for event in events:
            if isinstance(event, ShowRejected):
                self._reject_waiters(conn, event)
            if isinstance(event, DisplayConnected):
                fed = dp.HelloReceived(sid, event, self._auth_error(conn, event))
            else:
                if isinstance(event, ClockSynced):
                    conn.synced = True
                fed = dp.SessionEvent(sid, event)
            reported = self._feed(conn, fed)
            if not any(e is event for e in reported):
                self._publish(conn, event, to_pipeline=False)
        if events:
            self._notify()

    def _auth_error(self, conn: DisplayConnection, hello: DisplayConnected) -> str | None:
        """The transport's access check on a hello (the URL had no token: the hello must)."""
        if conn.required_token is None or token_matches(hello.token, conn.required_token):
            return None
        why = "token missing" if hello.token is None else "wrong token"
        return f"{why}: open the URL the station printed (it carries ?token=)"

    def _feed(self, conn: DisplayConnection | None, event: object) -> list:
        """Give the policy one event at ``clock()``; carry out its actions. The events
        it reported to the pipeline (published here), in order."""
        self.policy.handle(event, self.clock())
        return self._perform(conn)

    def _perform(self, conn: DisplayConnection | None) -> list:
        reported = []
        for action in self.policy.actions_to_perform():
            if isinstance(action, dp.Report):
                reported.append(action.event)
                self._publish(conn, action.event, to_pipeline=True)
                continue
            if isinstance(action, dp.Log):
                log.warning("display policy: %s", action.message)
                continue
            target = self.connections.get(action.session_id)
            if target is None:
                continue
            s = target.session
            if isinstance(action, dp.Admit):
                s.accept(self.clock())
            elif isinstance(action, dp.SendShow):
                s.show(action.config_id, action.spec, self.clock(), check_fit=False)
            elif isinstance(action, dp.CloseDisplay):
                s.refuse(action.error_code, action.message, action.close_code)
            elif isinstance(action, dp.RecordChange):
                self._record(target, action.event)
            target.flush()
        self._rearm_policy_timer()
        return reported

    def _rearm_policy_timer(self) -> None:
        deadline = self.policy.get_timer()
        if deadline == self._policy_deadline:
            return
        if self._policy_timer is not None:
            self._policy_timer.cancel()
            self._policy_timer = None
        self._policy_deadline = deadline
        if deadline is None:
            return
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:  # no loop yet (the hub was built outside one): next event arms it
            self._policy_deadline = None
            return
        self._policy_timer = loop.call_later(max(0.0, deadline - self.clock()), self._on_timer)

    def _on_timer(self) -> None:
        self._policy_timer = None
        self._policy_deadline = None
        self.policy.handle_timer(self.clock())
        self._perform(None)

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

    def _reject_waiters(self, conn: DisplayConnection, ev: ShowRejected) -> None:
        """The display refused config ``ev.config_id``: its waiters fail now, not at timeout."""
        keys = [(ev.config_id, conn.display_id)]
        if self.policy.is_controlling(conn.session_id):
            keys.append((ev.config_id, None))
        for key in keys:
            for fut in self._displayed_waiters.pop(key, []):
                if not fut.done():
                    fut.set_exception(ShowRejectedError(ev.config_id, ev.code, ev.message))

    def _publish(self, conn: DisplayConnection | None, event: Any, *, to_pipeline: bool) -> None:
        if conn is not None:
            hub_event = HubEvent(conn.display_id, conn.session_id, event, to_pipeline)
        else:
            ctrl = self.policy.controlling_session()
            c = self.connections.get(ctrl) if ctrl is not None else None
            hub_event = HubEvent(
                self.policy.controller_id, c.session_id if c else "", event, to_pipeline
            )
        for q, pipeline_only in self._subscribers:
            if pipeline_only and not to_pipeline:
                continue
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
                await asyncio.wait_for(
                    self._changed.wait(), None if math.isinf(remaining) else remaining
                )
            except TimeoutError:
                pass
