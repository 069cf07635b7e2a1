"""`dynmarker-station sim --display web` with a real chromium page as the display.

The real-time simulator starts the station, prints the display URL and waits;
the page opens it, says hello with the simulated screen's geometry, and the
simulated camera sees what the page acknowledged as displayed, when it said
so. The landing must succeed with zero wrong-model poses, as with the
headless agent.
"""

from __future__ import annotations

import asyncio
import contextlib
import json

import pytest
from browser_station import chromium_path, launched_browser

from dynmarker.sim.scenarios import SCENARIOS
from dynmarker.station.sim_fast import SimOptions
from dynmarker.station.sim_realtime import RealtimeSim

pytestmark = pytest.mark.browser


async def test_simulated_landing_with_the_browser_page_as_display(tmp_path, capsys) -> None:
    scenario = SCENARIOS["default"].with_overrides(
        start_height_m=1.2, start_offset_m=0.2, max_time_s=45.0
    )
    chromium_path()  # skip (or fail in CI) before the simulator starts waiting for a page
    sim = RealtimeSim(scenario, SimOptions(run_dir=tmp_path), display="web")
    run = asyncio.create_task(sim.run())
    try:
        async with launched_browser() as browser:
            while not sim.url:
                assert not run.done(), run.exception()
                await asyncio.sleep(0.02)
            screen = sim.screen
            context = await browser.new_context(
                viewport={"width": screen.width_px, "height": screen.height_px}
            )
            page = await context.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            # The simulated rig's pixel pitch, as a user would pass their tablet's.
            await page.goto(f"{sim.url}&ppmm={screen.px_per_mm!r}")
            result = await asyncio.wait_for(asyncio.shield(run), 90)
            n_displayed = await page.evaluate("() => window.dynmarkerDisplay.nDisplayed")
    finally:
        if not run.done():
            run.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await run
    summary = result.summary
    assert summary["display"] == "web"
    assert summary["landed"] is True, json.dumps(summary)
    assert summary["wrong_model_poses"] == 0
    assert summary["marker_changes"] >= 2  # WhyCon far, ArUco near: the page changed markers
    assert n_displayed >= summary["marker_changes"]
    assert summary["final_error_m"] < 0.1
    assert errors == []
    assert "/display?token=" in capsys.readouterr().err  # the URL was printed for the user
