"""The web display side of ``dynmarker-station run``: the station server on its own loop.

The run loop is a plain thread (camera reader → pipeline → vehicle); the
station's aiohttp server (``transports.server.make_app`` with a
``DisplayHub``, the display and operator pages) runs on an asyncio loop in a
background thread, so a slow WebSocket never stalls perception and a slow
frame never stalls the displays. The two meet in three calls, each short:

* ``show(cmd, now)`` runs ``hub.show`` on the loop (never waits on a socket);
* ``poll_events()`` drains the hub's session events gathered since the last
  frame (the run loop applies them at frame boundaries, which a replay can
  then reproduce exactly);
* ``publish(...)`` feeds the operator page (thread-safe, never blocks).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.events import DisplayConnected, ShowDisplayed, ShowRejected
from dynmarker.transports.access import check_bind, make_token
from dynmarker.transports.display_hub import DisplayDisconnected, DisplayHub
from dynmarker.transports.server import display_ws_url, make_app, start_server


class ShowRefusedError(RuntimeError):
    """The display answered a show with an error (e.g. the marker does not fit its screen)."""


@dataclass
class ShowSent:
    seq: int
    config_id: int
    t0_s: float


def lan_address() -> str:
    """This machine's address on its default route (no packet is sent), else its hostname."""
    with contextlib.suppress(OSError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.connect(("192.0.2.1", 9))  # TEST-NET-1: routing lookup only
        return s.getsockname()[0]
    return socket.gethostname()


class WebDisplay:
    """The station server for a real run; the displays that connect to it show the marker."""

    kind = "web"

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        *,
        token: str | None = None,
        allow_insecure_bind: bool = False,
        public_address: str | None = None,
        clock=time.monotonic,
    ) -> None:
        self.host = host
        #: HOST[:PORT] a tablet reaches us at, when it is not our bind address
        #: (a container behind a published port); None: derived.
        self.public_address = public_address
        self.port = port
        self.token = token or make_token()
        warning = check_bind(host, self.token, allow_insecure_bind)
        if warning:
            print(warning, file=sys.stderr)
        self.clock = clock
        self.hub: DisplayHub | None = None
        self.app = None
        self.feed = None
        self.screen: ScreenGeometry | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner = None
        self._events: deque = deque(maxlen=10_000)
        # Guards _events; notified at each event, for wait_until_shown.
        self._events_lock = threading.Condition()
        self._pump_task = None
        self.n_disconnects = 0

    # --- URLs -------------------------------------------------------------------

    @property
    def _public_host(self) -> str:
        return lan_address() if self.host in ("0.0.0.0", "::", "") else self.host

    @property
    def _public_netloc(self) -> str:
        if self.public_address:
            return self.public_address
        h = self._public_host
        h = f"[{h}]" if ":" in h else h
        return f"{h}:{self.port}"

    @property
    def display_url(self) -> str:
        return f"http://{self._public_netloc}/display?token={self.token}"

    @property
    def operator_url(self) -> str:
        """The operator page (camera, detections), with the token it needs."""
        return f"http://{self._public_netloc}/?token={self.token}"

    @property
    def agent_url(self) -> str:
        return display_ws_url(self._public_host, self.port, self.token)

    # --- life cycle ---------------------------------------------------------------

    def start(self) -> None:
        """Start the server thread; returns once it listens (raises OSError if it cannot)."""
        self._loop = asyncio.new_event_loop()
        ready = threading.Event()
        failure: list[BaseException] = []

        def main() -> None:
            asyncio.set_event_loop(self._loop)
            try:
                self._loop.run_until_complete(self._start())
            except BaseException as exc:  # reported to the caller below
                failure.append(exc)
                ready.set()
                return
            ready.set()
            self._loop.run_forever()

        self._thread = threading.Thread(target=main, name="station-server", daemon=True)
        self._thread.start()
        ready.wait()
        if failure:
            raise failure[0]

    async def _start(self) -> None:
        self.hub = DisplayHub(clock=self.clock)
        # The name a tablet uses behind a published port must pass the Host check too.
        public = [self.public_address.rsplit(":", 1)[0].strip("[]")] if self.public_address else []
        self.app = make_app(self.hub, token=self.token, public_hosts=public)
        queue = self.hub.subscribe(pipeline_only=True)  # what the policy reports
        self._runner, self.port = await start_server(self.app, self.host, self.port)
        with contextlib.suppress(ImportError, KeyError):
            from dynmarker.transports.web_routes import operator_feed, set_display_url

            set_display_url(self.app, self.display_url)
            self.feed = operator_feed(self.app)
        self._pump_task = asyncio.get_running_loop().create_task(self._pump(queue))

    async def _pump(self, queue) -> None:
        while True:
            hub_event = await queue.get()
            ev = hub_event.event
            if isinstance(ev, DisplayDisconnected):
                self.n_disconnects += 1
            if isinstance(ev, ShowDisplayed) and self.feed is not None:
                self.feed.publish_change(
                    {
                        "config_id": ev.config_id,
                        "t0_s": ev.t0_s,
                        "tb_s": ev.tb_s,
                        "tc_s": ev.tc_s,
                        "d_ms_s": ev.d_ms_s,
                        "d_mu_s": ev.d_mu_s,
                    }
                )
            with self._events_lock:
                self._events.append(ev)
                self._events_lock.notify_all()

    def _call(self, fn, *args, timeout_s: float = 5.0):
        async def run():
            return fn(*args)

        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(timeout_s)

    def wait_for_display(self, timeout_s: float) -> ScreenGeometry:
        """Block until a display is connected and clock-synced; its screen geometry."""
        fut = asyncio.run_coroutine_threadsafe(
            self.hub.wait_for_display(timeout_s=timeout_s), self._loop
        )
        info = fut.result(timeout_s + 5.0)
        self.screen = info.screen
        return info.screen

    def wait_until_shown(self, config_id: int, timeout_s: float) -> ShowDisplayed:
        """Block until the controlling display reports ``config_id`` on screen; its event.

        The event stays queued for ``poll_events``: the run loop applies it at its
        first frame, like any other, so a replay applies it there too. Raises
        ShowRefusedError if the display refused the show, TimeoutError if nothing
        came within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        with self._events_lock:
            while True:
                for ev in self._events:
                    if isinstance(ev, ShowDisplayed) and ev.config_id == config_id:
                        return ev
                    if isinstance(ev, ShowRejected) and ev.config_id == config_id:
                        raise ShowRefusedError(f"{ev.code}: {ev.message}")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"config {config_id} not displayed within {timeout_s:g} s")
                self._events_lock.wait(remaining)

    def close(self) -> None:
        if self._loop is None:
            return

        async def stop():
            if self._pump_task is not None:
                self._pump_task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await self._pump_task
            with contextlib.suppress(Exception):
                await self.hub.aclose()
            if self._runner is not None:
                await self._runner.cleanup()

        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(stop(), self._loop).result(10.0)
        self._loop.call_soon_threadsafe(self._loop.stop)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._loop = None

    # --- the run loop's side ---------------------------------------------------------

    def show(self, cmd, now_s: float) -> ShowSent:
        """Send a marker change to the displays. The hub keys changes by config id."""

        def send():
            t0 = self.clock()
            self.hub.show(cmd.displayed_spec, cmd.config_id)
            return t0

        t0 = self._call(send)
        if self.feed is not None:
            self.feed.publish_marker(
                commanded={"config_id": cmd.config_id, "spec": cmd.displayed_spec}
            )
        return ShowSent(cmd.config_id, cmd.config_id, t0)

    def poll_events(self, frame_index: int, now_s: float) -> list:
        with self._events_lock:
            out = [e for e in self._events if not isinstance(e, DisplayConnected)]
            self._events.clear()
        if self.feed is not None:
            for ev in out:
                if isinstance(ev, ShowDisplayed):
                    self.feed.publish_marker(displayed={"config_id": ev.config_id})
        return out

    def publish(self, frame, res, latency_s: float | None) -> None:
        """The operator page: the camera frame, the detection and the controllers' state."""
        if self.feed is None:
            return
        self.feed.publish_image(frame.image, frame.t_capture_s)
        self.feed.publish_detection(res.detection, frame.t_capture_s)
        state = {
            "phase": res.phase,
            "family": res.family,
            "config_id": res.config_id,
            "invalidated": res.invalidated,
            "distance_m": res.distance_m,
            "height_m": res.height_est_m,
        }
        if latency_s is not None:
            state["video_latency_ms"] = round(latency_s * 1000.0, 1)
        self.feed.publish_state(state)
