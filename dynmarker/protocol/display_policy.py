"""The station's display policy, sans-I/O: one core for every mode.

What must live here: every decision the station makes about its *displays*
(not about one connection's messages, which is ``protocol.station_session``):
who is admitted, which display controls, what each display is sent (the
current config again on a (re)connect; a spec only where it fits), which acks
move the pipeline's a(t) timeline, what counts as the display being down, and
when a commanded change is overdue. The transitions are the ``_TRANSITIONS``
table: (state of the socket, type of event) -> handler; a pair not in it is
ignored. Nothing here reads a clock or does I/O: ``now`` (station time, s) is
an argument, the one timer is pulled (``get_timer()`` / ``handle_timer(now)``)
and the decisions come out as actions for a driver to carry out. Drivers:
``transports.display_hub`` (aiohttp, real displays) and
``station.sim_virtual_displays`` (fast mode, virtual displays).

The rules:

* Admission: a hello the transport's access check refused closes the socket
  (``auth_error``); a display id already controlled by a live connection is
  refused; one whose old connection fell silent (no frame for
  ``stale_after_s``) replaces it.
* Control: the first display admitted (or ``controller_id``) controls, for the
  station's life: it is the screen the pipeline models. Only its acks are
  reported to the pipeline, only its loss is "display down", and only its
  screen decides whether a spec can be shown. Other displays mirror: they get
  the spec if it fits them, nothing otherwise.
* Acks: a displayed time outside [t0 - skew, tc + skew] (skew =
  ``allowed_skew_s`` + rtt / 2) or not finite is refused (``AckRefused``) and
  logged once.
* Unconfirmed change: a config asked for and not confirmed displayed by the
  controller within ``unconfirmed_after_s`` is reported (``ChangeUnconfirmed``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, auto

from dynmarker.markers.render import check_fits
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import MarkerSpec
from dynmarker.protocol import close_codes
from dynmarker.protocol.events import (
    AckRefused,
    ChangeUnconfirmed,
    ClockSynced,
    DisplayConnected,
    DisplayDisconnected,
    ErrorReceived,
    ProtocolViolation,
    ShowDisplayed,
    ShowNotShown,
    ShowReceived,
    ShowRejected,
    ShowSuperseded,
)

# --- events in ---------------------------------------------------------------


@dataclass(frozen=True)
class SocketOpened:
    """A display socket was accepted by the transport (no hello yet)."""

    session_id: str


@dataclass(frozen=True)
class HelloReceived:
    """The session said hello. ``auth_error``: why the transport's access check refuses it."""

    session_id: str
    hello: DisplayConnected
    auth_error: str | None = None


@dataclass(frozen=True)
class SessionEvent:
    """Any other event of one display's ``StationSession`` (acks, clock, errors)."""

    session_id: str
    event: object


@dataclass(frozen=True)
class FrameHeard:
    """The socket delivered a frame (any): it is alive."""

    session_id: str


@dataclass(frozen=True)
class SocketClosed:
    """The socket is gone (closed by either side, or dropped)."""

    session_id: str


@dataclass(frozen=True)
class ShowRequested:
    """The station wants config ``config_id`` on screen (every display, or ``display_id``)."""

    config_id: int
    spec: MarkerSpec
    display_id: str | None = None


# --- actions out -------------------------------------------------------------


@dataclass(frozen=True)
class Admit:
    """Accept the session's hello (``StationSession.accept``)."""

    session_id: str
    display_id: str
    controlling: bool


@dataclass(frozen=True)
class SendShow:
    """Show ``spec`` as ``config_id`` on that session (the fit is already checked)."""

    session_id: str
    config_id: int
    spec: MarkerSpec


@dataclass(frozen=True)
class CloseDisplay:
    """Send an ``error`` with ``error_code`` and close the socket with ``close_code``."""

    session_id: str
    error_code: str
    message: str
    close_code: int


@dataclass(frozen=True)
class Report:
    """Hand ``event`` to the pipeline (and its host's log)."""

    event: object


@dataclass(frozen=True)
class RecordChange:
    """A valid displayed-ack of any admitted display: the hub keeps it as a ChangeRecord."""

    session_id: str
    display_id: str
    event: ShowDisplayed


@dataclass(frozen=True)
class Log:
    """Log ``message``; each ``key`` is logged once (later ones are only counted)."""

    key: str
    message: str


Action = Admit | SendShow | CloseDisplay | Report | RecordChange | Log


@dataclass(frozen=True)
class PolicyConfig:
    """Bounds of the policy, s."""

    #: A connection silent this long may be replaced by a new one of the same id.
    stale_after_s: float = 2.5
    #: Slack on a displayed time beyond the clock estimate's own rtt / 2.
    allowed_skew_s: float = 0.020
    #: A change not confirmed displayed within this is reported unconfirmed. Far above an
    #: honest display's d_mu (tens of ms; up to ~1 s for a big board rendered on a
    #: starved 2-core machine), well below the 3 s freeze of issue 15.
    unconfirmed_after_s: float = 2.0
    #: None: the first display admitted controls.
    controller_id: str | None = None


class _State(Enum):
    OPENED = auto()  # socket, no valid hello yet
    ADMITTED = auto()
    REFUSED = auto()  # refused or replaced: closing


@dataclass
class _Display:
    session_id: str
    state: _State
    t_heard_s: float
    display_id: str | None = None
    screen: ScreenGeometry | None = None


class DisplayPolicy:
    """Feed it ``handle(event, now)``; carry out ``actions_to_perform()`` in order."""

    _TRANSITIONS = {
        (_State.OPENED, HelloReceived): "_on_hello",
        (_State.OPENED, FrameHeard): "_on_heard",
        (_State.OPENED, SessionEvent): "_on_event_before_hello",
        (_State.OPENED, SocketClosed): "_on_closed_before_hello",
        (_State.ADMITTED, FrameHeard): "_on_heard",
        (_State.ADMITTED, SessionEvent): "_on_session_event",
        (_State.ADMITTED, SocketClosed): "_on_closed_admitted",
        (_State.REFUSED, SocketClosed): "_on_closed_refused",
    }

    def __init__(self, config: PolicyConfig | None = None) -> None:
        self.config = config or PolicyConfig()
        self.controller_id: str | None = self.config.controller_id
        #: The config every display that (re)connects is sent: (config_id, spec).
        self.current: tuple[int, MarkerSpec] | None = None
        #: Every action emitted, when set to a list (tests compare drivers with it).
        self.trace: list[Action] | None = None
        self.log_counts: dict[str, int] = {}
        self.n_closed_before_hello = 0
        self.n_acks_refused = 0
        self._displays: dict[str, _Display] = {}
        self._actions: list[Action] = []
        # The change awaiting confirmation: (config_id, t requested, reported yet).
        self._awaiting: tuple[int, float, bool] | None = None

    # --- queries -----------------------------------------------------------------

    def controlling_session(self) -> str | None:
        """The session id of the controlling display, if it is admitted."""
        for d in self._displays.values():
            if d.state is _State.ADMITTED and d.display_id == self.controller_id:
                return d.session_id
        return None

    def is_controlling(self, session_id: str) -> bool:
        d = self._displays.get(session_id)
        return d is not None and d.state is _State.ADMITTED and d.display_id == self.controller_id

    # --- the driver's API --------------------------------------------------------

    def handle(self, event: object, now: float) -> None:
        if isinstance(event, ShowRequested):
            self._on_show_requested(event, now)
            return
        d = self._displays.get(event.session_id)
        if d is None:
            if isinstance(event, SocketOpened):
                self._displays[event.session_id] = _Display(event.session_id, _State.OPENED, now)
            return
        name = self._TRANSITIONS.get((d.state, type(event)))
        if name is not None:
            getattr(self, name)(d, event, now)

    def actions_to_perform(self) -> list[Action]:
        out, self._actions = self._actions, []
        return out

    def get_timer(self) -> float | None:
        """When ``handle_timer`` must next be called (station time, s), or None."""
        if self._awaiting is None or self._awaiting[2]:
            return None
        return self._awaiting[1] + self.config.unconfirmed_after_s

    def handle_timer(self, now: float) -> None:
        t = self.get_timer()
        if t is None or now < t:
            return
        assert self._awaiting is not None
        config_id, t0, _ = self._awaiting
        self._awaiting = (config_id, t0, True)
        self._emit(Report(ChangeUnconfirmed(config_id, t0, now)))
        self._log_once(
            f"unconfirmed:{config_id}",
            f"config {config_id} not confirmed displayed within "
            f"{self.config.unconfirmed_after_s:g} s: descent is held",
        )

    # --- handlers (named in _TRANSITIONS) ----------------------------------------

    def _on_heard(self, d: _Display, ev: FrameHeard, now: float) -> None:
        d.t_heard_s = max(d.t_heard_s, now)

    def _on_hello(self, d: _Display, ev: HelloReceived, now: float) -> None:
        d.t_heard_s = now
        hello = ev.hello
        if ev.auth_error is not None:
            d.state = _State.REFUSED
            self._emit(
                CloseDisplay(d.session_id, "unauthorized", ev.auth_error, close_codes.UNAUTHORIZED)
            )
            return
        for other in list(self._displays.values()):
            if other is d or other.state is not _State.ADMITTED:
                continue
            if other.display_id != hello.display_id:
                continue
            silent_s = now - other.t_heard_s
            if silent_s <= self.config.stale_after_s:
                d.state = _State.REFUSED
                msg = (
                    f'display id "{hello.display_id}" is already connected and controlling; '
                    "close it first or use another --display-id"
                )
                self._emit(
                    CloseDisplay(
                        d.session_id, "duplicate_display", msg, close_codes.DUPLICATE_DISPLAY
                    )
                )
                return
            # Its Wi-Fi went and it came back on a new connection: the old one is dead.
            other.state = _State.REFUSED
            msg = f"silent for {silent_s:.1f} s, replaced by a new connection"
            self._emit(
                CloseDisplay(
                    other.session_id, "duplicate_display", msg, close_codes.DUPLICATE_DISPLAY
                )
            )
        d.state = _State.ADMITTED
        d.display_id = hello.display_id
        d.screen = hello.screen
        if self.controller_id is None:
            self.controller_id = hello.display_id
        controlling = hello.display_id == self.controller_id
        self._emit(Admit(d.session_id, hello.display_id, controlling))
        if self.current is not None:
            config_id, spec = self.current
            why = _unfit_reason(spec, d.screen)
            if why is None:
                self._emit(SendShow(d.session_id, config_id, spec))
            elif controlling:
                self._emit(Report(ShowNotShown(config_id, hello.display_id, why, now)))
            else:
                self._log_once(f"unfit:{hello.display_id}:{config_id}", why)
        if controlling:
            self._emit(Report(hello))

    def _on_event_before_hello(self, d: _Display, ev: SessionEvent, now: float) -> None:
        d.t_heard_s = now
        inner = ev.event
        if isinstance(inner, ErrorReceived | ProtocolViolation):
            self._log_once(f"before-hello:{inner.code}", f"socket before hello: {inner.code}")

    def _on_session_event(self, d: _Display, ev: SessionEvent, now: float) -> None:
        d.t_heard_s = now
        inner = ev.event
        controlling = d.display_id == self.controller_id
        if isinstance(inner, ShowDisplayed):
            why = self._bad_displayed_time(inner)
            if why is not None:
                self.n_acks_refused += 1
                self._emit(Report(AckRefused(d.display_id, inner.seq, inner.config_id, why, now)))
                self._log_once(f"ack-refused:{d.display_id}", f"{d.display_id}: {why}")
                return
            assert d.display_id is not None
            self._emit(RecordChange(d.session_id, d.display_id, inner))
            if not controlling:
                return
            if self._awaiting is not None and self._awaiting[0] == inner.config_id:
                self._awaiting = None
            self._emit(Report(inner))
        elif isinstance(inner, ShowReceived | ShowSuperseded | ClockSynced):
            if controlling:
                self._emit(Report(inner))
        elif isinstance(inner, ShowRejected | ErrorReceived | ProtocolViolation):
            if controlling:
                self._emit(Report(inner))
            self._log_once(
                f"error:{d.display_id}:{inner.code}", f"display {d.display_id}: {inner.code}"
            )

    def _on_closed_before_hello(self, d: _Display, ev: SocketClosed, now: float) -> None:
        # Never said a valid hello (or was refused at it): not a display, so its close
        # is not "display down".
        self.n_closed_before_hello += 1
        self._log_once("closed-before-hello", "a socket closed before a valid hello (ignored)")
        self._forget(d, ev, now)

    def _on_closed_admitted(self, d: _Display, ev: SocketClosed, now: float) -> None:
        self._forget(d, ev, now)
        if d.display_id == self.controller_id:
            self._emit(Report(DisplayDisconnected(d.display_id, d.session_id, now)))
        else:
            self._log_once(f"mirror-closed:{d.display_id}", f"display {d.display_id} closed")

    def _on_closed_refused(self, d: _Display, ev: SocketClosed, now: float) -> None:
        if d.display_id is None:  # refused at its hello: it never was a display
            self._on_closed_before_hello(d, ev, now)
        else:  # replaced by a new connection of the same display, or closed by us
            self._forget(d, ev, now)

    def _forget(self, d: _Display, ev: SocketClosed, now: float) -> None:
        self._displays.pop(d.session_id, None)

    # --- shows -------------------------------------------------------------------

    def _on_show_requested(self, ev: ShowRequested, now: float) -> None:
        targets = [
            d
            for d in self._displays.values()
            if d.state is _State.ADMITTED
            and (ev.display_id is None or d.display_id == ev.display_id)
        ]
        ctrl = next((d for d in targets if d.display_id == self.controller_id), None)
        if ctrl is not None:
            assert ctrl.screen is not None
            why = _unfit_reason(ev.spec, ctrl.screen)
            if why is not None:
                # The controlling screen decides: nothing is shown anywhere.
                self._emit(Report(ShowNotShown(ev.config_id, ctrl.display_id, why, now)))
                self._log_once(f"unfit:{ctrl.display_id}:{ev.config_id}", why)
                return
        self.current = (ev.config_id, ev.spec)
        if ev.display_id is None or ev.display_id == self.controller_id:
            self._awaiting = (ev.config_id, now, False)
        for d in targets:
            assert d.screen is not None
            why = None if d is ctrl else _unfit_reason(ev.spec, d.screen)
            if why is None:
                self._emit(SendShow(d.session_id, ev.config_id, ev.spec))
            else:
                self._log_once(f"unfit:{d.display_id}", f"display {d.display_id}: {why}")

    # --- internals ---------------------------------------------------------------

    def _bad_displayed_time(self, ev: ShowDisplayed) -> str | None:
        """Why a displayed-ack's times are impossible, or None."""
        if not all(math.isfinite(v) for v in (ev.tb_s, ev.tc_s, ev.t0_s, ev.clock_rtt_s)):
            return f"config {ev.config_id}: displayed time not finite"
        skew = self.config.allowed_skew_s + ev.clock_rtt_s / 2
        if not ev.t0_s - skew <= ev.tb_s <= ev.tc_s + skew:
            return (
                f"config {ev.config_id}: displayed at {ev.tb_s - ev.t0_s:+.3f} s after the "
                f"show, outside [-{skew:.3f}, {ev.tc_s - ev.t0_s + skew:.3f}] s"
            )
        return None

    def _emit(self, action: Action) -> None:
        self._actions.append(action)
        if self.trace is not None:
            self.trace.append(action)

    def _log_once(self, key: str, message: str) -> None:
        n = self.log_counts.get(key, 0)
        self.log_counts[key] = n + 1
        if n == 0:
            if len(self.log_counts) > 4096:  # bounded under a flood of distinct keys
                self.log_counts.pop(next(iter(self.log_counts)))
            self._emit(Log(key, message))


def _unfit_reason(spec: MarkerSpec, screen: ScreenGeometry) -> str | None:
    try:
        check_fits(spec, screen)
    except ValueError as exc:
        return str(exc)
    return None
