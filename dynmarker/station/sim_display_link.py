"""The real-time simulator's side of the station's display server.

Starts the station's own aiohttp application (``transports.server.make_app``
with a ``DisplayHub``) on host:port — port 0 picks a free one — with a fresh
access token, and turns the hub's event queue into callbacks on the event
loop. The simulator only needs: is the controlling display connected, what
screen it has, show a config, and what the display policy reports to the
pipeline (the controlling display's events, its loss, an overdue change).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable

from dynmarker.markers.render import SpecDoesNotFitError
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import MarkerSpec
from dynmarker.protocol.station_session import StationTimings
from dynmarker.transports.access import make_token
from dynmarker.transports.display_hub import DisplayDisconnected, DisplayHub
from dynmarker.transports.server import display_ws_url, make_app, start_server


class StationLink:
    """The station's display server for one simulated landing."""

    def __init__(
        self,
        host: str,
        port: int,
        on_events: Callable[[list], None],
        clock: Callable[[], float],
        *,
        timings: StationTimings | None = None,
        token: str | None = None,
        public_hosts: tuple[str, ...] = (),
    ) -> None:
        self.host = host
        self.port = port
        self.on_events = on_events
        self.clock = clock
        #: the display token (and so the operator page's): given, else a fresh one
        self.token = token or make_token()
        self.hub = DisplayHub(
            timings=timings or StationTimings(retransmit_timeout_s=0.15, ping_interval_s=0.5),
            clock=clock,
        )
        self.app = make_app(self.hub, token=self.token, public_hosts=public_hosts)
        self._runner = None
        self._queue = None
        self._task: asyncio.Task | None = None
        self._specs: dict[int, MarkerSpec] = {}
        self.n_disconnects = 0

    def adopt_specs(self, other: StationLink) -> None:
        """Know the configs ``other`` sent (a restarted server resends the current one)."""
        self._specs = dict(other._specs)

    async def start(self) -> None:
        self._queue = self.hub.subscribe(pipeline_only=True)
        self._runner, self.port = await start_server(self.app, self.host, self.port)
        try:
            from dynmarker.transports.web_routes import set_display_url

            set_display_url(self.app, self.display_url)
        except (ImportError, KeyError):
            pass  # the browser pages are not in this build
        self._task = asyncio.create_task(self._pump(), name="sim-station-events")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        with contextlib.suppress(Exception):
            await self.hub.aclose()
        if self._runner is not None:
            await self._runner.cleanup()

    @property
    def agent_url(self) -> str:
        """What a headless agent is given (WebSocket)."""
        return display_ws_url(self.host, self.port, self.token)

    @property
    def display_url(self) -> str:
        """What a browser opens (the display page)."""
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{h}:{self.port}/display?token={self.token}"

    @property
    def operator_url(self) -> str:
        """The operator page (camera, detections), with the token it needs."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::", "") else self.host
        h = f"[{host}]" if ":" in host else host
        return f"http://{h}:{self.port}/?token={self.token}"

    @property
    def connected(self) -> bool:
        """The controlling display is admitted and clock-synced."""
        return any(d.controlling and d.clock_offset_s is not None for d in self.hub.displays())

    @property
    def screen(self) -> ScreenGeometry | None:
        """The controlling display's screen (the one the station models)."""
        for d in self.hub.displays():
            if d.controlling:
                return d.screen
        return None

    def show(self, config_id: int, spec: MarkerSpec) -> int | None:
        """Show a config on the displays; returns the config id (the hub keeps the seqs),
        or None when the controlling display cannot show it: the policy reported
        ShowNotShown (and logged it) instead, and the sim goes on."""
        self._specs[config_id] = spec
        try:
            return self.hub.show(spec, config_id)
        except SpecDoesNotFitError:
            return None

    def spec_of_config(self, config_id: int) -> MarkerSpec | None:
        return self._specs.get(config_id)

    async def _pump(self) -> None:
        assert self._queue is not None
        while True:
            first = await self._queue.get()
            batch = [first]
            while not self._queue.empty():
                batch.append(self._queue.get_nowait())
            events = []
            for hub_event in batch:
                if isinstance(hub_event.event, DisplayDisconnected):
                    self.n_disconnects += 1
                events.append(hub_event.event)
            self.on_events(events)
