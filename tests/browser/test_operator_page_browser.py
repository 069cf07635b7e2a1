"""The operator page at / in a real chromium, fed through the station's OperatorFeed.

Also the display page over HTTPS (``--tls auto`` certificate): a secure
context, so the Screen Wake Lock API is there, and the socket is wss://.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from browser_station import INSTRUMENT_JS, TestStation, launched_browser, read_canvas

from dynmarker.geometry.transforms import make_T, rot_z
from dynmarker.markers.render import render
from dynmarker.markers.specs import ArucoBoard, WhyCon
from dynmarker.transports.display_hub import DisplayHub
from dynmarker.transports.server import make_app, start_server
from dynmarker.transports.tls import make_ssl_context
from dynmarker.transports.web_routes import operator_feed
from dynmarker.vision.results import Detection

pytestmark = pytest.mark.browser


def _camera_jpeg() -> bytes:
    img = np.full((240, 320, 3), 90, np.uint8)
    cv2.rectangle(img, (100, 60), (220, 180), (255, 255, 255), -1)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


async def test_operator_page_shows_camera_detections_markers_timeline_and_plot() -> None:
    station = await TestStation().start()
    feed = operator_feed(station.app)
    try:
        async with launched_browser() as browser:
            page = await browser.new_page(viewport={"width": 1200, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            await page.goto(f"{station.base_url}/")
            await page.wait_for_function(
                "() => document.getElementById('conn').textContent === 'connected'"
            )

            board = ArucoBoard(ids=(1, 2), cols=2, marker_length_mm=40.0, separation_mm=5.0)
            feed.publish_marker(commanded={"config_id": 5, "spec": board})
            feed.publish_marker(
                displayed={
                    "config_id": 4,
                    "spec": WhyCon(outer_diameter_mm=120, inner_diameter_mm=50),
                }
            )
            feed.publish_state({"mode": "descend", "family": "aruco_board", "height_m": 1.234})
            feed.publish_pose(3.5, [0.01, -0.02, 1.2], yaw_rad=0.1)
            for k in range(3):
                feed.publish_change(
                    {
                        "config_id": 3 + k,
                        "kind": "whycon",
                        "t0_s": 1.0 + k,
                        "d_ms_s": 0.030 + k / 1000,
                        "d_mu_s": 0.041,
                        "d_cl_s": 0.2,
                        "invalidated_frames": 1,
                    }
                )
            feed.publish_frame(_camera_jpeg(), 3.4, 320, 240)
            corners = np.array([[100, 60], [220, 60], [220, 180], [100, 180]], dtype=float)
            feed.publish_detection(
                Detection(
                    3.4,
                    "aruco_board",
                    make_T(rot_z(0.0), np.array([0.0, 0.0, 1.2])),
                    config_id=5,
                    image_points_px=corners,
                )
            )

            await page.wait_for_function(
                "() => document.querySelectorAll('#timeline tbody tr').length === 3"
            )
            first_row = await page.locator("#timeline tbody tr").first.inner_text()
            assert first_row.split("\t")[:5] == [
                "5",
                "whycon",
                "3.000",
                "–",
                "32.0",
            ]  # newest first
            assert "descend" in await page.locator("#state").inner_text()
            assert await page.locator("#m-commanded td").nth(0).inner_text() == "5"
            assert "2×1 × 40.0 mm" in await page.locator("#m-commanded").inner_text()
            assert await page.locator("#m-displayed td").nth(1).inner_text() == "whycon"
            assert "0.010, -0.020, 1.200 m" in await page.locator("#pose").inner_text()
            await page.wait_for_function("() => document.getElementById('camera').width === 320")
            await page.wait_for_function(
                "() => document.getElementById('detection-info').textContent.includes('config 5')"
            )
            # The camera image is drawn, with the detection outlined in green on it.
            px = await page.evaluate(
                """() => {
                  const c = document.getElementById('camera').getContext('2d');
                  const at = (x, y) => Array.from(c.getImageData(x, y, 1, 1).data);
                  return { inside: at(160, 120), outside: at(20, 20), edge: at(160, 60) };
                }"""
            )
            assert px["inside"][0] > 200 and px["outside"][0] < 120
            assert px["edge"][1] > 200 and px["edge"][0] < 150  # green outline on the corner edge

            ok, png = cv2.imencode(".png", np.zeros((30, 40, 3), np.uint8))
            feed.publish_run_end(png.tobytes(), {"landed": True, "final_error_m": 0.012})
            await page.wait_for_function(
                "() => !document.getElementById('run-end').hidden && "
                "document.getElementById('plot').naturalWidth === 40"
            )
            assert "landed: true" in await page.locator("#run-summary").inner_text()
            assert errors == []
    finally:
        await station.stop()


async def test_display_page_over_https_is_a_secure_context(tmp_path) -> None:
    hub = DisplayHub()
    app = make_app(hub)
    ctx = make_ssl_context("auto", hosts=["127.0.0.1"], cache_dir=tmp_path)
    runner, port = await start_server(app, "127.0.0.1", 0, ssl_context=ctx)
    try:
        async with launched_browser() as browser:
            context = await browser.new_context(
                viewport={"width": 320, "height": 240}, ignore_https_errors=True
            )
            await context.add_init_script(INSTRUMENT_JS)
            page = await context.new_page()
            await page.goto(f"https://127.0.0.1:{port}/display?ppmm=4")
            info = await hub.wait_for_display(10.0)
            spec = WhyCon(outer_diameter_mm=40.0, inner_diameter_mm=16.0)
            await hub.wait_displayed(hub.show(spec, 1))
            assert (await read_canvas(page) == render(spec, info.screen)).all()
            assert await page.evaluate("() => window.isSecureContext") is True
            assert await page.evaluate("() => 'wakeLock' in navigator") is True
            await page.wait_for_function(
                "() => /wake lock (held|refused|released)/.test(window.dynmarkerDisplay.wakeLock)"
            )
            assert await page.locator("#notice").is_hidden()  # no insecure-context warning
    finally:
        await runner.cleanup()


async def test_display_page_without_secure_context_says_so_and_plays_the_video() -> None:
    station = await TestStation(public_hosts=("station.test",)).start()
    try:
        # A LAN-like host name over plain http is not a secure context (127.0.0.1 would be).
        rules = "--host-resolver-rules=MAP station.test 127.0.0.1"
        async with launched_browser((rules,)) as browser:
            page = await browser.new_page(viewport={"width": 320, "height": 240})
            await page.goto(f"http://station.test:{station.port}/display?ppmm=4")
            hello = await station.wait_open()
            assert hello.agent == "browser"
            assert await page.evaluate("() => window.isSecureContext") is False
            notice = page.locator("#notice")
            assert await notice.is_visible()
            assert "--tls auto" in await notice.inner_text()
            await page.mouse.click(160, 120)  # a tap: the fallback video may need a gesture
            await page.wait_for_function(
                "() => { const v = document.getElementById('keepawake');"
                " return !v.paused && v.readyState >= 2 && v.loop && v.muted; }"
            )
            assert "looping video" in await page.evaluate("() => window.dynmarkerDisplay.wakeLock")
    finally:
        await station.stop()
