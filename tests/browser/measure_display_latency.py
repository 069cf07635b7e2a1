"""Measure the browser display's marker-change delays: headless chromium, the real station server.

Run: ``.venv/bin/python tests/browser/measure_display_latency.py --n 100 --json``.
For each change: d_ms = tb - t0 (show sent -> frame presented, station time
via the clock sync) and d_mu = tc - t0 (show sent -> displayed-ack arrived).
Headless chromium paces frames at 60 Hz without a real display, so these are
the page's own costs (rasterise, one frame to paint, one more for the ack),
not a panel's. Not a test: numbers for docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from browser_station import TestStation, launched_browser  # noqa: E402

from dynmarker.markers.specs import ArucoBoard, WhyCon  # noqa: E402


async def measure(n: int, width: int, height: int, ppmm: float) -> dict:
    station = await TestStation().start()
    try:
        async with launched_browser() as browser:
            page = await browser.new_page(viewport={"width": width, "height": height})
            await page.goto(f"{station.base_url}/display?ppmm={ppmm}")
            screen = (await station.wait_open()).screen
            m = min(screen.size_mm)
            records = []
            for k in range(1, n + 1):
                if k % 2:
                    spec = WhyCon(
                        outer_diameter_mm=m * 0.6, inner_diameter_mm=m * (0.2 + k % 7 / 50)
                    )
                else:
                    spec = ArucoBoard(ids=((k // 2) % 50,), marker_length_mm=m * 0.6)
                records.append(await station.wait_displayed(station.show(k, spec)))
                await asyncio.sleep(0.05)  # a change every ~3 frames, like a busy controller
    finally:
        await station.stop()
    d_ms = np.array([r.d_ms_s for r in records]) * 1000
    d_mu = np.array([r.d_mu_s for r in records]) * 1000
    rtt = np.array([r.clock_rtt_s for r in records]) * 1000

    def stats(a: np.ndarray) -> dict:
        values = {
            "mean": a.mean(),
            "p50": np.median(a),
            "p95": np.percentile(a, 95),
            "max": a.max(),
        }
        return {k: round(float(v), 2) for k, v in values.items()}

    return {
        "n_changes": n,
        "screen_px": [screen.width_px, screen.height_px],
        "d_ms_ms": stats(d_ms),
        "d_mu_ms": stats(d_mu),
        "clock_rtt_ms": stats(rtt),
        "retransmits": int(sum(r.retransmits for r in records)),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=800)
    p.add_argument("--ppmm", type=float, default=5.0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    result = asyncio.run(measure(args.n, args.width, args.height, args.ppmm))
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
