"""Real station server on 127.0.0.1:0 and the real headless agent, in-process."""

import asyncio

import numpy as np
import pytest
from transport_helpers import SMALL_SCREEN, spec_for

from dynmarker.markers.render import render
from dynmarker.markers.specs import Blank


async def test_200_changes_displayed_in_order_and_framebuffer_matches_renderer(
    make_station, run_agent
):
    station = await make_station()
    agent, _ = await run_agent(station.url(), refresh_hz=0)
    await station.hub.wait_for_display(5.0)
    records = []
    for k in range(200):
        config_id = station.hub.show(spec_for(k))
        rec = await station.hub.wait_displayed(config_id, 5.0)
        assert np.array_equal(agent.framebuffer, render(spec_for(k), SMALL_SCREEN)), k
        records.append(rec)
    assert [r.config_id for r in records] == list(range(1, 201))
    assert [r.seq for r in records] == sorted(r.seq for r in records)
    assert [f.config_id for f in agent.displayed_log] == list(range(1, 201))
    for r in records:
        assert r.t0_s <= r.tc_s and r.d_mu_s == pytest.approx(r.tc_s - r.t0_s)
        # tb lies between send and ack, up to the clock estimate's error bound.
        assert r.t0_s - r.clock_rtt_s / 2 - 1e-4 <= r.tb_s <= r.tc_s + r.clock_rtt_s / 2 + 1e-4
        assert r.retransmits == 0


async def test_agent_clock_ahead_by_123_4_ms_is_estimated_within_1_ms(make_station, run_agent):
    station = await make_station()
    await run_agent(station.url(), clock_offset_s=0.1234)
    info = await station.hub.wait_for_display(5.0)
    # The error is bounded by rtt/2 of the best sample: wait for one under 2 ms (pings
    # every 0.2 s; on an idle machine the burst's first sample already is).
    for _ in range(100):
        (info,) = station.hub.displays()
        if info.clock_rtt_s < 0.002:
            break
        await asyncio.sleep(0.05)
    assert info.clock_rtt_s < 0.002
    assert abs(info.clock_offset_s - 0.1234) < 0.001
    config_id = station.hub.show(spec_for(1))
    rec = await station.hub.wait_displayed(config_id, 5.0)
    assert abs(rec.clock_offset_s - 0.1234) < 0.001


async def test_60hz_agent_presents_on_its_vsync_grid(make_station, run_agent):
    station = await make_station()
    agent, _ = await run_agent(station.url(), refresh_hz=60)
    await station.hub.wait_for_display(5.0)
    for k in range(5):
        cid = station.hub.show(spec_for(k))
        rec = await station.hub.wait_displayed(cid, 5.0)
        assert 0 <= rec.d_ms_s < 0.1
    # Presented just after a tick of the agent's 60 Hz clock, not anywhere in the period
    # (median: a loaded machine may wake the agent late now and then).
    phases = sorted((f.t_display_s * 60) % 1.0 for f in agent.displayed_log)
    assert phases[len(phases) // 2] < 0.25


async def test_reconnect_gets_current_config_again(make_station, run_agent):
    station = await make_station()
    agent, _ = await run_agent(station.url(), refresh_hz=0, delays=lambda: iter([0.05] * 100))
    await station.hub.wait_for_display(5.0)
    cid = station.hub.show(Blank())
    cid = station.hub.show(spec_for(3))
    await station.hub.wait_displayed(cid, 5.0)
    (conn,) = station.hub.connections.values()
    n_before = len(agent.displayed_log)
    conn.close(1011, "test drops the display")
    await asyncio.sleep(0.05)
    agent.framebuffer[:] = 0  # forget the screen: the re-sent show must redraw it
    await station.hub.wait_for_display(5.0)
    for _ in range(100):
        if len(agent.displayed_log) > n_before:
            break
        await asyncio.sleep(0.02)
    assert agent.n_connections == 2
    assert agent.displayed_log[-1].config_id == cid
    assert np.array_equal(agent.framebuffer, render(spec_for(3), SMALL_SCREEN))
    assert len([r for r in station.hub.records if r.config_id == cid]) == 2


async def test_agent_reconnects_after_station_restart(make_station, run_agent):
    from dynmarker.transports.display_hub import DisplayHub
    from dynmarker.transports.server import make_app, start_server

    station = await make_station()
    agent, _ = await run_agent(station.url(), refresh_hz=0, delays=lambda: iter([0.05] * 1000))
    await station.hub.wait_for_display(5.0)
    port = station.port
    await station.runner.cleanup()
    await asyncio.sleep(0.2)  # agent retries against a closed port meanwhile
    hub2 = DisplayHub()
    runner2, _ = await start_server(make_app(hub2, web_routes=False), "127.0.0.1", port)
    try:
        await hub2.wait_for_display(5.0)
        cid = hub2.show(spec_for(2))
        await hub2.wait_displayed(cid, 5.0)
        assert agent.n_connections == 2
    finally:
        await runner2.cleanup()


async def test_dump_dir_gets_one_png_per_displayed_frame(make_station, run_agent, tmp_path):
    import cv2

    station = await make_station()
    agent, _ = await run_agent(station.url(), refresh_hz=0, dump_dir=tmp_path)
    await station.hub.wait_for_display(5.0)
    for k in range(3):
        await station.hub.wait_displayed(station.hub.show(spec_for(k)), 5.0)
    for _ in range(500):  # the writes run in threads; cv2's first import can be slow
        if len(list(tmp_path.glob("*.png"))) == 3:
            break
        await asyncio.sleep(0.02)
    files = sorted(tmp_path.glob("*.png"))
    assert [f.name.split("_config")[1] for f in files] == ["1.png", "2.png", "3.png"]
    img = cv2.imread(str(files[2]), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(img, render(spec_for(2), SMALL_SCREEN))


async def test_show_that_does_not_fit_is_refused_before_anything_is_sent(make_station, run_agent):
    from dynmarker.markers.render import SpecDoesNotFitError
    from dynmarker.markers.specs import WhyCon

    station = await make_station()
    await run_agent(station.url(), refresh_hz=0)
    await station.hub.wait_for_display(5.0)
    cid = station.hub.show(spec_for(0))
    await station.hub.wait_displayed(cid, 5.0)
    with pytest.raises(SpecDoesNotFitError, match="screen is 160.0 x 120.0 mm"):
        station.hub.show(WhyCon(outer_diameter_mm=400, inner_diameter_mm=100))
    assert station.hub.current_config == (cid, spec_for(0))
    (conn,) = station.hub.connections.values()
    assert conn.session.pending_seqs == ()


async def test_subscriber_queue_is_bounded_and_keeps_the_newest(make_station, run_agent):
    from dynmarker.protocol.events import ShowDisplayed

    station = await make_station()
    q = station.hub.subscribe(maxsize=5)
    await run_agent(station.url(), refresh_hz=0)
    await station.hub.wait_for_display(5.0)
    for k in range(10):
        last = station.hub.show(spec_for(k))
        await station.hub.wait_displayed(last, 5.0)
    assert q.qsize() == 5 and station.hub.n_events_dropped > 0
    events = [q.get_nowait() for _ in range(5)]
    displayed = [e.event for e in events if isinstance(e.event, ShowDisplayed)]
    assert displayed and displayed[-1].config_id == last
    assert all(e.display_id == "headless-1" for e in events)
