"""What both session state machines share: outbox, event queue, refusing bad input.

Neither reads a clock nor touches I/O: the host feeds ``receive_text(text, now)``,
sends ``texts_to_send()``, handles ``events_received()`` and calls
``handle_timer(now)`` when ``get_timer()`` says so.
"""

from __future__ import annotations

from typing import Any

from dynmarker.protocol import close_codes
from dynmarker.protocol.events import ErrorReceived, ProtocolViolation
from dynmarker.protocol.messages import Error, ProtocolError, encode_message, parse_message
from dynmarker.protocol.ratelimit import TokenBucket

#: At most this many error replies per second: a peer that floods garbage
#: must not make us flood it back.
ERROR_REPLIES_PER_S = 20.0
#: Refused (rate-limited) messages after which the connection is closed: the flood
#: budget starts with this many (at least one burst) and earns back this many per
#: ``FLOOD_WINDOW_S``. A count of refusals "in a row" would reset at every message a
#: refilled rate token lets through, so a flood at 4x the rate was never closed.
FLOOD_STREAK = 1000
FLOOD_WINDOW_S = 60.0


class SessionBase:
    """Outbox and event queue; subclasses define ``_TRANSITIONS`` and the handlers."""

    #: (state, message type) -> handler method name. A pair missing from the
    #: table is a protocol violation answered with ``protocol_violation``.
    _TRANSITIONS: dict[tuple[Any, str], str] = {}

    def __init__(self, rate_limit: TokenBucket | None = None) -> None:
        self._outbox: list[str] = []
        self._events: list[Any] = []
        self._rate_limit = rate_limit
        self._error_budget = TokenBucket(ERROR_REPLIES_PER_S, ERROR_REPLIES_PER_S)
        self.state: Any = None
        self.n_received = 0
        #: when the peer last sent anything (this side's clock), None before the first frame
        self.t_last_received_s: float | None = None
        self.n_violations = 0
        self.n_rate_limited = 0
        self._flood_budget: TokenBucket | None = None
        if rate_limit is not None:
            allowance = max(FLOOD_STREAK, rate_limit.burst)
            self._flood_budget = TokenBucket(allowance / FLOOD_WINDOW_S, allowance)
        self.close_code: int | None = None
        self.close_reason = ""

    # --- the host's API ---------------------------------------------------

    def receive_text(self, text: str | bytes, now: float) -> None:
        """Feed one text frame that arrived at ``now`` (this side's clock, s)."""
        if self.close_code is not None:
            return
        self.n_received += 1
        self.t_last_received_s = now
        if self._rate_limit is not None:
            if not self._rate_limit.allow(now):
                self.n_rate_limited += 1
                self._refuse(ProtocolError("rate_limited", "too many messages; slow down"), now)
                assert self._flood_budget is not None
                if not self._flood_budget.allow(now):
                    # Not slowing down after a whole burst of refusals: a flood, not a peer.
                    self._request_close(
                        close_codes.RATE_LIMITED,
                        f"rate_limited: over {self._rate_limit.rate_per_s:g} messages/s",
                    )
                return
        try:
            msg = parse_message(text)
        except ProtocolError as exc:
            self._refuse(exc, now)
            return
        handler = self._TRANSITIONS.get((self.state, msg.type))
        if handler is None:
            seq = getattr(msg, "seq", None)
            self._refuse(
                ProtocolError(
                    "protocol_violation",
                    f"{msg.type} not expected in state {self.state.name.lower()}",
                    seq,
                ),
                now,
            )
            return
        getattr(self, handler)(msg, now)

    def receive_binary(self, now: float) -> None:
        """A binary frame arrived: not part of the protocol, never parsed.

        Answered with ``bad_message``; the state does not change. (The station's
        transport closes its socket with 1003 instead; a browser display cannot send
        1003, so displays answer with an error and stay connected.)
        """
        if self.close_code is not None:
            return
        self.n_received += 1
        self.t_last_received_s = now
        self._refuse(
            ProtocolError("bad_message", "binary frames are not part of the protocol"), now
        )

    def texts_to_send(self) -> list[str]:
        """Texts to write to the peer, in order; the queue is emptied."""
        out, self._outbox = self._outbox, []
        return out

    def events_received(self) -> list[Any]:
        """Events since the last call, in order; the queue is emptied."""
        out, self._events = self._events, []
        return out

    @property
    def closing(self) -> bool:
        """True once the session asked the host to close (see close_code/close_reason)."""
        return self.close_code is not None

    # --- for subclasses ---------------------------------------------------

    def _send(self, msg: Any) -> None:
        self._outbox.append(encode_message(msg))

    def _refuse(self, exc: ProtocolError, now: float) -> None:
        """Answer bad input with an error text; the state does not change."""
        self.n_violations += 1
        self._events.append(ProtocolViolation(exc.code, exc.message, exc.seq, now))
        if self._error_budget.allow(now):
            self._send(exc.to_error())

    def _request_close(self, code: int, reason: str) -> None:
        if self.close_code is None:
            self.close_code = code
            self.close_reason = reason[:120]  # a close reason must fit in 123 bytes

    def _on_error(self, msg: Error, now: float) -> None:
        # Never answer an error with an error: two peers would ping-pong forever.
        self._events.append(ErrorReceived(msg.code, msg.message, msg.seq, now))
