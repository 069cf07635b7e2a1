"""``dynmarker-bench protocol``: show → displayed round trips, change rate, clock-sync error.

A real station server on 127.0.0.1 (random port, with a token) and the real
headless agent in a **subprocess** (so the two sides do not share an event
loop), refresh wait off (``--refresh-hz 0``), and an artificial clock offset
the station has to find. Each change is sent, then the next one only when
its displayed-ack is in (one change in flight): rtt = d_mu = tc − t0. The
sustained change rate is then measured over as many changes again with up
to ``PIPELINE_WINDOW`` shows in flight (every one displayed and acked); the
one-in-flight rate, which is just 1 / mean rtt, is reported next to it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import statistics
import sys
import time
from collections import deque

from dynmarker.markers.specs import ArucoBoard, WhyCon
from dynmarker.transports.access import make_token
from dynmarker.transports.display_hub import DisplayHub
from dynmarker.transports.server import display_ws_url, make_app, start_server

#: Shows in flight when measuring the change rate (rtt is measured with one in flight).
PIPELINE_WINDOW = 8
TARGETS = {"rtt_ms_p50": 1.0, "rtt_ms_p99": 5.0, "changes_per_s": 1000.0,
           "clock_offset_error_ms": 0.5}  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--changes", type=int, default=3000, help="measured changes (3000)")
    parser.add_argument("--warmup", type=int, default=200, help="unmeasured changes first")
    parser.add_argument("--clock-offset-s", type=float, default=0.0874,
                        help="the agent's artificial clock offset (0.0874 s)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    if args.changes < 2000:
        print("error: the change rate is measured over at least 2000 changes", file=sys.stderr)
        return 2
    result = asyncio.run(measure(args.changes, args.warmup, args.clock_offset_s))
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>24}: {v}")
    return 0


def _specs() -> list:
    # A handful of distinct specs, cycled: the agent renders each once, then hits its cache.
    out = [WhyCon(outer_diameter_mm=40 + 10 * i, inner_diameter_mm=20) for i in range(4)]
    out += [ArucoBoard(ids=(i,), marker_length_mm=50 + 5 * i) for i in range(4)]
    return out


async def _pipelined_rate(hub: DisplayHub, specs: list, n_changes: int, window: int) -> float:
    """Changes per second with up to ``window`` shows in flight, each one displayed and acked.

    A show whose displayed-ack never comes (superseded, lost) makes this time out,
    so the rate counts only changes that really were on screen.
    """
    in_flight: deque[int] = deque()
    t_start = time.perf_counter()
    for k in range(n_changes):
        if len(in_flight) >= window:
            await hub.wait_displayed(in_flight.popleft(), timeout_s=10.0)
        in_flight.append(hub.show(specs[k % len(specs)]))
    while in_flight:
        await hub.wait_displayed(in_flight.popleft(), timeout_s=10.0)
    return n_changes / (time.perf_counter() - t_start)


def _percentile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    i = min(len(xs) - 1, max(0, round(q / 100 * (len(xs) - 1))))
    return xs[i]


async def measure(n_changes: int, n_warmup: int, clock_offset_s: float) -> dict:
    hub = DisplayHub()
    token = make_token()
    runner, port = await start_server(make_app(hub, token=token, web_routes=False))
    url = display_ws_url("127.0.0.1", port, token)
    agent = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "dynmarker.transports.display_agent_cli", "--url", url,
        "--refresh-hz", "0", "--screen", "640x480", "--ppmm", "3",
        "--clock-offset-s", repr(clock_offset_s), "--no-reconnect",
    )  # fmt: skip
    try:
        await hub.wait_for_display(timeout_s=30.0)
        specs = _specs()
        for k in range(n_warmup):
            await hub.wait_displayed(hub.show(specs[k % len(specs)]), timeout_s=10.0)
        rtts_ms, d_ms_ms, retransmits = [], [], 0
        t_start = time.perf_counter()
        for k in range(n_changes):
            rec = await hub.wait_displayed(hub.show(specs[k % len(specs)]), timeout_s=10.0)
            rtts_ms.append(rec.d_mu_s * 1000)
            d_ms_ms.append(rec.d_ms_s * 1000)
            retransmits += rec.retransmits
        elapsed_s = time.perf_counter() - t_start
        rate_pipelined = await _pipelined_rate(hub, specs, n_changes, window=PIPELINE_WINDOW)
        (info,) = hub.displays()
        assert info.clock_offset_s is not None and info.clock_rtt_s is not None
        result = {
            "rtt_ms_p50": round(_percentile(rtts_ms, 50), 4),
            "rtt_ms_p99": round(_percentile(rtts_ms, 99), 4),
            "rtt_ms_max": round(max(rtts_ms), 4),
            "d_ms_ms_p50": round(_percentile(d_ms_ms, 50), 4),
            "changes_per_s": round(rate_pipelined, 1),
            "changes_per_s_one_in_flight": round(n_changes / elapsed_s, 1),
            "pipeline_window": PIPELINE_WINDOW,
            "changes": n_changes,
            "retransmits": retransmits,
            "clock_offset_true_ms": clock_offset_s * 1000,
            "clock_offset_est_ms": round(info.clock_offset_s * 1000, 4),
            "clock_offset_error_ms": round(abs(info.clock_offset_s - clock_offset_s) * 1000, 4),
            "clock_sync_rtt_ms": round(info.clock_rtt_s * 1000, 4),
            "rtt_ms_mean": round(statistics.fmean(rtts_ms), 4),
            "agent": "subprocess, refresh 0, 640x480, cached renders",
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
        }
        result["targets_met"] = {
            k: (result[k] >= t if k == "changes_per_s" else result[k] <= t)
            for k, t in TARGETS.items()
        }
        return result
    finally:
        if agent.returncode is None:
            agent.terminate()
            await agent.wait()
        await runner.cleanup()
