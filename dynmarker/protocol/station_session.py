"""Station side of one display connection, sans-I/O.

What must live here: every rule about which display message is acceptable
when, and the bookkeeping that turns acks into timed marker changes. The
rules are the ``_TRANSITIONS`` table; everything not in it is refused with
an ``error`` text and leaves the state unchanged.

Reliability: shows are idempotent by ``seq``. Only the newest unacknowledged
show is retransmitted (the display ignores anything older than what it has,
so resending older ones is useless); its timeout doubles up to a maximum.
When a show is displayed, every older show still pending is superseded.
Times from the display are mapped into station time with the min-RTT clock
estimate; events that need the mapping wait until the first pong.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from dataclasses import dataclass
from enum import Enum, auto

from dynmarker.markers.render import check_fits
from dynmarker.markers.specs import MarkerSpec
from dynmarker.protocol import close_codes
from dynmarker.protocol.clock import ClockOffsetEstimator, DelayStats
from dynmarker.protocol.events import (
    ClockSynced,
    DisplayConnected,
    ErrorReceived,
    ShowDisplayed,
    ShowReceived,
    ShowRejected,
    ShowSuperseded,
)
from dynmarker.protocol.messages import (
    Ack,
    Error,
    Hello,
    Ping,
    Pong,
    ProtocolError,
    Show,
    Welcome,
    encode_message,
)
from dynmarker.protocol.ratelimit import TokenBucket
from dynmarker.protocol.session_base import SessionBase


class StationState(Enum):
    AWAITING_HELLO = auto()
    AWAITING_ADMIT = auto()  # hello seen, the host has not accepted/refused yet
    OPEN = auto()
    CLOSED = auto()


@dataclass(frozen=True)
class StationTimings:
    """Timer settings, s. Defaults suit Wi-Fi displays; the simulator may shorten them."""

    retransmit_timeout_s: float = 0.25
    max_retransmit_timeout_s: float = 2.0
    #: after the received-ack, how long to wait for the displayed-ack before resending
    display_timeout_s: float = 0.5
    ping_interval_s: float = 1.0
    #: pings right after the hello, closer together, so the clock syncs fast
    ping_burst: int = 5
    ping_burst_interval_s: float = 0.02
    hello_timeout_s: float = 10.0
    #: No pong at all this long after the welcome: the display does not answer pings
    #: (mandatory: without a clock no tb can be mapped), so it is closed, not kept silent.
    first_pong_timeout_s: float = 5.0
    clock_window: int = 16


@dataclass
class _PendingShow:
    seq: int
    config_id: int
    spec: MarkerSpec
    t0_s: float
    text: str
    rto_s: float
    deadline_s: float
    retransmits: int = 0
    t_received_display_s: float | None = None


def _screen_text(screen) -> str:
    return f"{screen.width_px}x{screen.height_px} px at {screen.px_per_mm:g} px/mm"


_MAX_PENDING = 256
_MAX_OUTSTANDING_PINGS = 32


class StationSession(SessionBase):
    """One display as the station sees it. Feed it texts with ``now`` (station time, s)."""

    _TRANSITIONS = {
        (StationState.AWAITING_HELLO, "hello"): "_on_hello",
        (StationState.OPEN, "hello"): "_on_repeated_hello",
        (StationState.OPEN, "ack"): "_on_ack",
        (StationState.OPEN, "pong"): "_on_pong",
        (StationState.AWAITING_HELLO, "error"): "_on_error",
        (StationState.AWAITING_ADMIT, "error"): "_on_error",
        (StationState.OPEN, "error"): "_on_error",
    }

    def __init__(
        self,
        session_id: str,
        now: float,
        *,
        timings: StationTimings | None = None,
        auto_accept: bool = True,
        rate_limit: TokenBucket | None = None,
        first_seq: int = 0,
    ) -> None:
        super().__init__(rate_limit)
        self.session_id = session_id
        self.timings = timings or StationTimings()
        self.auto_accept = auto_accept
        self.state = StationState.AWAITING_HELLO
        self.hello: Hello | None = None
        self.read_only = False
        self.clock = ClockOffsetEstimator(self.timings.clock_window)
        self.d_ms_stats = DelayStats()
        self.d_mu_stats = DelayStats()
        self.last_displayed: ShowDisplayed | None = None
        self.n_retransmits = 0
        self.n_stale_acks = 0
        self._hello_deadline_s = now + self.timings.hello_timeout_s
        self._next_seq = first_seq
        self._pending: OrderedDict[int, _PendingShow] = OrderedDict()
        self._next_ping_id = 0
        self._pings: OrderedDict[int, float] = OrderedDict()
        self._pings_sent = 0
        self._next_ping_s: float | None = None
        self.n_pongs = 0
        self.n_unsolicited_pongs = 0
        self._pong_deadline_s: float | None = None
        # Acks that arrived before the clock was synced: replayed after the first pong.
        self._unsynced: list[tuple[str, _PendingShow, float, float]] = []

    # --- the host's API ---------------------------------------------------

    @property
    def display_id(self) -> str | None:
        return None if self.hello is None else self.hello.display_id

    @property
    def is_open(self) -> bool:
        return self.state is StationState.OPEN and not self.closing

    def accept(self, now: float, read_only: bool = False) -> None:
        """Admit the display that said hello: queue the welcome and start clock sync."""
        if self.state is not StationState.AWAITING_ADMIT or self.hello is None:
            raise ValueError(f"accept() needs a hello awaiting admission, state is {self.state}")
        self.state = StationState.OPEN
        self.read_only = read_only
        self._send(self._welcome(read_only))
        self._next_ping_s = now
        self._pong_deadline_s = now + self.timings.first_pong_timeout_s

    def refuse(self, code: str, message: str, close_code: int) -> None:
        """Refuse the display: queue an error text and ask the host to close."""
        self._send(Error(code=code, message=message[:2000]))
        self.state = StationState.CLOSED
        self._request_close(close_code, f"{code}: {message}")

    def show(self, config_id: int, spec: MarkerSpec, now: float, *, check_fit: bool = True) -> int:
        """Queue a show of ``spec`` as config ``config_id``; returns its seq.

        Raises ValueError when the session is not open, and SpecDoesNotFitError
        (a ValueError) when the spec does not fit the display's screen.
        """
        if not self.is_open or self.hello is None:
            raise ValueError(f"cannot show on a session in state {self.state.name.lower()}")
        if check_fit:
            check_fits(spec, self.hello.screen)
        seq = self._next_seq
        self._next_seq += 1
        text = encode_message(Show(seq=seq, config_id=config_id, spec=spec, t_sent_station_s=now))
        rto = self.timings.retransmit_timeout_s
        self._pending[seq] = _PendingShow(seq, config_id, spec, now, text, rto, now + rto)
        while len(self._pending) > _MAX_PENDING:
            old = self._pending.popitem(last=False)[1]
            self._events.append(ShowSuperseded(old.seq, old.config_id, old.t0_s, now))
        self._outbox.append(text)
        return seq

    @property
    def pending_seqs(self) -> tuple[int, ...]:
        """Shows not yet displayed, oldest first."""
        return tuple(self._pending)

    def get_timer(self) -> float | None:
        """When handle_timer must next be called (station time, s), or None."""
        if self.closing or self.state is StationState.CLOSED:
            return None
        if self.state is StationState.AWAITING_HELLO:
            return self._hello_deadline_s
        if self.state is not StationState.OPEN:
            return None
        timers = [self._next_ping_s] if self._next_ping_s is not None else []
        if self._pong_deadline_s is not None and self.n_pongs == 0:
            timers.append(self._pong_deadline_s)
        if self._pending:
            timers.append(next(reversed(self._pending.values())).deadline_s)
        return min(timers) if timers else None

    def handle_timer(self, now: float) -> None:
        """Fire whatever is due at ``now``: hello timeout, ping, retransmission."""
        if self.closing:
            return
        if self.state is StationState.AWAITING_HELLO:
            if now >= self._hello_deadline_s:
                self.state = StationState.CLOSED
                t = self.timings.hello_timeout_s
                self._request_close(close_codes.HELLO_TIMEOUT, f"no hello within {t:g} s")
            return
        if self.state is not StationState.OPEN:
            return
        if self.n_pongs == 0 and self._pong_deadline_s is not None and now >= self._pong_deadline_s:
            t = self.timings.first_pong_timeout_s
            self.refuse(
                "protocol_violation",
                f"no pong within {t:g} s of the welcome: a display must answer every ping",
                close_codes.HELLO_TIMEOUT,
            )
            return
        if self._next_ping_s is not None and now >= self._next_ping_s:
            self._send_ping(now)
        if self._pending:
            newest = next(reversed(self._pending.values()))
            if now >= newest.deadline_s:
                self._outbox.append(newest.text)
                newest.retransmits += 1
                self.n_retransmits += 1
                newest.rto_s = min(2 * newest.rto_s, self.timings.max_retransmit_timeout_s)
                newest.deadline_s = now + newest.rto_s

    # --- handlers (named in _TRANSITIONS) ---------------------------------

    def _on_hello(self, msg: Hello, now: float) -> None:
        self.hello = msg
        self.state = StationState.AWAITING_ADMIT
        self._events.append(
            DisplayConnected(msg.display_id, msg.agent, msg.screen, msg.refresh_hz, msg.token, now)
        )
        if self.auto_accept:
            self.accept(now)

    def _on_repeated_hello(self, msg: Hello, now: float) -> None:
        # The display resends hello until it hears from us: our welcome was lost.
        assert self.hello is not None
        if msg.display_id != self.hello.display_id or msg.screen != self.hello.screen:
            self._refuse(
                ProtocolError(
                    "protocol_violation",
                    f"second hello as {json.dumps(msg.display_id)} (screen "
                    f"{_screen_text(msg.screen)}) on a session opened as "
                    f"{json.dumps(self.hello.display_id)} (screen "
                    f"{_screen_text(self.hello.screen)}); open a new connection instead",
                ),
                now,
            )
            return
        self._send(self._welcome(self.read_only))

    def _on_ack(self, msg: Ack, now: float) -> None:
        pending = self._pending.get(msg.seq)
        if pending is None:
            if msg.seq >= self._next_seq:
                self._refuse(
                    ProtocolError(
                        "protocol_violation", f"ack for seq {msg.seq} never sent", msg.seq
                    ),
                    now,
                )
            else:
                self.n_stale_acks += 1  # duplicate or late: already accounted for
            return
        if msg.config_id != pending.config_id:
            self._refuse(
                ProtocolError(
                    "protocol_violation",
                    f"ack for seq {msg.seq} names config {msg.config_id}, "
                    f"the show was config {pending.config_id}",
                    msg.seq,
                ),
                now,
            )
            return
        if msg.stage == "received":
            if pending.t_received_display_s is not None:
                self.n_stale_acks += 1
                return
            pending.t_received_display_s = msg.t_display_s
            pending.deadline_s = now + self.timings.display_timeout_s
            self._timed("received", pending, msg.t_display_s, now)
            return
        del self._pending[msg.seq]
        # The display never goes back to an older seq: older pending shows are dead.
        for seq in [s for s in self._pending if s < msg.seq]:
            old = self._pending.pop(seq)
            self._events.append(ShowSuperseded(old.seq, old.config_id, old.t0_s, now))
        self._timed("displayed", pending, msg.t_display_s, now)

    def _on_pong(self, msg: Pong, now: float) -> None:
        if msg.ping_id >= self._next_ping_id:
            # Never sent on this connection: ignored and counted, not refused (a pong of an
            # earlier connection still in flight is harmless; PROTOCOL.md section 3).
            self.n_unsolicited_pongs += 1
            return
        t1 = self._pings.pop(msg.ping_id, None)
        if t1 is None:
            return  # duplicate or very late pong: harmless
        self.n_pongs += 1
        if t1 != msg.t1_station_s:
            self._refuse(
                ProtocolError(
                    "protocol_violation",
                    f"pong {msg.ping_id} echoes t1 {msg.t1_station_s}, the ping carried {t1}",
                ),
                now,
            )
            return
        sample = self.clock.add_sample(t1, msg.t2_display_s, msg.t3_display_s, now)
        if sample is None:
            return
        offset, rtt = self.clock.offset_s, self.clock.rtt_s
        assert offset is not None and rtt is not None
        self._events.append(ClockSynced(offset, rtt, sample.offset_s, sample.rtt_s, now))
        unsynced, self._unsynced = self._unsynced, []
        for stage, pending, t_display_s, t_ack_s in unsynced:
            self._timed(stage, pending, t_display_s, t_ack_s)

    def _on_error(self, msg: Error, now: float) -> None:
        self._events.append(ErrorReceived(msg.code, msg.message, msg.seq, now))
        pending = self._pending.pop(msg.seq, None) if msg.seq is not None else None
        if pending is not None:
            self._events.append(
                ShowRejected(pending.seq, pending.config_id, msg.code, msg.message, now)
            )

    # --- internals --------------------------------------------------------

    def _welcome(self, read_only: bool) -> Welcome:
        assert self.hello is not None
        return Welcome(
            session_id=self.session_id, display_id=self.hello.display_id, read_only=read_only
        )

    def _send_ping(self, now: float) -> None:
        ping_id = self._next_ping_id
        self._next_ping_id += 1
        self._pings[ping_id] = now
        while len(self._pings) > _MAX_OUTSTANDING_PINGS:
            self._pings.popitem(last=False)
        self._send(Ping(ping_id=ping_id, t1_station_s=now))
        self._pings_sent += 1
        t = self.timings
        burst = self._pings_sent < t.ping_burst
        self._next_ping_s = now + (t.ping_burst_interval_s if burst else t.ping_interval_s)

    def _timed(self, stage: str, pending: _PendingShow, t_display_s: float, t_ack_s: float) -> None:
        """Emit the event for an ack, or hold it until the clock is synced."""
        if not self.clock.synced:
            self._unsynced.append((stage, pending, t_display_s, t_ack_s))
            if len(self._unsynced) > _MAX_PENDING:  # a display that never answers pings
                del self._unsynced[0]
            return
        if stage == "received":
            self._events.append(
                ShowReceived(
                    pending.seq,
                    pending.config_id,
                    pending.t0_s,
                    self.clock.display_to_station(t_display_s),
                    t_ack_s,
                )
            )
            return
        offset, rtt = self.clock.offset_s, self.clock.rtt_s
        assert offset is not None and rtt is not None
        tb = self.clock.display_to_station(t_display_s)
        if not math.isfinite(tb - pending.t0_s):
            # A finite display time can overflow in station time (1e308 - -1e308).
            self._refuse(
                ProtocolError(
                    "protocol_violation",
                    f"displayed time {t_display_s} of seq {pending.seq} is not a finite "
                    "station time",
                    pending.seq,
                ),
                t_ack_s,
            )
            return
        t_rx = pending.t_received_display_s
        event = ShowDisplayed(
            seq=pending.seq,
            config_id=pending.config_id,
            t0_s=pending.t0_s,
            t_received_s=None if t_rx is None else self.clock.display_to_station(t_rx),
            tb_s=tb,
            tc_s=t_ack_s,
            d_ms_s=tb - pending.t0_s,
            d_mu_s=t_ack_s - pending.t0_s,
            clock_offset_s=offset,
            clock_rtt_s=rtt,
            retransmits=pending.retransmits,
        )
        self.d_ms_stats.add(event.d_ms_s)
        self.d_mu_stats.add(event.d_mu_s)
        self.last_displayed = event
        self._events.append(event)
