"""Events the protocol sessions hand to their host. Frozen dataclasses, no behaviour.

All ``*_s`` times are seconds. On the station side every time is in
**station time** (the display's clock mapped through the clock-offset
estimate); on the display side every time is the display's own clock.
"""

from __future__ import annotations

from dataclasses import dataclass

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import MarkerSpec

# --- station side ---------------------------------------------------------


@dataclass(frozen=True)
class DisplayConnected:
    """A valid hello arrived. With ``auto_accept=False`` the host must accept() or refuse()."""

    display_id: str
    agent: str
    screen: ScreenGeometry
    refresh_hz: float
    token: str | None
    t_s: float


@dataclass(frozen=True)
class ClockSynced:
    """A pong was accepted. ``offset_s`` = display clock − station clock (min-RTT estimate)."""

    offset_s: float
    rtt_s: float
    sample_offset_s: float
    sample_rtt_s: float
    t_s: float


@dataclass(frozen=True)
class ShowReceived:
    """The display acknowledged receipt of show ``seq``.

    ``t_received_s`` is the display's receive instant in station time;
    ``t_ack_s`` the station's arrival time of the ack.
    """

    seq: int
    config_id: int
    t0_s: float
    t_received_s: float
    t_ack_s: float


@dataclass(frozen=True)
class ShowDisplayed:
    """Config ``config_id`` (show ``seq``) is on screen: one marker change, fully timed.

    t0_s: station sent the show (first transmission). tb_s: the frame was
    presented (display clock → station time). tc_s: the displayed-ack
    arrived. d_ms_s = tb_s − t0_s, d_mu_s = tc_s − t0_s. ``t_received_s`` is
    None if the received-ack was lost. ``clock_offset_s``/``clock_rtt_s`` are
    the estimate used for the mapping; its error is at most rtt / 2.
    """

    seq: int
    config_id: int
    t0_s: float
    t_received_s: float | None
    tb_s: float
    tc_s: float
    d_ms_s: float
    d_mu_s: float
    clock_offset_s: float
    clock_rtt_s: float
    retransmits: int


@dataclass(frozen=True)
class ShowSuperseded:
    """Show ``seq`` will never be displayed: a later show was displayed first."""

    seq: int
    config_id: int
    t0_s: float
    t_s: float


@dataclass(frozen=True)
class ShowRejected:
    """The display refused show ``seq`` (e.g. ``spec_does_not_fit``); nothing changed on screen."""

    seq: int
    config_id: int
    code: str
    message: str
    t_s: float


# --- station side: the display policy's own (dynmarker.protocol.display_policy) -----


@dataclass(frozen=True)
class DisplayDisconnected:
    """The controlling display's connection closed: the display is down (descent is held).

    Only the controlling display's loss is reported to the pipeline; the close of
    a socket that never said a valid hello, or of another display, is not.
    """

    display_id: str | None
    session_id: str
    t_s: float


@dataclass(frozen=True)
class ChangeUnconfirmed:
    """Config ``config_id``, asked for at ``t0_s``, was not confirmed displayed by ``t_s``.

    The pipeline holds descent until it is confirmed (a displayed-ack, or a
    detection that names it).
    """

    config_id: int
    t0_s: float
    t_s: float


@dataclass(frozen=True)
class ShowNotShown:
    """The controlling display cannot show config ``config_id`` (``reason``); nothing was sent."""

    config_id: int
    display_id: str | None
    reason: str
    t_s: float


@dataclass(frozen=True)
class AckRefused:
    """A displayed-ack the policy refused (``reason``): it moves no timeline."""

    display_id: str | None
    seq: int
    config_id: int
    reason: str
    t_s: float


# --- both sides -----------------------------------------------------------


@dataclass(frozen=True)
class ErrorReceived:
    """The peer sent an ``error`` message."""

    code: str
    message: str
    seq: int | None
    t_s: float


@dataclass(frozen=True)
class ProtocolViolation:
    """The peer sent something we refused; an ``error`` text went back. State is unchanged."""

    code: str
    message: str
    seq: int | None
    t_s: float


# --- display side ---------------------------------------------------------


@dataclass(frozen=True)
class Welcomed:
    """The station accepted our hello."""

    session_id: str
    display_id: str
    read_only: bool
    t_s: float


@dataclass(frozen=True)
class ShowRequested:
    """Put ``spec`` on screen, then call ``DisplaySession.presented(seq, now)``.

    ``t_received_s`` and ``t_sent_station_s`` as in the show/ack messages.
    """

    seq: int
    config_id: int
    spec: MarkerSpec
    t_sent_station_s: float
    t_received_s: float


StationEvent = (
    DisplayConnected
    | ClockSynced
    | ShowReceived
    | ShowDisplayed
    | ShowSuperseded
    | ShowRejected
    | ErrorReceived
    | ProtocolViolation
)
PolicyEvent = DisplayDisconnected | ChangeUnconfirmed | ShowNotShown | AckRefused
DisplayEvent = Welcomed | ShowRequested | ErrorReceived | ProtocolViolation
