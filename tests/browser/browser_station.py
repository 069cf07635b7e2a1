"""What the browser tests need: chromium via Playwright, and a real station on 127.0.0.1.

``TestStation`` is a small aiohttp app around the real StationSession and the
real web routes (``add_web_routes``): one display connection at a time, the
current marker re-shown to every new connection (what the station does after
a restart), every protocol event recorded. It exists because the browser is
the thing under test here; the station's own server has its own tests.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from aiohttp import WSMsgType, web

from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.events import ShowDisplayed
from dynmarker.protocol.station_session import StationSession
from dynmarker.transports.web_routes import add_web_routes

CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium_path() -> str:
    """Debian's chromium, or skip (fail when DYNMARKER_REQUIRE_BROWSER=1, as in CI)."""
    path = os.environ.get("DYNMARKER_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
    missing = None
    if not Path(path).is_file():
        missing = f"no chromium at {path}"
    else:
        try:
            import playwright.async_api  # noqa: F401
        except ImportError:
            missing = "the playwright Python package is not installed (pip install -e '.[test]')"
    if missing is not None:
        message = (
            f"browser tests need a real chromium: {missing}. Install it with "
            "`sudo apt-get install chromium` (Debian/Ubuntu) or set DYNMARKER_CHROMIUM."
        )
        if os.environ.get("DYNMARKER_REQUIRE_BROWSER") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return path


@contextlib.asynccontextmanager
async def launched_browser():
    from playwright.async_api import async_playwright

    path = chromium_path()
    async with async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=path, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            await browser.close()


class TestStation:
    """A real aiohttp server on 127.0.0.1 with the web routes and StationSession."""

    __test__ = False  # not a pytest class

    def __init__(self, port: int = 0) -> None:
        self.port = port
        self.app = web.Application()
        add_web_routes(self.app)
        self.app.router.add_get("/ws/display", self._ws_display)
        self.runner: web.AppRunner | None = None
        self.session: StationSession | None = None
        self.ws: web.WebSocketResponse | None = None
        self.events: list[tuple[StationSession, Any]] = []  # (session, event)
        self.hellos: list[Any] = []
        self.received_texts: list[str] = []
        self.current: tuple[int, Any] | None = None  # (config_id, spec) the station wants shown
        self._changed = asyncio.Condition()
        self._wake = asyncio.Event()
        self._n_sessions = 0

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    async def start(self) -> TestStation:
        self.runner = web.AppRunner(self.app, shutdown_timeout=1.0)
        await self.runner.setup()
        site = web.TCPSite(self.runner, "127.0.0.1", self.port)
        await site.start()
        self.port = site._server.sockets[0].getsockname()[1]
        return self

    async def stop(self) -> None:
        if self.ws is not None:
            await self.ws.close(code=1001, message=b"station shutting down")
        if self.runner is not None:
            await self.runner.cleanup()

    # --- driving the display -------------------------------------------------

    def show(self, config_id: int, spec) -> int:
        """Command ``spec`` as config ``config_id`` on the connected display; returns the seq."""
        self.current = (config_id, spec)
        assert self.session is not None and self.session.is_open, "no display connected"
        seq = self.session.show(config_id, spec, time.monotonic())
        self._flush_soon()
        return seq

    async def wait_for(self, predicate, timeout_s: float = 10.0):
        """Wait until ``predicate()`` returns something truthy; return it."""
        async with self._changed:
            await asyncio.wait_for(self._changed.wait_for(predicate), timeout_s)
        return predicate()

    async def wait_displayed(self, seq: int, timeout_s: float = 10.0) -> ShowDisplayed:
        def found():
            for session, ev in self.events:
                if isinstance(ev, ShowDisplayed) and ev.seq == seq and session is self.session:
                    return ev
            return None

        return await self.wait_for(found, timeout_s)

    async def wait_open(self, n_sessions: int = 1, timeout_s: float = 10.0) -> StationSession:
        """Wait for the ``n_sessions``-th display connection to be open; return its session."""

        def is_open():
            s = self.session
            return self._n_sessions >= n_sessions and s is not None and s.is_open

        await self.wait_for(is_open, timeout_s)
        assert self.session is not None
        return self.session

    # --- the WebSocket endpoint ----------------------------------------------

    def _flush_soon(self) -> None:
        self._wake.set()

    async def _ws_display(self, request: web.Request) -> web.StreamResponse:
        ws = web.WebSocketResponse()
        await ws.prepare(request)
        self._n_sessions += 1
        session = StationSession(f"s{self._n_sessions}", time.monotonic())
        self.session, self.ws = session, ws
        timer = asyncio.create_task(self._timers(session, ws))
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                self.received_texts.append(msg.data)
                was_open = session.is_open
                session.receive_text(msg.data, time.monotonic())
                if session.hello is not None and not was_open and session.is_open:
                    self.hellos.append(session.hello)
                    if self.current is not None:  # resume the current marker
                        session.show(*self.current, time.monotonic())
                await self._pump(session, ws)
                if session.closing:
                    await ws.close(code=session.close_code, message=session.close_reason.encode())
        finally:
            timer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await timer
        return ws

    async def _pump(self, session: StationSession, ws: web.WebSocketResponse) -> None:
        for text in session.texts_to_send():
            if not ws.closed:
                await ws.send_str(text)
        # Remember which session an event came from: seqs restart per connection.
        new = [(session, ev) for ev in session.events_received()]
        if new:
            self.events.extend(new)
            async with self._changed:
                self._changed.notify_all()

    async def _timers(self, session: StationSession, ws: web.WebSocketResponse) -> None:
        while not ws.closed:
            t = session.get_timer()
            delay = 0.05 if t is None else max(0.0, min(0.05, t - time.monotonic()))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), delay)
            self._wake.clear()
            now = time.monotonic()
            t = session.get_timer()
            if t is not None and now >= t:
                session.handle_timer(now)
            await self._pump(session, ws)


# --- page instrumentation and read-back ------------------------------------

#: Injected before the page's scripts: an independent record of rAF callbacks,
#: canvas writes and socket sends, all in performance.now() milliseconds.
INSTRUMENT_JS = """
(() => {
  const log = { raf: [], put: [], send: [] };
  window.__dm = log;
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((ts) => {
    log.raf.push(performance.now());
    if (log.raf.length > 20000) log.raf.splice(0, 10000);
    return cb(ts);
  });
  const put = CanvasRenderingContext2D.prototype.putImageData;
  CanvasRenderingContext2D.prototype.putImageData = function (...args) {
    const r = put.apply(this, args);
    log.put.push(performance.now());
    return r;
  };
  const send = WebSocket.prototype.send;
  WebSocket.prototype.send = function (data) {
    log.send.push([performance.now(), String(data)]);
    return send.call(this, data);
  };
})();
"""

#: The canvas's red channel, base64: the page draws grey, so R = G = B.
READ_CANVAS_JS = """
() => {
  const c = document.getElementById('screen');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let grey = new Uint8Array(c.width * c.height);
  let notGrey = 0;
  for (let k = 0, j = 0; k < grey.length; k++, j += 4) {
    grey[k] = d[j];
    if (d[j] !== d[j + 1] || d[j] !== d[j + 2] || d[j + 3] !== 255) notGrey++;
  }
  let s = '';
  for (let k = 0; k < grey.length; k += 8192) {
    s += String.fromCharCode(...grey.subarray(k, k + 8192));
  }
  return { width: c.width, height: c.height, b64: btoa(s), notGrey };
}
"""


async def read_canvas(page) -> np.ndarray:
    """The page's canvas as uint8 (H, W); asserts every pixel is opaque grey."""
    got = await page.evaluate(READ_CANVAS_JS)
    assert got["notGrey"] == 0, f"{got['notGrey']} canvas pixels are not opaque grey"
    grey = np.frombuffer(base64.b64decode(got["b64"]), dtype=np.uint8)
    return grey.reshape(got["height"], got["width"])


def expected_image(spec, screen: ScreenGeometry) -> np.ndarray:
    return render(spec, screen)


def assert_same_image(got: np.ndarray, want: np.ndarray, what: str) -> None:
    assert got.shape == want.shape, f"{what}: canvas {got.shape} vs render {want.shape}"
    diff = np.argwhere(got != want)
    assert diff.size == 0, f"{what}: {len(diff)} pixels differ, first (y, x): {diff[:5].tolist()}"
