import asyncio
import contextlib
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from transport_helpers import SMALL_SCREEN, Station  # noqa: E402

from dynmarker.protocol.station_session import StationTimings  # noqa: E402
from dynmarker.transports.display_agent import DisplayAgent  # noqa: E402
from dynmarker.transports.display_hub import DisplayHub  # noqa: E402
from dynmarker.transports.server import make_app, start_server  # noqa: E402


@pytest.fixture
async def make_station():
    runners = []

    async def factory(token=None, timings=None, **app_kw):
        hub = DisplayHub(timings=timings or StationTimings(ping_interval_s=0.2))
        app = make_app(hub, token=token, web_routes=False, **app_kw)
        runner, port = await start_server(app, "127.0.0.1", 0)
        runners.append(runner)
        return Station(hub, runner, port, token)

    yield factory
    for r in runners:
        await r.cleanup()


@pytest.fixture
async def run_agent():
    tasks = []

    async def factory(url, **kw):
        kw.setdefault("screen", SMALL_SCREEN)
        agent = DisplayAgent(url, **kw)
        task = asyncio.create_task(agent.run())
        tasks.append((agent, task))
        return agent, task

    yield factory
    for agent, task in tasks:
        agent.stop()
        task.cancel()
        with contextlib.suppress(BaseException):
            await task
