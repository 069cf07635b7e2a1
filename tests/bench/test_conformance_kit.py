"""The conformance kit against real displays and a real station, on 127.0.0.1 port 0.

The kit must pass the project's own headless display and station, and must
fail, by name, displays that break a rule (one that never pongs, one that keeps
its highest seq across a reconnect): a kit that cannot fail is no evidence.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import subprocess
import sys
import time

from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from dynmarker.bench import conformance
from dynmarker.bench.conformance_display import KitServer, run_display_kit
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ShowRequested

SCREEN = ScreenGeometry(width_px=320, height_px=240, px_per_mm=2.0)


def test_display_kit_passes_the_headless_agent(capsys):
    agent = (
        f"{sys.executable} -m dynmarker.transports.display_agent_cli --url {{url}} "
        "--screen 320x240 --ppmm 2"
    )
    rc = conformance.main(
        ["--url", "ws://127.0.0.1:0/ws/display", "--display-cmd", agent, "--json"]
    )
    report = json.loads(capsys.readouterr().out)
    failed = {k: v for k, v in report["checks"].items() if not v["passed"]}
    assert failed == {}
    assert rc == 0
    assert report["total"] >= 40 and report["passed"] == report["total"]
    assert "seq_restarts_at_0_on_reconnect" in report["checks"]


class _NoPong(DisplaySession):
    def _on_ping(self, msg, now):  # breaks "answering pings is mandatory"
        self._heard_from_station = True


class _StickySeq(DisplaySession):
    highest_seq = -1  # kept across connections: breaks "seq is per connection"

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.current_seq = _StickySeq.highest_seq

    def _on_show(self, msg, now):
        super()._on_show(msg, now)
        _StickySeq.highest_seq = self.current_seq


async def _faulty_display(url: str, session_cls) -> None:
    """A display over a real socket built on a broken session; presents at once."""
    while True:
        try:
            async with connect(url) as ws:
                s = session_cls("faulty", SCREEN, time.monotonic())
                for t in s.texts_to_send():
                    await ws.send(t)
                while True:
                    deadline = s.get_timer()  # the hello is resent until the kit answers
                    wait_s = None if deadline is None else max(0.0, deadline - time.monotonic())
                    try:
                        text = await asyncio.wait_for(ws.recv(), wait_s)
                    except TimeoutError:
                        s.handle_timer(time.monotonic())
                        for t in s.texts_to_send():
                            await ws.send(t)
                        continue
                    if isinstance(text, bytes):
                        s.receive_binary(time.monotonic())
                    else:
                        s.receive_text(text, time.monotonic())
                    for ev in s.events_received():
                        if isinstance(ev, ShowRequested):
                            s.presented(ev.seq, time.monotonic())
                    for t in s.texts_to_send():
                        await ws.send(t)
        except ConnectionClosed as exc:
            if exc.rcvd is not None and exc.rcvd.code == 4401:
                return
        except OSError:
            return
        await asyncio.sleep(0.1)


async def _kit_against(session_cls) -> dict:
    server = await KitServer(web_pages=False).start()
    task = asyncio.create_task(_faulty_display(server.url, session_cls))
    try:
        report = await run_display_kit(server, connect_timeout_s=10.0)
    finally:
        task.cancel()
        with contextlib.suppress(BaseException):
            await task
        await server.stop()
    return report.to_dict()


async def test_a_display_that_never_pongs_fails_the_pong_checks():
    report = await _kit_against(_NoPong)
    failed = {k for k, v in report["checks"].items() if not v["passed"]}
    assert {"pong_answers_ping", "pong_every_ping", "ping_before_welcome_answered"} <= failed
    # The rest of it is a conforming display: the kit names what is wrong, not everything.
    assert report["checks"]["show_acked_displayed"]["passed"]
    assert report["checks"]["seq_restarts_at_0_on_reconnect"]["passed"]
    assert report["passed"] < report["total"]


async def test_a_display_that_keeps_its_seq_across_reconnects_fails_by_name():
    _StickySeq.highest_seq = -1
    report = await _kit_against(_StickySeq)
    failed = {k for k, v in report["checks"].items() if not v["passed"]}
    assert failed == {"seq_restarts_at_0_on_reconnect"}
    assert report["checks"]["pong_answers_ping"]["passed"]


def test_station_kit_passes_dynmarker_station_serve(capsys):
    station = subprocess.Popen(
        [sys.executable, "-c", "from dynmarker.station.cli import station_main; station_main()",
         "serve", "--port", "0", "--cycle", "--no-qr", "--token", "kit-token"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    try:
        assert station.stdout is not None
        url = None
        for line in station.stdout:
            if "dynmarker-display --url '" in line:
                url = line.split("--url '")[1].split("'")[0]
                break
        assert url is not None and "token=kit-token" in url
        rc = conformance.main(["--station-url", url, "--json"])
    finally:
        station.terminate()
        station.wait(10)
    report = json.loads(capsys.readouterr().out)
    failed = {k: v for k, v in report["checks"].items() if not v["passed"]}
    assert failed == {}
    assert rc == 0 and report["total"] >= 40
    # The station moved on promptly after a display refused a show (issue 19: it waited 10 s).
    assert report["checks"]["moves_on_after_spec_does_not_fit"]["passed"]


def test_conformance_cli_refuses_a_bad_url(capsys):
    assert conformance.main(["--url", "http://x/ws/display"]) == 2
    assert "ws://HOST:PORT/ws/display" in capsys.readouterr().err
    assert conformance.main(["--station-url", "localhost:1"]) == 2
