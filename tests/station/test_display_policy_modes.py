"""One scripted sequence of display events through both drivers of the display-policy core.

Real time: the aiohttp hub on a real server on 127.0.0.1 port 0 with real
headless agents (``DisplayAgent`` over WebSockets). Fast mode: the virtual
displays' driver (``VirtualDisplayHub``) on a virtual clock and links. The
script: display A connects and says hello, config 1 is shown and acked, A
disconnects, A reconnects (and is sent config 1 again), a second display B
with a smaller screen connects, config 2 (too big for B) is shown, and a socket
that never says hello opens and closes. Both must give the same actions.
"""

import asyncio

import numpy as np
import websockets

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import WhyCon
from dynmarker.protocol import close_codes
from dynmarker.protocol import display_policy as dp
from dynmarker.protocol.events import ClockSynced
from dynmarker.protocol.station_session import StationTimings
from dynmarker.sim.virtual_clock import VirtualClock
from dynmarker.sim.virtual_net import Link, LinkParams
from dynmarker.sim.world import DisplayHistory, VirtualDisplay
from dynmarker.station.sim_virtual_displays import VirtualDisplayHub
from dynmarker.transports.access import make_token
from dynmarker.transports.display_agent import DisplayAgent
from dynmarker.transports.display_hub import DisplayHub
from dynmarker.transports.server import display_ws_url, make_app, start_server

SCREEN_A = ScreenGeometry(width_px=320, height_px=240, px_per_mm=2.0)  # 160 x 120 mm
SCREEN_B = ScreenGeometry(width_px=64, height_px=64, px_per_mm=1.0)  # 64 x 64 mm
SPEC_1 = WhyCon(outer_diameter_mm=40, inner_diameter_mm=20)  # fits both
SPEC_2 = WhyCon(outer_diameter_mm=100, inner_diameter_mm=50)  # fits A only
TIMINGS = StationTimings(ping_interval_s=0.2)


def shape(trace: list) -> list[tuple]:
    """The actions without times; sessions numbered in order of appearance. Clock-sync
    reports are left out: how many pongs arrive between two steps is timing."""
    ids: dict[str, str] = {}

    def sid(s):
        return ids.setdefault(s, f"S{len(ids)}")

    out = []
    for a in trace:
        if isinstance(a, dp.Report):
            e = a.event
            if isinstance(e, ClockSynced):
                continue
            out.append(
                (
                    "Report",
                    type(e).__name__,
                    getattr(e, "display_id", None),
                    getattr(e, "config_id", None),
                )
            )
        elif isinstance(a, dp.Admit):
            out.append(("Admit", sid(a.session_id), a.display_id, a.controlling))
        elif isinstance(a, dp.SendShow):
            out.append(("SendShow", sid(a.session_id), a.config_id))
        elif isinstance(a, dp.RecordChange):
            out.append(("RecordChange", sid(a.session_id), a.display_id, a.event.config_id))
        elif isinstance(a, dp.CloseDisplay):
            out.append(("CloseDisplay", sid(a.session_id), a.close_code))
        elif isinstance(a, dp.Log):
            out.append(("Log", a.key))
    return out


EXPECTED = [
    # A connects: it is the first display, so it controls.
    ("Admit", "S0", "A", True),
    ("Report", "DisplayConnected", "A", None),
    # config 1 on A: sent, received, displayed.
    ("SendShow", "S0", 1),
    ("Report", "ShowReceived", None, 1),
    ("RecordChange", "S0", "A", 1),
    ("Report", "ShowDisplayed", None, 1),
    # A's socket goes: the controlling display is down.
    ("Report", "DisplayDisconnected", "A", None),
    # A comes back on a new socket and is sent config 1 again.
    ("Admit", "S1", "A", True),
    ("SendShow", "S1", 1),
    ("Report", "DisplayConnected", "A", None),
    ("Report", "ShowReceived", None, 1),
    ("RecordChange", "S1", "A", 1),
    ("Report", "ShowDisplayed", None, 1),
    # B mirrors: it gets config 1 (it fits), its acks are kept but not reported.
    ("Admit", "S2", "B", False),
    ("SendShow", "S2", 1),
    ("RecordChange", "S2", "B", 1),
    # config 2 does not fit B: only A gets it, B's misfit is logged.
    ("SendShow", "S1", 2),
    ("Log", "unfit:B"),
    ("Report", "ShowReceived", None, 2),
    ("RecordChange", "S1", "A", 2),
    ("Report", "ShowDisplayed", None, 2),
    # A socket that never said hello closes: not display down, only logged.
    ("Log", "closed-before-hello"),
]


def _count(trace, kind, **fields) -> int:
    n = 0
    for a in trace:
        if isinstance(a, kind) and all(
            getattr(a, k, None) == v or getattr(getattr(a, "event", None), k, None) == v
            for k, v in fields.items()
        ):
            n += 1
    return n


def _reports(trace, name) -> int:
    return sum(1 for a in trace if isinstance(a, dp.Report) and type(a.event).__name__ == name)


# --- real time: aiohttp hub, real server, real agents ------------------------------


async def _until(pred, timeout_s=10.0):
    for _ in range(int(timeout_s / 0.01)):
        if pred():
            return
        await asyncio.sleep(0.01)
    raise AssertionError("timed out")


async def _realtime_trace() -> list:
    token = make_token()
    hub = DisplayHub(timings=TIMINGS)
    hub.policy.trace = trace = []
    runner, port = await start_server(make_app(hub, token=token, web_routes=False), "127.0.0.1", 0)
    url = display_ws_url("127.0.0.1", port, token)
    agents = []

    async def start_agent(display_id, screen):
        agent = DisplayAgent(url, display_id=display_id, screen=screen, refresh_hz=0)
        agents.append((agent, asyncio.create_task(agent.run())))
        return agents[-1]

    try:
        agent_a, task_a = await start_agent("A", SCREEN_A)
        await hub.wait_for_display(10.0, "A")
        hub.show(SPEC_1, 1)
        await hub.wait_displayed(1, 10.0, "A")
        agent_a.stop()
        await asyncio.wait_for(task_a, 10.0)
        await _until(lambda: _reports(trace, "DisplayDisconnected") == 1)
        await start_agent("A", SCREEN_A)
        await _until(lambda: _count(trace, dp.RecordChange, display_id="A", config_id=1) == 2)
        await start_agent("B", SCREEN_B)
        await _until(lambda: _count(trace, dp.RecordChange, display_id="B", config_id=1) == 1)
        hub.show(SPEC_2, 2)
        await _until(lambda: _count(trace, dp.RecordChange, display_id="A", config_id=2) == 1)
        bare = display_ws_url("127.0.0.1", port, None)  # no token, and it never says hello
        async with websockets.connect(bare):
            pass
        await _until(lambda: ("Log", "closed-before-hello") in shape(trace))
        await asyncio.sleep(0.1)
        return list(trace)  # before the agents stop
    finally:
        for agent, task in agents:
            agent.stop()
            task.cancel()
        await asyncio.gather(*(t for _, t in agents), return_exceptions=True)
        await runner.cleanup()


# --- fast mode: virtual displays on a virtual clock ------------------------------------


class _VirtualSocket:
    """One virtual display and its two links; ``reconnect`` opens a new station port."""

    n_ports = 0

    def __init__(self, clock, hub, display_id, screen, rng):
        params = LinkParams(delay_s=0.002, jitter_s=0.0005)
        self.hub = hub
        self.n = 0
        self.to_display = Link(clock, lambda t: self.display.receive(t), params, rng)
        self.to_station = Link(clock, lambda t: self.port.receive(t), params, rng)
        self.port = hub.open_port(self._new_session_id(), self.to_display.send)
        self.display = VirtualDisplay(
            clock, screen, DisplayHistory(screen), self.to_station.send,
            display_id=display_id, refresh_hz=60.0,
        )  # fmt: skip

    @classmethod
    def _new_session_id(cls) -> str:
        cls.n_ports += 1
        return f"v{cls.n_ports}"

    def disconnect(self):
        self.hub.close_port(self.port)

    def reconnect(self):
        self.port = self.hub.open_port(self._new_session_id(), self.to_display.send)
        self.display.reconnect()


def _fast_trace() -> list:
    clock = VirtualClock()
    hub = VirtualDisplayHub(clock, lambda ev: None, timings=TIMINGS)
    hub.policy.trace = trace = []
    rng = np.random.default_rng(3)

    def run(pred):
        clock.run_until(clock.now_s + 10.0, stop=pred)
        assert pred()

    a = _VirtualSocket(clock, hub, "A", SCREEN_A, rng)
    run(lambda: hub.controlling_port() is not None and hub.controlling_port().session.clock.synced)
    hub.show(1, SPEC_1)
    run(lambda: _count(trace, dp.RecordChange, display_id="A", config_id=1) == 1)
    a.disconnect()
    assert _reports(trace, "DisplayDisconnected") == 1
    a.reconnect()
    run(lambda: _count(trace, dp.RecordChange, display_id="A", config_id=1) == 2)
    _VirtualSocket(clock, hub, "B", SCREEN_B, rng)
    run(lambda: _count(trace, dp.RecordChange, display_id="B", config_id=1) == 1)
    hub.show(2, SPEC_2)
    run(lambda: _count(trace, dp.RecordChange, display_id="A", config_id=2) == 1)
    bare = hub.open_port("v-bare", lambda text: None)  # never says hello
    hub.close_port(bare)
    clock.run_until(clock.now_s + 0.1)
    return trace


async def test_the_aiohttp_hub_and_fast_mode_give_the_same_actions():
    realtime = shape(await _realtime_trace())
    fast = shape(_fast_trace())
    assert fast == EXPECTED
    assert realtime == EXPECTED


def test_fast_mode_closes_a_port_the_policy_refused():
    clock = VirtualClock()
    hub = VirtualDisplayHub(clock, lambda ev: None, timings=TIMINGS)
    rng = np.random.default_rng(1)
    _VirtualSocket(clock, hub, "A", SCREEN_A, rng)
    clock.run_until(0.5)
    dup = _VirtualSocket(clock, hub, "A", SCREEN_A, rng)  # same id, the first is alive
    clock.run_until(1.0)
    assert not dup.port.open
    assert dup.port.session.close_code == close_codes.DUPLICATE_DISPLAY
    assert hub.controlling_port() is not None and hub.controlling_port() is not dup.port
