"""The display page in a real chromium against a real station on 127.0.0.1.

What is checked: the page connects and says hello with its canvas size in
device pixels and its px/mm; it shows 50 commanded markers (WhyCon, boards,
rotated boards) and acknowledges each; the canvas read back equals the
Python renderer's image pixel for pixel; no displayed-ack is sent before a
rendering update that follows the draw has started (so the frame with the
marker was painted); device pixel ratio 2 keeps one marker pixel per device
pixel (screenshot); the calibration sets and remembers px/mm; after the
station restarts, the page reconnects and shows the current marker again.
"""

from __future__ import annotations

import json
import math
import time

import cv2
import numpy as np
import pytest
from browser_station import (
    INSTRUMENT_JS,
    TestStation,
    assert_same_image,
    expected_image,
    launched_browser,
    read_canvas,
)

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard, Blank, WhyCon
from dynmarker.protocol.events import ClockSynced
from dynmarker.transports.display_hub import ChangeRecord

pytestmark = pytest.mark.browser


def fifty_specs(screen: ScreenGeometry) -> list:
    """50 distinct specs that fit ``screen``: WhyCon, boards, rotated and offset boards."""
    w_mm, h_mm = screen.size_mm
    m = min(w_mm, h_mm)
    specs: list = []
    for k in range(50):
        kind = k % 5
        if kind == 0:
            outer = m * (0.4 + 0.004 * k)
            specs.append(
                WhyCon(outer_diameter_mm=outer, inner_diameter_mm=outer * (0.3 + 0.005 * k))
            )
        elif kind == 1:
            specs.append(
                ArucoBoard(dictionary="DICT_4X4_50", ids=(k % 50,), marker_length_mm=m * 0.5)
            )
        elif kind == 2:
            ids = tuple((k + j) % 100 for j in range(4))
            specs.append(
                ArucoBoard(
                    dictionary="DICT_5X5_100",
                    ids=ids,
                    cols=2,
                    rows=2,
                    marker_length_mm=m * 0.25,
                    separation_mm=m * 0.03,
                    rotation_deg=(90.0, 180.0, -90.0, 270.0)[k % 4],
                )
            )
        elif kind == 3:
            specs.append(
                ArucoBoard(
                    dictionary="DICT_6X6_250",
                    ids=(k, k + 100),
                    cols=2,
                    rows=1,
                    marker_length_mm=m * 0.28,
                    separation_mm=1.0,
                    rotation_deg=7.5 * k - 180.0,  # not a multiple of 90: real cos/sin
                    center_offset_mm=(2.0, -1.5),
                )
            )
        else:
            specs.append(
                WhyCon(
                    outer_diameter_mm=m * 0.5,
                    inner_diameter_mm=m * 0.2,
                    center_offset_mm=(w_mm * 0.1, -h_mm * 0.1),
                )
            )
    return specs


async def open_display(browser, station: TestStation, query: str, **context_kw):
    context = await browser.new_context(**context_kw)
    await context.add_init_script(INSTRUMENT_JS)
    page = await context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    await page.goto(f"{station.base_url}/display{query}")
    return context, page, errors


async def test_page_shows_50_markers_exactly_and_acks_after_paint() -> None:
    station = await TestStation().start()
    try:
        async with launched_browser() as browser:
            _, page, errors = await open_display(
                browser, station, "?ppmm=4&id=tab-test", viewport={"width": 320, "height": 240}
            )
            hello = await station.wait_open()
            assert hello.agent == "browser" and hello.display_id == "tab-test"
            screen = hello.screen
            assert (screen.width_px, screen.height_px, screen.px_per_mm) == (320, 240, 4.0)
            await station.wait_for(lambda: any(isinstance(e, ClockSynced) for e in station.events))

            displayed: list[ChangeRecord] = []
            for config_id, spec in enumerate(fifty_specs(screen), start=1):
                displayed.append(await station.wait_displayed(station.show(config_id, spec)))
                assert_same_image(await read_canvas(page), expected_image(spec, screen), spec.kind)
            assert [e.config_id for e in displayed] == list(range(1, 51))

            # Both acks for every show, in the station's record and as the page sent them.
            log = await page.evaluate("() => window.__dm")
            acks = [json.loads(t) for _, t in log["send"] if '"type":"ack"' in t]
            for stage in ("received", "displayed"):
                seqs = sorted({a["seq"] for a in acks if a["stage"] == stage})
                assert seqs == sorted(e.seq for e in displayed), stage

            # Paint before ack: between the draw (putImageData) that showed a seq and
            # its displayed-ack, a later rAF callback started, which the browser runs
            # only after the frame with the draw has been rendered.
            raf = np.array(log["raf"])
            puts = np.array(log["put"])
            time_origin_ms = await page.evaluate("() => performance.timeOrigin")
            for t_send, text in log["send"]:
                msg = json.loads(text)
                if msg["type"] != "ack" or msg["stage"] != "displayed":
                    continue
                t_put = puts[puts <= t_send].max()
                # <= t_send: the callback that sends the ack is that later one, and
                # performance.now() is coarse (0.1 ms) so both may read the same time.
                later = (raf > t_put) & (raf <= t_send)
                assert np.any(later), f"seq {msg['seq']} acked before a new frame"
                # The reported instant is not before the draw either (seconds since the epoch).
                assert msg["t_display_s"] * 1000 - time_origin_ms >= t_put - 1e-3

            # Station-side timing is consistent: t0 <= tb <= tc within the clock's error.
            for e in displayed:
                slack = e.clock_rtt_s / 2 + 1e-3
                assert e.t0_s - slack <= e.tb_s <= e.tc_s + slack, e
                assert 0 < e.d_mu_s < 2.0
            assert errors == []
    finally:
        await station.stop()


@pytest.mark.parametrize(
    ("viewport", "ratio", "device_px"),
    [((240, 160), 2.0, (480, 320)), ((241, 161), 1.5, (362, 242))],  # 361.5 -> 362: rounded
)
async def test_device_pixel_ratio_keeps_one_marker_pixel_per_device_pixel(
    viewport, ratio, device_px
) -> None:
    station = await TestStation().start()
    try:
        async with launched_browser() as browser:
            _, page, errors = await open_display(
                browser,
                station,
                "?ppmm=6",
                viewport={"width": viewport[0], "height": viewport[1]},
                device_scale_factor=ratio,
            )
            screen = (await station.wait_open()).screen
            assert (screen.width_px, screen.height_px) == device_px
            spec = ArucoBoard(
                dictionary="DICT_4X4_50",
                ids=(1, 2, 3, 4),
                cols=2,
                rows=2,
                marker_length_mm=14.0,
                separation_mm=3.0,
                rotation_deg=90.0,
            )
            await station.wait_displayed(station.show(1, spec))
            want = expected_image(spec, screen)
            assert_same_image(await read_canvas(page), want, "canvas")
            # What reaches the screen: a device-scale screenshot, overlay hidden by
            # going full screen with a tap, as a user would.
            await page.mouse.click(viewport[0] / 2, viewport[1] / 2)  # through the overlay
            await page.wait_for_function("() => document.body.classList.contains('fullscreen')")
            await page.wait_for_function(
                "() => getComputedStyle(document.getElementById('status')).display === 'none'"
            )
            png = await page.screenshot(scale="device")
            shot = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
            # A fractional ratio can make the page one device pixel narrower than the
            # rounded canvas; every pixel that is on the page must still match.
            h = min(shot.shape[0], device_px[1])
            w = min(shot.shape[1], device_px[0])
            assert device_px[0] - w <= 1 and device_px[1] - h <= 1, shot.shape
            assert_same_image(shot[:h, :w, 1], want[:h, :w], "screenshot")
            assert errors == []
    finally:
        await station.stop()


async def test_calibration_sets_and_remembers_px_per_mm() -> None:
    station = await TestStation().start()
    try:
        async with launched_browser() as browser:
            context, page, errors = await open_display(
                browser, station, "?calibrate=1", viewport={"width": 640, "height": 480}
            )
            first = await station.wait_open()
            assert first.screen.px_per_mm == pytest.approx(96 / 25.4)  # the guess
            handle = page.locator("#cal-handle")
            box = await handle.bounding_box()
            card0 = await page.locator("#cal-card").bounding_box()
            x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
            await page.mouse.move(x, y)
            await page.mouse.down()
            await page.mouse.move(x + 20, y, steps=4)
            await page.mouse.move(x + 40, y, steps=4)
            await page.mouse.up()
            card = await page.locator("#cal-card").bounding_box()
            assert card["width"] == pytest.approx(card0["width"] + 40, abs=1.0)
            assert card["height"] / card["width"] == pytest.approx(53.98 / 85.6, rel=1e-3)
            await page.click("#cal-save")
            want_ppmm = card["width"] / 85.6  # device px per mm at ratio 1

            second = await station.wait_open(n_sessions=2)
            # The box is in layout units (1/64 px), so only to about 1e-4.
            assert second.screen.px_per_mm == pytest.approx(want_ppmm, rel=1e-4)
            stored = await page.evaluate("() => localStorage.getItem('dynmarker.px_per_mm')")
            assert float(stored) == second.screen.px_per_mm
            assert await page.locator("#calibration").count() == 0

            # Remembered: a fresh load without ?ppmm= uses the stored calibration.
            await page.close()
            page2 = await context.new_page()
            await page2.goto(f"{station.base_url}/display")
            third = await station.wait_open(n_sessions=3)
            assert third.screen.px_per_mm == second.screen.px_per_mm
            await page2.wait_for_function(
                "() => document.querySelector('#status pre').textContent.includes('(calibrated)')"
            )
            assert errors == []
    finally:
        await station.stop()


async def test_reconnect_after_station_restart_resumes_current_marker() -> None:
    station = await TestStation().start()
    port = station.port
    try:
        async with launched_browser() as browser:
            _, page, errors = await open_display(
                browser, station, "?ppmm=3", viewport={"width": 300, "height": 200}
            )
            screen = (await station.wait_open()).screen
            spec = WhyCon(outer_diameter_mm=50.0, inner_diameter_mm=20.0)
            await station.wait_displayed(station.show(7, spec))
            want = expected_image(spec, screen)

            await station.stop()
            await page.wait_for_function("() => !window.dynmarkerDisplay.connected")
            # While the station is away the marker stays on screen.
            assert_same_image(await read_canvas(page), want, "while disconnected")
            await page.evaluate(
                "() => document.getElementById('screen').getContext('2d')"
                ".fillRect(0, 0, 5000, 5000)"
            )  # scribble: the resume must redraw

            restarted = TestStation(port=port)
            restarted.show(7, spec)  # the restarted station resumes what it was showing
            await restarted.start()
            station = restarted
            hello = await station.wait_open(timeout_s=15.0)
            assert hello.screen == screen
            ev = await station.wait_displayed(7)
            assert ev.seq == 0  # shown on the new session, not left over from the old one
            assert_same_image(await read_canvas(page), want, "after the restart")
            assert errors == []
    finally:
        await station.stop()


async def test_blank_and_misfit_are_handled() -> None:
    station = await TestStation().start()
    try:
        async with launched_browser() as browser:
            _, page, errors = await open_display(
                browser, station, "?ppmm=2", viewport={"width": 160, "height": 120}
            )
            screen = (await station.wait_open()).screen
            big = WhyCon(outer_diameter_mm=40.0, inner_diameter_mm=10.0)
            await station.wait_displayed(station.show(1, big))
            # The station checks fit itself; skip its check to see the page refuse.
            too_big = WhyCon(outer_diameter_mm=500.0, inner_diameter_mm=100.0)
            conn = station.connection()
            seq = conn.session.show(2, too_big, time.monotonic(), check_fit=False)
            conn.flush()

            def refused():
                return [
                    e for e in station.events if getattr(e, "code", None) == "spec_does_not_fit"
                ]

            # One refusal per (re)transmission: the station resends an unacked show.
            violations = await station.wait_for(refused)
            assert {v.seq for v in violations} == {seq}
            assert_same_image(await read_canvas(page), expected_image(big, screen), "kept")
            await station.wait_displayed(station.show(3, Blank()))
            assert (await read_canvas(page) == 255).all()
            assert math.isfinite(screen.px_per_mm) and errors == []
    finally:
        await station.stop()
