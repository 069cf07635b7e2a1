"""The headless agent blinks a beacon's code on its refresh clock, as the browser page does.

Real station server on 127.0.0.1:0, real agent (60 Hz refresh clock, its clock
offset from the host's). The framebuffer is sampled while the beacon shows and
compared with the shared schedule (``markers/beacon.py``): chip ``k`` from the
first refresh at or after ``t_presented + k * chip_s``, ``t_presented`` being
the displayed-ack's time.
"""

import asyncio

import numpy as np

from dynmarker.markers.beacon import flip_time_s, state_of_chip
from dynmarker.markers.render import render
from dynmarker.markers.specs import Beacon, WhyCon

REFRESH_HZ = 60.0
CODE = "1101001000111010"
BEACON = Beacon(width_mm=60, height_mm=40, code=CODE, chip_ms=50.0)


def _expected_dark(t_s: float, t_presented_s: float) -> bool:
    """The state the schedule shows at t_s."""
    chip_s = BEACON.chip_ms / 1000.0
    k = 0
    while flip_time_s(t_presented_s, chip_s, REFRESH_HZ, k + 1) <= t_s:
        k += 1
    return state_of_chip(CODE, k) > 0


async def test_agent_blinks_the_beacon_code_on_the_schedule(make_station, run_agent):
    station = await make_station()
    agent, _ = await run_agent(station.url(), refresh_hz=REFRESH_HZ, clock_offset_s=-3.5)
    await station.hub.wait_for_display(5.0)
    cid = station.hub.show(BEACON)
    await station.hub.wait_displayed(cid, 5.0)
    t_p = agent.displayed_log[-1].t_display_s
    H, W = agent.framebuffer.shape
    samples = []
    while agent.now() - t_p < 1.6:  # two periods of the 16-chip code
        samples.append((agent.now(), int(agent.framebuffer[H // 2, W // 2])))
        await asyncio.sleep(0.004)
    # Every state change of two periods, at its refresh: on the 60 Hz grid from t_p,
    # at or after the nominal boundary, drawn soon after it (the event loop's latency).
    flips = [f for f in agent.beacon_flips if f.k < 32]
    changes = [k for k in range(1, 32) if CODE[k % 16] != CODE[(k - 1) % 16]]
    assert [f.k for f in flips] == changes
    for f in flips:
        assert f.dark == (CODE[f.k % 16] == "1")
        n_refresh = (f.t_nominal_s - t_p) * REFRESH_HZ
        assert abs(n_refresh - round(n_refresh)) < 1e-6
        assert f.k * 0.050 <= f.t_nominal_s - t_p + 1e-9 < f.k * 0.050 + 1 / REFRESH_HZ
        assert 0.0 <= f.t_s - f.t_nominal_s < 0.1
    # Outside the instants between a boundary and its drawing, the framebuffer shows
    # exactly the scheduled state.
    checked = agree = 0
    seen = set()
    for t, grey in samples:
        if any(f.t_nominal_s - 0.002 <= t <= f.t_s + 0.002 for f in flips):
            continue
        checked += 1
        agree += (grey == 0) == _expected_dark(t, t_p)
        seen.add(grey)
    assert checked > 40
    assert agree == checked
    assert seen == {0, 255}  # both states drawn (chip 0 alone would be only 0)

    # The next show stops the blinking: its frame stays.
    other = WhyCon(outer_diameter_mm=60, inner_diameter_mm=30)
    cid2 = station.hub.show(other)
    await station.hub.wait_displayed(cid2, 5.0)
    n_flips = len(agent.beacon_flips)
    want = render(other, agent.screen)
    for _ in range(40):
        assert np.array_equal(agent.framebuffer, want)
        await asyncio.sleep(0.01)
    assert len(agent.beacon_flips) == n_flips
