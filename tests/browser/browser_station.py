"""What the browser tests need: chromium via Playwright, and a real station on 127.0.0.1.

``TestStation`` runs the station's own aiohttp app (``transports.server.make_app``
with a ``DisplayHub``, which adds the web routes) on an ephemeral port and
records every session event the hub publishes.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from aiohttp import web

from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.events import DisplayConnected
from dynmarker.protocol.station_session import StationTimings
from dynmarker.transports.display_hub import ChangeRecord, DisplayHub
from dynmarker.transports.server import make_app, start_server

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
async def launched_browser(extra_args: tuple[str, ...] = ()):
    from playwright.async_api import async_playwright

    path = chromium_path()
    async with async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=path, args=[*CHROMIUM_ARGS, *extra_args])
        try:
            yield browser
        finally:
            await browser.close()


class TestStation:
    """The station's own server (``make_app`` + ``DisplayHub``) on 127.0.0.1, events recorded."""

    __test__ = False  # not a pytest class

    def __init__(self, port: int = 0, public_hosts: tuple[str, ...] = ()) -> None:
        self.port = port
        self.hub = DisplayHub(timings=StationTimings(ping_interval_s=0.5))
        # public_hosts: names the page may use besides 127.0.0.1 (the Host allow-list).
        self.app = make_app(self.hub, public_hosts=public_hosts)
        self.runner: web.AppRunner | None = None
        self.events: list[Any] = []  # every session event of every display, in order
        self._queue = self.hub.subscribe()
        self._pump_task: asyncio.Task | None = None
        self._changed = asyncio.Condition()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    async def start(self) -> TestStation:
        self.runner, self.port = await start_server(self.app, "127.0.0.1", self.port)
        self._pump_task = asyncio.create_task(self._pump())
        return self

    async def stop(self) -> None:
        if self._pump_task is not None:
            self._pump_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pump_task
        if self.runner is not None:
            await self.runner.cleanup()
            self.runner = None

    # --- driving the display -------------------------------------------------

    def show(self, config_id: int, spec) -> int:
        """Command ``spec`` as config ``config_id`` (every display, and any that connects later)."""
        return self.hub.show(spec, config_id)

    async def wait_for(self, predicate, timeout_s: float = 10.0):
        """Wait until ``predicate()`` returns something truthy; return it."""
        async with self._changed:
            await asyncio.wait_for(self._changed.wait_for(predicate), timeout_s)
        return predicate()

    async def wait_displayed(self, config_id: int, timeout_s: float = 10.0) -> ChangeRecord:
        return await self.hub.wait_displayed(config_id, timeout_s)

    def hellos(self) -> list[DisplayConnected]:
        return [e for e in self.events if isinstance(e, DisplayConnected)]

    async def wait_open(self, n_sessions: int = 1, timeout_s: float = 10.0) -> DisplayConnected:
        """Wait for the ``n_sessions``-th hello and a clock-synced display; return that hello."""
        await self.wait_for(lambda: len(self.hellos()) >= n_sessions, timeout_s)
        hello = self.hellos()[n_sessions - 1]
        await self.hub.wait_for_display(timeout_s, hello.display_id)
        return hello

    def connection(self):
        """The (single) connected display's DisplayConnection."""
        (conn,) = [c for c in self.hub.connections.values() if c.session.is_open]
        return conn

    async def _pump(self) -> None:
        while True:
            hub_event = await self._queue.get()
            self.events.append(hub_event.event)
            async with self._changed:
                self._changed.notify_all()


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
