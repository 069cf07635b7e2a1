"""Fast mode's displays: the display-policy core driven over virtual links.

The fast-mode counterpart of ``transports.display_hub``: each virtual display
has its own real ``StationSession`` (a ``StationPort``), fed the texts its
link delivers at virtual-clock instants; the sessions' events go through the
same ``DisplayPolicy`` as on real sockets, and its actions are carried out
here (accept, show, close, report). The host (``sim_fast.FastSim``) gets the
reports and may send more shows after every flush.
"""

from __future__ import annotations

from collections.abc import Callable

from dynmarker.markers.specs import MarkerSpec
from dynmarker.protocol import display_policy as dp
from dynmarker.protocol.events import DisplayConnected
from dynmarker.protocol.station_session import StationSession, StationTimings
from dynmarker.sim.virtual_clock import VirtualClock
from dynmarker.sim.world import SessionTimer


class StationPort:
    """The station's end of one virtual display's connection."""

    def __init__(
        self,
        hub: VirtualDisplayHub,
        session_id: str,
        send: Callable[[str], None],
    ) -> None:
        self.hub = hub
        self.send = send
        self.session = StationSession(
            session_id, hub.clock.now_s, timings=hub.timings, auto_accept=False
        )
        self.timer = SessionTimer(hub.clock, self.session, lambda: hub.flush(self))
        self.open = True

    @property
    def session_id(self) -> str:
        return self.session.session_id

    def receive(self, text: str) -> None:
        if not self.open:
            return
        self.session.receive_text(text, self.hub.clock.now_s)
        self.hub.flush(self)

    def send_texts(self) -> None:
        for text in self.session.texts_to_send():
            self.send(text)
        if self.session.closing and self.open:
            # The policy (or the session) closed it: the socket goes.
            self.hub.close_port(self)
            return
        self.timer.rearm()


class VirtualDisplayHub:
    """Drives one ``DisplayPolicy`` for the virtual displays of a fast-mode run."""

    def __init__(
        self,
        clock: VirtualClock,
        on_report: Callable[[object], None],
        *,
        timings: StationTimings | None = None,
        policy: dp.PolicyConfig | None = None,
        after_flush: Callable[[StationPort], None] | None = None,
        on_log: Callable[[str], None] | None = None,
    ) -> None:
        self.clock = clock
        self.timings = timings or StationTimings()
        self.policy = dp.DisplayPolicy(
            policy or dp.PolicyConfig(stale_after_s=2.5 * self.timings.ping_interval_s)
        )
        self.on_report = on_report
        self.after_flush = after_flush
        self.on_log = on_log
        self.ports: dict[str, StationPort] = {}
        self._timer = None
        self._timer_t_s: float | None = None

    # --- connections ---------------------------------------------------------------

    def open_port(self, session_id: str, send: Callable[[str], None]) -> StationPort:
        """A display's socket opens (its hello comes over the link later)."""
        port = StationPort(self, session_id, send)
        self.ports[session_id] = port
        self._feed(dp.SocketOpened(session_id))
        return port

    def close_port(self, port: StationPort) -> None:
        """The socket is gone: nothing more is delivered or sent on it."""
        if not port.open:
            return
        port.open = False
        port.timer.cancel()
        self.ports.pop(port.session_id, None)
        self._feed(dp.SocketClosed(port.session_id))

    def controlling_port(self) -> StationPort | None:
        sid = self.policy.controlling_session()
        return None if sid is None else self.ports.get(sid)

    # --- what the station asks -----------------------------------------------------

    def show(self, config_id: int, spec: MarkerSpec, display_id: str | None = None) -> int | None:
        """Show a config; the controlling display's seq, or None if it was not sent there."""
        ctrl = self.policy.controlling_session()
        seqs = self._feed(dp.ShowRequested(config_id, spec, display_id))
        return seqs.get(ctrl) if ctrl is not None else None

    # --- the sessions' events --------------------------------------------------------

    def flush(self, port: StationPort) -> None:
        """After a delivery or a timer: the session's events through the policy."""
        if not port.open:
            return
        self.policy.handle(dp.FrameHeard(port.session_id), self.clock.now_s)
        for ev in port.session.events_received():
            if isinstance(ev, DisplayConnected):
                self._feed(dp.HelloReceived(port.session_id, ev), flushing=port)
            else:
                self._feed(dp.SessionEvent(port.session_id, ev), flushing=port)
        if self.after_flush is not None and port.open:
            self.after_flush(port)
        if port.open:
            port.send_texts()

    def _feed(self, event: object, flushing: StationPort | None = None) -> dict[str, int]:
        """One event into the policy, its actions carried out; the seqs of its SendShows.

        ``flushing``: the port being flushed sends its texts at the flush's end.
        """
        self.policy.handle(event, self.clock.now_s)
        return self._perform(flushing)

    def _perform(self, flushing: StationPort | None = None) -> dict[str, int]:
        now = self.clock.now_s
        seqs: dict[str, int] = {}
        dirty: list[StationPort] = []
        for action in self.policy.actions_to_perform():
            if isinstance(action, dp.Report):
                self.on_report(action.event)
                continue
            if isinstance(action, dp.Log):
                if self.on_log is not None:
                    self.on_log(action.message)
                continue
            if isinstance(action, dp.RecordChange):
                continue  # the run's recorder keeps the changes (from the reports)
            port = self.ports.get(action.session_id)
            if port is None:
                continue
            s = port.session
            if isinstance(action, dp.Admit):
                s.accept(now)
            elif isinstance(action, dp.SendShow):
                seqs[port.session_id] = s.show(action.config_id, action.spec, now, check_fit=False)
            elif isinstance(action, dp.CloseDisplay):
                s.refuse(action.error_code, action.message, action.close_code)
            if port not in dirty:
                dirty.append(port)
        for port in dirty:
            if port.open and port is not flushing:
                port.send_texts()
        self._rearm()
        return seqs

    def _rearm(self) -> None:
        t = self.policy.get_timer()
        if t == self._timer_t_s:
            return
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._timer_t_s = t
        if t is not None:
            self._timer = self.clock.call_at(max(t, self.clock.now_s), self._fire)

    def _fire(self) -> None:
        self._timer = None
        self._timer_t_s = None
        self.policy.handle_timer(self.clock.now_s)
        self._perform()
