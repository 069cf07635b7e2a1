"""The browser display page in Chromium against the conformance kit and the golden framebuffers.

* The kit (playing the station, on 127.0.0.1 port 0, serving the page itself)
  walks the page through PROTOCOL.md: every check must pass.
* For every golden framebuffer in protocol/golden/, the page, opened with that
  case's screen (viewport and ?ppmm=), draws the case's spec and its canvas
  equals the committed PNG pixel for pixel.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from browser_station import TestStation, launched_browser, read_canvas

from dynmarker.bench import conformance_golden as golden
from dynmarker.bench.conformance_display import KitServer, run_display_kit
from dynmarker.protocol.messages import parse_message

pytestmark = pytest.mark.browser

MANIFEST = golden.load_manifest()
DRAWN = [c for c in MANIFEST["cases"] if c["fits"]]


async def test_the_page_passes_the_conformance_kit() -> None:
    server = await KitServer().start()
    try:
        async with launched_browser() as browser:
            context = await browser.new_context(viewport={"width": 320, "height": 240})
            page = await context.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            kit = asyncio.create_task(run_display_kit(server, connect_timeout_s=30.0))
            await page.goto(f"{server.page_url}?ppmm=4&id=kit-browser")
            report = (await kit).to_dict()
            fatal = await page.evaluate("() => window.dynmarkerDisplay.fatal")
            await context.close()
    finally:
        await server.stop()
    failed = {k: v for k, v in report["checks"].items() if not v["passed"]}
    assert failed == {}
    assert report["total"] >= 40 and report["passed"] == report["total"]
    assert fatal is not None and "4401" in fatal  # it stopped after the permanent refusal
    assert errors == []


async def test_the_page_draws_every_golden_framebuffer_exactly() -> None:
    async with launched_browser() as browser:
        for case in DRAWN:
            screen = case["screen"]
            station = await TestStation().start()
            try:
                context = await browser.new_context(
                    viewport={"width": screen["width_px"], "height": screen["height_px"]}
                )
                page = await context.new_page()
                await page.goto(f"{station.base_url}/display?ppmm={screen['px_per_mm']}&id=gold")
                hello = await station.wait_open()
                got_screen = hello.screen.model_dump(mode="json")
                assert got_screen == screen, case["name"]
                show = parse_message(
                    '{"version":1,"type":"show","seq":0,"config_id":1,"t_sent_station_s":0,'
                    f'"spec":{_json(case["spec"])}}}'
                )
                await station.wait_displayed(station.show(1, show.spec))
                got = await read_canvas(page)
                want = golden.decode_png((golden.GOLDEN_DIR / case["png"]).read_bytes())
                diff = np.argwhere(got != want)
                assert diff.size == 0, f"{case['name']}: {len(diff)} pixels differ: {diff[:5]}"
                assert golden.pixels_sha256(got) == case["sha256"]
                await context.close()
            finally:
                await station.stop()


def _json(obj) -> str:
    import json

    return json.dumps(obj)
