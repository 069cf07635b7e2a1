"""Issue 15's display-policy attacks against a real station (aiohttp hub on 127.0.0.1:0).

Each test runs the attack with real sockets (and real headless agents where a
display is needed), feeds what the hub reports to the pipeline into a real
``StationPipeline`` where that matters, and asserts the safe outcome.
"""

import asyncio
import contextlib
import logging
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from transport_helpers import SMALL_SCREEN
from websockets.asyncio.client import connect

from dynmarker.geometry.camera import preset as camera_preset
from dynmarker.markers.render import SpecDoesNotFitError
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import WhyCon
from dynmarker.protocol.display_policy import PolicyConfig
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import (
    AckRefused,
    ChangeUnconfirmed,
    DisplayDisconnected,
    ShowDisplayed,
    ShowNotShown,
    ShowRequested,
)
from dynmarker.protocol.messages import Ack, encode_message
from dynmarker.station.pipeline import StationPipeline

TOKEN = "policy-attack-token"
TINY_SCREEN = ScreenGeometry(width_px=16, height_px=16, px_per_mm=4.0)  # 4 x 4 mm
SPEC = WhyCon(outer_diameter_mm=40, inner_diameter_mm=20)  # fits SMALL_SCREEN (160 x 120 mm)


def drain(q) -> list:
    out = []
    while not q.empty():
        out.append(q.get_nowait())
    return out


def pipeline_for(screen=SMALL_SCREEN) -> StationPipeline:
    return StationPipeline(camera_preset("640x480"), screen, np.eye(4))


async def forging_display(url, display_id, forge, screen=SMALL_SCREEN):
    """A display that answers pings honestly but sends its own displayed-ack for each
    show, with the displayed time ``forge(show_requested_event)`` (display clock)."""
    async with connect(url) as ws:
        ds = DisplaySession(display_id, screen, time.monotonic())
        for text in ds.texts_to_send():
            await ws.send(text)
        while True:
            text = await ws.recv()
            ds.receive_text(text, time.monotonic())
            for out in ds.texts_to_send():
                await ws.send(out)
            for ev in ds.events_received():
                if isinstance(ev, ShowRequested):
                    ack = Ack(
                        seq=ev.seq, config_id=ev.config_id, stage="displayed", t_display_s=forge(ev)
                    )
                    await ws.send(encode_message(ack))


async def wait_for(pred, timeout_s=5.0):
    for _ in range(int(timeout_s / 0.01)):
        if pred():
            return
        await asyncio.sleep(0.01)
    raise AssertionError("timed out")


# --- item 3 ----------------------------------------------------------------------


async def test_tokenless_connect_and_close_is_not_display_down(make_station, run_agent):
    station = await make_station(token=TOKEN)
    q = station.hub.subscribe(pipeline_only=True)
    agent, task = await run_agent(station.url(), display_id="tablet")
    await station.hub.wait_for_display(5.0)
    pipeline = pipeline_for()
    bare = station.url(token=None)
    for _ in range(10):
        async with connect(bare):
            pass  # never says hello
    for _ in range(5):
        async with connect(bare) as ws:
            wrong = DisplaySession("tablet", SMALL_SCREEN, 0.0, token="wrong").texts_to_send()[0]
            await ws.send(wrong)
            with contextlib.suppress(Exception):
                while True:
                    await asyncio.wait_for(ws.recv(), 2.0)  # until the station closes (4401)
    await wait_for(lambda: station.hub.policy.n_closed_before_hello == 15)
    for hub_event in drain(q):
        pipeline.on_display_event(hub_event.event)
    assert not pipeline.display_link_down
    assert pipeline.link_state.descent_allowed
    assert [d.display_id for d in station.hub.displays()] == ["tablet"]
    # The controlling display's loss is display down.
    agent.stop()
    await asyncio.wait_for(task, 5.0)
    await wait_for(lambda: not q.empty())
    events = [e.event for e in drain(q)]
    assert [type(e) for e in events] == [DisplayDisconnected]
    pipeline.on_display_event(events[0])
    assert pipeline.display_link_down and not pipeline.link_state.descent_allowed


# --- item 5 ----------------------------------------------------------------------


async def test_a_mirrors_acks_never_reach_the_timeline(make_station, run_agent):
    station = await make_station(token=TOKEN)
    q = station.hub.subscribe(pipeline_only=True)
    await run_agent(station.url(), display_id="tablet", refresh_hz=30)
    await station.hub.wait_for_display(5.0, "tablet")
    # Admitted second display that claims every show is on screen the instant it arrives
    # (before the real, 30 Hz display can): its acks must not count.
    forger = asyncio.create_task(
        forging_display(station.url(), "forger", lambda ev: ev.t_received_s)
    )
    try:
        await station.hub.wait_for_display(5.0, "forger")
        tablet_sid = next(d.session_id for d in station.hub.displays() if d.controlling)
        for config_id in (1, 2, 3):
            station.hub.show(SPEC, config_id)
            await station.hub.wait_displayed(config_id, 5.0, "tablet")
        await asyncio.sleep(0.05)
        shown = [e for e in drain(q) if isinstance(e.event, ShowDisplayed)]
        assert [e.event.config_id for e in shown] == [1, 2, 3]
        assert {e.session_id for e in shown} == {tablet_sid}
        # The forger's acks arrived (and were kept as its own records), never reported.
        forged = [r for r in station.hub.records if r.display_id == "forger"]
        assert len(forged) == 3
    finally:
        forger.cancel()
        with contextlib.suppress(BaseException):
            await forger


@pytest.mark.parametrize(
    ("name", "forge"),
    [
        ("5 s before the show", lambda ev: ev.t_sent_station_s - 5.0),
        ("1e308", lambda ev: 1e308),
        ("-1e308", lambda ev: -1e308),
        ("after the ack", lambda ev: ev.t_received_s + 2.0),
    ],
)
async def test_impossible_displayed_times_are_refused_and_logged_once(
    make_station, caplog, name, forge
):
    station = await make_station(token=TOKEN)
    q = station.hub.subscribe(pipeline_only=True)
    # The controlling display itself lies about when it presented.
    forger = asyncio.create_task(forging_display(station.url(), "forger", forge))
    caplog.set_level(logging.WARNING, logger="dynmarker.station")
    try:
        await station.hub.wait_for_display(5.0, "forger")
        for config_id in (1, 2):
            station.hub.show(SPEC, config_id)
        await wait_for(lambda: station.hub.policy.n_acks_refused == 2)
        await asyncio.sleep(0.05)
        events = [e.event for e in drain(q)]
        assert not [e for e in events if isinstance(e, ShowDisplayed)], name
        refused = [e for e in events if isinstance(e, AckRefused)]
        assert [e.config_id for e in refused] == [1, 2]
        assert not station.hub.records  # nothing recorded as a change
        lines = [r for r in caplog.records if "displayed" in r.getMessage()]
        assert len(lines) == 1, [r.getMessage() for r in lines]
        pipeline = pipeline_for()
        for e in events:
            pipeline.on_display_event(e)
        assert pipeline.timeline.lookup(time.monotonic(), time.monotonic()).config_id is None
    finally:
        forger.cancel()
        with contextlib.suppress(BaseException):
            await forger


# --- item 6 ----------------------------------------------------------------------


async def test_a_tiny_second_screen_cannot_veto_the_controlling_displays_marker(
    make_station, run_agent
):
    station = await make_station(token=TOKEN)
    q = station.hub.subscribe(pipeline_only=True)
    tablet, _ = await run_agent(station.url(), display_id="tablet", refresh_hz=0)
    await station.hub.wait_for_display(5.0, "tablet")
    tiny, _ = await run_agent(station.url(), display_id="tiny", screen=TINY_SCREEN, refresh_hz=0)
    await station.hub.wait_for_display(5.0, "tiny")
    cid = station.hub.show(SPEC)  # does not fit 4 x 4 mm: shown on the tablet anyway
    rec = await station.hub.wait_displayed(cid, 5.0, "tablet")
    assert rec.display_id == "tablet"
    assert tablet.displayed_log[-1].config_id == cid
    assert not [f for f in tiny.displayed_log if f.config_id == cid]
    # A spec the controlling display cannot show is refused, and nothing is sent anywhere.
    huge = WhyCon(outer_diameter_mm=400, inner_diameter_mm=200)
    with pytest.raises(SpecDoesNotFitError):
        station.hub.show(huge, 99)
    await asyncio.sleep(0.1)
    assert station.hub.current_config == (cid, SPEC)
    events = [e.event for e in drain(q)]
    assert [e.config_id for e in events if isinstance(e, ShowNotShown)] == [99]
    assert tablet.displayed_log[-1].config_id == cid


# --- item 10 ---------------------------------------------------------------------


async def test_a_frozen_display_holds_descent_until_the_change_is_confirmed(make_station):
    from dynmarker.protocol.station_session import StationTimings
    from dynmarker.transports.display_hub import DisplayHub
    from dynmarker.transports.server import display_ws_url, make_app, start_server

    hub = DisplayHub(
        timings=StationTimings(ping_interval_s=0.2), policy=PolicyConfig(unconfirmed_after_s=0.5)
    )
    runner, port = await start_server(make_app(hub, token=TOKEN, web_routes=False), "127.0.0.1", 0)
    q = hub.subscribe(pipeline_only=True)
    url = display_ws_url("127.0.0.1", port, TOKEN)
    code = "import sys; from dynmarker.station.cli import display_main; sys.exit(display_main())"
    agent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            code,
            "--url",
            url,
            "--screen",
            "320x240",
            "--ppmm",
            "2",
            "--refresh-hz",
            "0",
        ],
        env={**os.environ},
        stderr=subprocess.PIPE,
    )
    pipeline = pipeline_for()
    try:
        await hub.wait_for_display(20.0)
        await hub.wait_displayed(hub.show(SPEC, 1), 5.0)
        os.kill(agent.pid, signal.SIGSTOP)  # frozen: the socket stays open, nothing answers
        hub.show(WhyCon(outer_diameter_mm=60, inner_diameter_mm=30), 2)
        await asyncio.sleep(0.8)
        events = [e.event for e in drain(q)]
        unconfirmed = [e for e in events if isinstance(e, ChangeUnconfirmed)]
        assert [e.config_id for e in unconfirmed] == [2]
        for e in events:
            pipeline.on_display_event(e)
        assert pipeline.change_unconfirmed == 2 and not pipeline.link_state.descent_allowed
        os.kill(agent.pid, signal.SIGCONT)
        await hub.wait_displayed(2, 5.0)
        await asyncio.sleep(0.05)
        for e in drain(q):
            pipeline.on_display_event(e.event)
        assert pipeline.change_unconfirmed is None and pipeline.link_state.descent_allowed
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(agent.pid, signal.SIGCONT)
        agent.terminate()
        agent.wait(5)
        agent.stderr.close()
        await hub.aclose()
        await runner.cleanup()
