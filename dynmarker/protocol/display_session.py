"""Display side of the connection, sans-I/O: used by the headless agent and the simulator.

What must live here: which station message is acceptable when (the
``_TRANSITIONS`` table) and the display's duty towards shows:

* a show with a higher seq than any seen is new: ``ShowRequested`` is
  emitted and ``ack received`` queued at once; the host draws it and calls
  ``presented(seq, now)`` when the frame is on screen, which queues
  ``ack displayed`` with that instant;
* a show with the current seq is a retransmission: it is re-acked (with the
  original times) and never re-shown;
* a show with a lower seq is stale and ignored: the display never goes back;
* a spec that does not fit the screen is refused with ``spec_does_not_fit``
  and the screen keeps what it had.

Shows and pings are accepted before the welcome too: the station sends them
only after its welcome, so their arrival means the welcome was delayed.
The hello is resent until the station answers (a lossy link may drop it).
"""

from __future__ import annotations

from collections import OrderedDict
from enum import Enum, auto

from dynmarker.markers.render import SpecDoesNotFitError, check_fits
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.events import ShowRequested, Welcomed
from dynmarker.protocol.messages import Ack, Hello, Ping, Pong, ProtocolError, Show, Welcome
from dynmarker.protocol.ratelimit import TokenBucket
from dynmarker.protocol.session_base import SessionBase


class DisplayState(Enum):
    AWAITING_WELCOME = auto()
    OPEN = auto()


_HISTORY = 16  # shows remembered for re-acks


class DisplaySession(SessionBase):
    """One connection to the station, as the display sees it. ``now`` is the display's clock."""

    _TRANSITIONS = {
        (DisplayState.AWAITING_WELCOME, "welcome"): "_on_welcome",
        (DisplayState.OPEN, "welcome"): "_on_repeated_welcome",
        (DisplayState.AWAITING_WELCOME, "show"): "_on_show",
        (DisplayState.OPEN, "show"): "_on_show",
        (DisplayState.AWAITING_WELCOME, "ping"): "_on_ping",
        (DisplayState.OPEN, "ping"): "_on_ping",
        (DisplayState.AWAITING_WELCOME, "error"): "_on_error",
        (DisplayState.OPEN, "error"): "_on_error",
    }

    def __init__(
        self,
        display_id: str,
        screen: ScreenGeometry,
        now: float,
        *,
        agent: str = "headless",
        refresh_hz: float = 60.0,
        token: str | None = None,
        hello_retransmit_s: float = 1.0,
        rate_limit: TokenBucket | None = None,
    ) -> None:
        super().__init__(rate_limit)
        self.screen = screen
        self.state = DisplayState.AWAITING_WELCOME
        self.welcome: Welcome | None = None
        self.current_seq = -1
        self.current_config_id: int | None = None
        self.n_stale_shows = 0
        self.n_duplicate_shows = 0
        self._hello = Hello(
            display_id=display_id, agent=agent, screen=screen, refresh_hz=refresh_hz, token=token
        )
        self._hello_retransmit_s = hello_retransmit_s
        self._heard_from_station = False
        self._next_hello_s = now + hello_retransmit_s
        # seq -> (config_id, t_received_s, t_presented_s or None); newest last.
        self._shows: OrderedDict[int, list] = OrderedDict()
        self._send(self._hello)

    @property
    def display_id(self) -> str:
        return self._hello.display_id

    def presented(self, seq: int, now: float) -> None:
        """The frame showing ``seq`` went on screen at ``now``: queue ``ack displayed``.

        Presenting a seq twice is a no-op (the first instant is what counts).
        Raises ValueError for a seq this session never asked to show.
        """
        record = self._shows.get(seq)
        if record is None:
            raise ValueError(f"seq {seq} was never requested (known: {list(self._shows)})")
        if record[2] is not None:
            return
        record[2] = now
        self._send(Ack(seq=seq, config_id=record[0], stage="displayed", t_display_s=now))

    def get_timer(self) -> float | None:
        """When handle_timer must next be called (display clock, s), or None."""
        return None if self._heard_from_station else self._next_hello_s

    def handle_timer(self, now: float) -> None:
        if not self._heard_from_station and now >= self._next_hello_s:
            self._send(self._hello)
            self._next_hello_s = now + self._hello_retransmit_s

    # --- handlers (named in _TRANSITIONS) ---------------------------------

    def _on_welcome(self, msg: Welcome, now: float) -> None:
        self._heard_from_station = True
        self.state = DisplayState.OPEN
        self.welcome = msg
        self._events.append(Welcomed(msg.session_id, msg.display_id, msg.read_only, now))

    def _on_repeated_welcome(self, msg: Welcome, now: float) -> None:
        pass  # an answer to a hello we resent: nothing new

    def _on_show(self, msg: Show, now: float) -> None:
        self._heard_from_station = True
        if msg.seq < self.current_seq:
            self.n_stale_shows += 1
            return
        if msg.seq == self.current_seq:
            self.n_duplicate_shows += 1
            config_id, t_received_s, t_presented_s = self._shows[msg.seq]
            self._send(
                Ack(seq=msg.seq, config_id=config_id, stage="received", t_display_s=t_received_s)
            )
            if t_presented_s is not None:
                self._send(
                    Ack(
                        seq=msg.seq,
                        config_id=config_id,
                        stage="displayed",
                        t_display_s=t_presented_s,
                    )
                )
            return
        try:
            check_fits(msg.spec, self.screen)
        except SpecDoesNotFitError as exc:
            self._refuse(ProtocolError("spec_does_not_fit", str(exc), msg.seq), now)
            return
        self.current_seq = msg.seq
        self.current_config_id = msg.config_id
        self._shows[msg.seq] = [msg.config_id, now, None]
        while len(self._shows) > _HISTORY:
            self._shows.popitem(last=False)
        self._events.append(
            ShowRequested(msg.seq, msg.config_id, msg.spec, msg.t_sent_station_s, now)
        )
        self._send(Ack(seq=msg.seq, config_id=msg.config_id, stage="received", t_display_s=now))

    def _on_ping(self, msg: Ping, now: float) -> None:
        self._heard_from_station = True
        # Receive and send are the same instant here: the pong is queued at once.
        self._send(
            Pong(
                ping_id=msg.ping_id,
                t1_station_s=msg.t1_station_s,
                t2_display_s=now,
                t3_display_s=now,
            )
        )
