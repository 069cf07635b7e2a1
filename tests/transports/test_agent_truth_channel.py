"""The headless agent's sim-only truth channel: true presentation instants over local UDP.

Real station server on 127.0.0.1:0, real agent with a clock 250 ms ahead of the
host's: the protocol acks carry the agent's clock (the station maps them with
its clock sync), the truth channel carries the host's monotonic instant of the
same presentation — the simulator's ground truth, never seen by the station.
"""

import asyncio

from transport_helpers import spec_for

from dynmarker.station.sim_realtime import TruthChannel


async def test_truth_channel_reports_true_presentation_instants(make_station, run_agent):
    got: list[tuple[int, float]] = []
    loop = asyncio.get_running_loop()
    transport, truth = await loop.create_datagram_endpoint(
        lambda: TruthChannel(lambda c, t: got.append((c, t))), local_addr=("127.0.0.1", 0)
    )
    try:
        station = await make_station()
        agent, _ = await run_agent(
            station.url(), refresh_hz=0, clock_offset_s=0.25, truth_addr=("127.0.0.1", truth.port)
        )
        await station.hub.wait_for_display(5.0)
        recs = []
        for k in range(5):
            cid = station.hub.show(spec_for(k))
            recs.append(await station.hub.wait_displayed(cid, 5.0))
        for _ in range(50):
            if len(got) >= 5:
                break
            await asyncio.sleep(0.01)
        assert [c for c, _ in got] == [r.config_id for r in recs]
        log = list(agent.displayed_log)
        for (_cid, t_true), frame in zip(got, log, strict=True):
            # The agent's own clock is 250 ms ahead; the truth is the host's clock.
            assert abs(frame.t_display_s - t_true - 0.25) < 1e-6
        for (_cid, t_true), rec in zip(got, recs, strict=True):
            # The station's belief (clock-synced ack) is within its clock-sync bound of the truth.
            assert abs(rec.tb_s - t_true) <= rec.clock_rtt_s / 2 + 1e-4
            assert rec.t0_s <= t_true <= rec.tc_s
        # Garbage on the channel is counted, not fatal.
        truth.datagram_received(b"not json", ("127.0.0.1", 1))
        assert truth.n_bad == 1 and truth.n_received == 5
    finally:
        transport.close()
