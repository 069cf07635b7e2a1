"""The headless display agent: a websockets client that behaves like a real screen.

It says hello, renders every new show into its framebuffer with the same
renderer the browser reproduces, acks ``received`` at once and ``displayed``
at the next tick of its refresh clock after the frame is ready (refresh 0:
at once), answers pings, and reconnects with backoff when the station goes
away. Its clock is ``time.monotonic() + clock_offset_s`` (tests give it an
offset the station must find). A beacon blinks its code after its first
frame on the same refresh clock (``beacon_blink``; ``beacon_flips`` logs each
state change), as the browser page does. Usable in-process: ``await agent.run()``.

``truth_addr`` (simulator only): every presented frame is also reported as
one UDP datagram to that local address — ``{"config_id", "seq",
"t_presented_s"}`` with the *true* instant on the host's monotonic clock —
so the real-time simulator can score against ground truth. It is a channel
beside the protocol: the station's sessions never see it.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import socket
import ssl
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import websockets
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidStatus, InvalidURI

from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Beacon, MarkerSpec
from dynmarker.protocol import close_codes
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ErrorReceived, ShowRequested, Welcomed
from dynmarker.transports.backoff import backoff
from dynmarker.transports.beacon_blink import BeaconFlip, blink

log = logging.getLogger("dynmarker.display")

DEFAULT_SCREEN = ScreenGeometry(width_px=1280, height_px=720, px_per_mm=4.0)
#: The station refuses frames above 256 KiB with an error; accept up to 4 MiB
#: so an oversized one is refused politely rather than killing the socket.
MAX_FRAME_BYTES = 4 * 1024 * 1024
_MAX_PENDING_DUMPS = 64
_FATAL_ERROR_CODES = {"unsupported_version", "unauthorized"}


class AgentFatalError(Exception):
    """Reconnecting cannot help (wrong URL, token, protocol version): stop and say why."""


@dataclass(frozen=True)
class DisplayedFrame:
    """One presented frame: the show it answers and its presentation time (agent clock, s)."""

    seq: int
    config_id: int
    spec: MarkerSpec
    t_display_s: float


class DisplayAgent:
    """A headless display. ``framebuffer`` is what the screen shows now, shape (H, W) uint8."""

    def __init__(
        self,
        url: str,
        *,
        display_id: str = "headless-1",
        screen: ScreenGeometry = DEFAULT_SCREEN,
        refresh_hz: float = 60.0,
        dump_dir: Path | str | None = None,
        clock_offset_s: float = 0.0,
        reconnect: bool = True,
        max_retries: int | None = None,
        delays: Callable[[], Iterator[float]] | None = None,
        log_max: int = 100_000,
        render_cache: int = 32,
        ssl_context: ssl.SSLContext | None = None,
        truth_addr: tuple[str, int] | None = None,
    ) -> None:
        if refresh_hz < 0 or not math.isfinite(refresh_hz):
            raise ValueError(f"refresh_hz must be >= 0, got {refresh_hz}")
        self.url = url
        self.display_id = display_id
        self.screen = screen
        self.refresh_hz = refresh_hz
        self.dump_dir = Path(dump_dir) if dump_dir is not None else None
        self.clock_offset_s = clock_offset_s
        self.reconnect = reconnect
        self.max_retries = max_retries
        self.ssl_context = ssl_context
        self._delays = delays or (lambda: backoff())
        self.framebuffer = np.full((screen.height_px, screen.width_px), 255, dtype=np.uint8)
        self.displayed_log: deque[DisplayedFrame] = deque(maxlen=log_max)
        #: A shown beacon's state changes after its first frame (``beacon_blink``).
        self.beacon_flips: deque[BeaconFlip] = deque(maxlen=log_max)
        self._blink_task: asyncio.Task | None = None
        self.session: DisplaySession | None = None
        self.welcomed = asyncio.Event()
        self.n_connections = 0
        self.n_renders = 0
        self.n_dumps_skipped = 0
        self._cache: OrderedDict[MarkerSpec, np.ndarray] = OrderedDict()
        self._cache_max = render_cache
        self._ws: ClientConnection | None = None
        self._ready: tuple[ShowRequested, np.ndarray] | None = None
        self._present_task: asyncio.Task | None = None
        self._render_task: asyncio.Task | None = None
        self._pending_render: ShowRequested | None = None
        self._stopping = False
        self._dump_tasks: set[asyncio.Task] = set()
        self.truth_addr = truth_addr
        self._truth_sock: socket.socket | None = None
        if truth_addr is not None:
            self._truth_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._truth_sock.setblocking(False)

    def now(self) -> float:
        """The agent's clock, s: monotonic plus the configured offset."""
        return time.monotonic() + self.clock_offset_s

    def stop(self) -> None:
        """Ask run() to return after closing the socket."""
        self._stopping = True
        if self._ws is not None:
            asyncio.ensure_future(self._ws.close())

    async def run(self) -> None:
        """Connect, serve, reconnect with backoff until stop(). Raises AgentFatalError."""
        delays = self._delays()
        failures = 0
        while not self._stopping:
            try:
                await self._serve_once()
                delays = self._delays()  # a session happened: start the backoff afresh
                failures = 0
                if self._stopping or not self.reconnect:
                    return
                why = "station closed the connection"
            except AgentFatalError:
                raise
            except InvalidURI as exc:
                raise AgentFatalError(
                    f"wrong URL {self.url!r}: {exc}; expected ws://HOST:PORT/ws/display?token=..."
                ) from None
            except InvalidStatus as exc:
                status = exc.response.status_code
                raise AgentFatalError(
                    f"{self.url} answered HTTP {status} instead of a WebSocket upgrade; "
                    "is the path /ws/display and is this a dynmarker station?"
                ) from None
            except ssl.SSLCertVerificationError as exc:
                raise AgentFatalError(
                    f"{self.url}: the station's certificate is not trusted ({exc.verify_message}); "
                    "pass its certificate with --ca-file (for --tls auto it is station.crt in "
                    "the station's cache directory)"
                ) from None
            except ConnectionRefusedError:
                why = f"cannot connect to {self.url}: connection refused (is the station running?)"
            except (OSError, TimeoutError, websockets.exceptions.InvalidHandshake) as exc:
                why = f"cannot connect to {self.url}: {exc or type(exc).__name__}"
            except ConnectionClosed as exc:
                self._check_close(exc)
                why = f"connection lost: {exc}"
            failures += 1
            if not self.reconnect or (self.max_retries is not None and failures > self.max_retries):
                raise AgentFatalError(why)
            delay = next(delays)
            log.warning("%s; retrying in %.1f s", why, delay)
            await asyncio.sleep(delay)

    # --- one connection -------------------------------------------------------

    async def _serve_once(self) -> None:
        async with connect(
            self.url,
            max_size=MAX_FRAME_BYTES,
            open_timeout=5,
            ping_interval=5,
            ping_timeout=10,
            compression=None,  # tiny frames: deflate costs more latency than it saves bytes
            **({"ssl": self.ssl_context} if self.ssl_context is not None else {}),
        ) as ws:
            self._ws = ws
            self.n_connections += 1
            self.session = DisplaySession(
                self.display_id, self.screen, self.now(), refresh_hz=self.refresh_hz
            )
            timer = asyncio.create_task(self._timer(ws))
            try:
                await self._flush(ws)
                async for text in ws:
                    await self.data_received(ws, text)
            except ConnectionClosed as exc:
                self._check_close(exc)
                raise
            finally:
                timer.cancel()
                for task in (self._present_task, self._render_task, self._blink_task):
                    if task is not None:
                        task.cancel()
                self._ready = None
                self._pending_render = None
                self.welcomed.clear()
                self._ws = None
            self._check_close_code(ws.close_code, ws.close_reason)

    async def data_received(self, ws: ClientConnection, text: str | bytes) -> None:
        assert self.session is not None
        if isinstance(text, bytes):  # a binary frame: refused, never parsed (PROTOCOL.md)
            self.session.receive_binary(self.now())
        else:
            self.session.receive_text(text, self.now())
        events = self.session.events_received()
        for event in events:
            self._handle(event)  # may present at once: its ack goes out with this flush
        await self._flush(ws)

    def _handle(self, event: object) -> None:
        if isinstance(event, Welcomed):
            log.info(
                "welcomed by the station as %s (session %s)", event.display_id, event.session_id
            )
            self.welcomed.set()
        elif isinstance(event, ShowRequested):
            cached = self._cache.get(event.spec)
            if cached is not None:
                self._cache.move_to_end(event.spec)
                self._frame_ready(event, cached)
            elif self._render_task is None or self._render_task.done():
                self._render_task = asyncio.create_task(self._render(event))
            else:
                self._pending_render = event  # picked up when the running render ends
        elif isinstance(event, ErrorReceived):
            if event.code in _FATAL_ERROR_CODES:
                self._fatal = AgentFatalError(self._explain(event))
                if self._ws is not None:
                    asyncio.ensure_future(self._ws.close())
            else:
                log.warning("station reports error %s: %s", event.code, event.message)

    @staticmethod
    def _explain(event: ErrorReceived) -> str:
        if event.code == "unsupported_version":
            return f"incompatible protocol version: the station says: {event.message}"
        return f"refused by the station ({event.code}): {event.message}"

    async def _render(self, event: ShowRequested) -> None:
        while True:
            # Rendering 1080p takes tens of ms: off the loop, so pings stay timely.
            image = await asyncio.to_thread(render, event.spec, self.screen)
            image.setflags(write=False)
            self.n_renders += 1
            self._cache[event.spec] = image
            while len(self._cache) > self._cache_max:
                self._cache.popitem(last=False)
            if self.session is not None and event.seq == self.session.current_seq:
                self._frame_ready(event, image)
                if self._ws is not None:
                    await self._flush(self._ws)
            nxt, self._pending_render = self._pending_render, None
            if nxt is None:
                return
            event = nxt

    def _frame_ready(self, event: ShowRequested, image: np.ndarray) -> None:
        self._ready = (event, image)
        if self.refresh_hz == 0:
            self._present()
        elif self._present_task is None or self._present_task.done():
            self._present_task = asyncio.create_task(self._present_at_next_tick())

    async def _present_at_next_tick(self) -> None:
        period = 1.0 / self.refresh_hz
        now = self.now()
        tick = math.floor(now / period + 1) * period  # vsync instants on the agent's clock
        await asyncio.sleep(max(0.0, tick - now))
        self._present()
        if self._ws is not None:
            await self._flush(self._ws)

    def _present(self) -> None:
        if self._ready is None or self.session is None or self._ws is None:
            return
        event, image = self._ready
        self._ready = None
        if self._blink_task is not None:
            self._blink_task.cancel()  # the next show replaces a blinking beacon at once
            self._blink_task = None
        np.copyto(self.framebuffer, image)
        t_true = time.monotonic()
        t = t_true + self.clock_offset_s
        if isinstance(event.spec, Beacon):
            # The beacon's chip 0 is on screen now; the rest of its code follows on
            # the refresh clock from this presentation instant (the ack's time).
            self._blink_task = asyncio.create_task(
                blink(
                    event.spec,
                    self.screen,
                    self.framebuffer,
                    t,
                    self.refresh_hz,
                    self.now,
                    self.beacon_flips,
                )
            )
        self._report_truth(event, t_true)
        self.session.presented(event.seq, t)
        self.displayed_log.append(DisplayedFrame(event.seq, event.config_id, event.spec, t))
        log.debug("displayed seq %d config %d (%s)", event.seq, event.config_id, event.spec.kind)
        if self.dump_dir is not None:
            if len(self._dump_tasks) >= _MAX_PENDING_DUMPS:
                self.n_dumps_skipped += 1  # the disk is slower than the changes: bounded
                log.warning("disk too slow: frame %d not dumped", event.seq)
                return
            task = asyncio.create_task(asyncio.to_thread(self._dump, event, image))
            self._dump_tasks.add(task)
            task.add_done_callback(self._dump_tasks.discard)

    def _report_truth(self, event: ShowRequested, t_true_s: float) -> None:
        """The simulator's truth channel: the real presentation instant (host monotonic)."""
        if self._truth_sock is None or self.truth_addr is None:
            return
        msg = {"config_id": event.config_id, "seq": event.seq, "t_presented_s": t_true_s}
        with contextlib.suppress(OSError):  # a full socket buffer loses one record, not the run
            self._truth_sock.sendto(json.dumps(msg).encode(), self.truth_addr)

    def _dump(self, event: ShowRequested, image: np.ndarray) -> None:
        import cv2

        assert self.dump_dir is not None
        self.dump_dir.mkdir(parents=True, exist_ok=True)
        path = self.dump_dir / f"{event.seq:06d}_config{event.config_id}.png"
        ok, png = cv2.imencode(".png", image)
        if not ok:
            log.error("could not encode frame %d as PNG", event.seq)
            return
        # Write then rename, so a reader never sees a half-written PNG (nor a *.png temp).
        tmp = path.with_name(f".{path.name}.part")
        try:
            tmp.write_bytes(png.tobytes())
            tmp.replace(path)
        except OSError as exc:
            log.error("could not write %s: %s", path, exc)

    async def _timer(self, ws: ClientConnection) -> None:
        assert self.session is not None
        while True:
            deadline = self.session.get_timer()
            if deadline is None:
                await asyncio.sleep(0.5)  # only the hello has a timer; re-check rarely
                continue
            await asyncio.sleep(max(0.0, deadline - self.now()))
            self.session.handle_timer(self.now())
            await self._flush(ws)

    async def _flush(self, ws: ClientConnection) -> None:
        assert self.session is not None
        for text in self.session.texts_to_send():
            await ws.send(text)

    _fatal: AgentFatalError | None = None

    def _check_close(self, exc: ConnectionClosed) -> None:
        rcvd = exc.rcvd
        if rcvd is not None:
            self._check_close_code(rcvd.code, rcvd.reason)
        elif self._fatal is not None:
            raise self._fatal

    def _check_close_code(self, code: int | None, reason: str | None) -> None:
        if self._fatal is not None:
            raise self._fatal
        if code in close_codes.FATAL_CLOSE_CODES:
            raise AgentFatalError(f"station closed the connection with {code}: {reason}")


async def run_agent_until(agent: DisplayAgent, stop: asyncio.Event) -> None:
    """Run ``agent`` until ``stop`` is set (handy in tests and the demo)."""
    task = asyncio.create_task(agent.run())
    await stop.wait()
    agent.stop()
    with contextlib.suppress(asyncio.CancelledError):
        await task
