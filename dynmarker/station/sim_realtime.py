"""The closed loop in real time: real WebSockets, a real display, the same pipeline and world.

The station's aiohttp application (``transports.server.make_app``) listens on
127.0.0.1 with an ephemeral port; a real headless display agent
(``dynmarker-display``) is started as a subprocess and connects to it (or,
with ``display="web"``, the URL is printed and a browser page is awaited).
Station time is ``time.monotonic()``.

What the camera sees is what the display really presented, when it did: the
headless agent reports each presentation's true instant (host monotonic
clock) on a sim-only truth channel (a local UDP socket beside the protocol,
``--truth-udp``), and those go into the ``DisplayHistory`` — the camera's
view and the scorer's truth for wrong-model poses and the change records.
The station's protocol session never sees that channel; it pairs with its
own acks through its own clock sync. (A browser display has no truth
channel: then the history falls back to its acks and the summary says so.)
A frame captured at t is rendered ``render_after_s`` later with the
history's frame at t, and reaches the pipeline when the world's
``VideoLink`` delivers it (latency, heavy-tailed jitter, stalls, drops); the
station stamps it with its own latency estimate (``station.video_timing``).

Blocking work never runs on the event loop: rendering runs in one worker
thread, the pipeline (detection, control) in another, and every call into
the pipeline — frames, display events, sent shows — goes through that one
worker in order, so the pipeline needs no locks. If the pipeline is still
busy when a frame arrives, the older waiting frame is dropped (drop-oldest,
as a real camera reader does).

Faults (``SimOptions.faults``, issue 8) are injected on the real parts: the
agent process is killed at ``disconnect_at_s`` and a new one started
``disconnect_for_s`` later (it connects afresh, the hub re-sends the current
config); message faults and a display that never acks go through a
``FaultyRelay`` WebSocket proxy between the agent and the station; video
freezes and dropped frames are frames the camera loop does not deliver; a
clock jump restarts the agent with its clock ``clock_jump_s`` ahead (its
clock can only be set at start). Every display connection, disconnection,
error and injected fault is a record in the run log.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.events import (
    DisplayConnected,
    ErrorReceived,
    ProtocolViolation,
    ShowDisplayed,
    ShowRejected,
)
from dynmarker.sim.faults import Faults
from dynmarker.sim.observations import CameraFrame
from dynmarker.sim.scenarios import Scenario
from dynmarker.sim.telemetry import AutopilotTelemetry
from dynmarker.sim.vehicle import VelocityCommand
from dynmarker.sim.video_link import VideoLink
from dynmarker.sim.world import DisplayHistory
from dynmarker.station.sim_fast import (
    SimBase,
    SimOptions,
    SimResult,
)
from dynmarker.station.sim_telemetry import deliver as deliver_telemetry


class TruthChannel(asyncio.DatagramProtocol):
    """The sim-only truth channel: the agent's true presentation instants over local UDP.

    Each datagram is ``{"config_id", "seq", "t_presented_s"}``; ``on_presented``
    is called with (config_id, t_presented_s) on the event loop.
    """

    def __init__(self, on_presented) -> None:
        self.on_presented = on_presented
        self.n_received = 0
        self.n_bad = 0
        self.transport = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        import json

        try:
            msg = json.loads(data)
            config_id, t_s = int(msg["config_id"]), float(msg["t_presented_s"])
        except (ValueError, KeyError, TypeError):
            self.n_bad += 1
            return
        self.n_received += 1
        self.on_presented(config_id, t_s)

    @property
    def port(self) -> int:
        return self.transport.get_extra_info("sockname")[1]


class RealtimeError(RuntimeError):
    """The real-time run could not start or lost its display."""


def display_agent_command(
    url: str,
    screen: ScreenGeometry,
    refresh_hz: float = 60.0,
    clock_offset_s: float = 0.0,
    truth_port: int | None = None,
) -> list[str]:
    """How to start the headless agent for ``screen``: ``dynmarker-display`` when its
    CLI is installed, else the same agent class run by this Python."""
    import importlib.util

    if importlib.util.find_spec("dynmarker.transports.display_agent_cli") is not None:
        exe = Path(sys.executable).with_name("dynmarker-display")
        found = str(exe) if exe.exists() else shutil.which("dynmarker-display")
        prefix = (
            [found]
            if found
            else [
                sys.executable,
                "-c",
                "import sys; from dynmarker.station.cli import display_main; "
                "sys.exit(display_main())",
            ]
        )
        return [
            *prefix,
            "--url",
            url,
            "--screen",
            f"{screen.width_px}x{screen.height_px}",
            "--ppmm",
            repr(screen.px_per_mm),
            "--refresh-hz",
            repr(refresh_hz),
            "--clock-offset-s",
            repr(clock_offset_s),
            *(["--truth-udp", f"127.0.0.1:{truth_port}"] if truth_port is not None else []),
        ]
    code = (
        "import asyncio, sys\n"
        "from dynmarker.markers.screen import ScreenGeometry\n"
        "from dynmarker.transports.display_agent import DisplayAgent\n"
        "s = ScreenGeometry.model_validate_json(sys.argv[2])\n"
        "asyncio.run(DisplayAgent(sys.argv[1], screen=s, refresh_hz=float(sys.argv[3])).run())\n"
    )
    return [sys.executable, "-c", code, url, screen.model_dump_json(), repr(refresh_hz)]


class FaultyRelay:
    """A WebSocket proxy between the display agent and the station that injects faults.

    Each message, in either direction, may be lost, duplicated, held back by
    ``reorder_extra_s`` (so a later one overtakes it) or delayed; messages
    from the display containing one of ``drop_from_display`` (an ``ack
    displayed``) are dropped. Real sockets on both sides: the agent connects
    to ``url``; the relay opens its own connection to the station per client.
    """

    def __init__(
        self,
        upstream_url: str,
        faults: Faults,
        seed: int = 0,
        reorder_extra_s: float = 0.05,
        drop_from_display: tuple[str, ...] = (),
    ) -> None:
        self.upstream_url = upstream_url
        self.faults = faults
        self.reorder_extra_s = reorder_extra_s
        self.drop_from_display = drop_from_display
        self._rng = np.random.default_rng([seed, 0x3E1A])
        self.counts = {"forwarded": 0, "lost": 0, "duplicated": 0, "reordered": 0, "dropped": 0}
        self._server = None
        self._tasks: set[asyncio.Task] = set()
        self.url = ""

    async def start(self) -> None:
        from urllib.parse import urlsplit, urlunsplit

        from websockets.asyncio.server import serve

        self._server = await serve(self._handler, "127.0.0.1", 0, max_size=None)
        port = self._server.sockets[0].getsockname()[1]
        u = urlsplit(self.upstream_url)
        self.url = urlunsplit((u.scheme, f"127.0.0.1:{port}", u.path, u.query, ""))

    async def stop(self) -> None:
        for t in list(self._tasks):
            t.cancel()
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)

    async def _handler(self, client) -> None:
        from websockets.asyncio.client import connect

        async with connect(self.upstream_url, max_size=None) as upstream:
            up = asyncio.create_task(self._pump(client, upstream, from_display=True))
            down = asyncio.create_task(self._pump(upstream, client, from_display=False))
            await asyncio.wait([up, down], return_when=asyncio.FIRST_COMPLETED)
            for t in (up, down):
                t.cancel()

    async def _pump(self, src, dst, *, from_display: bool) -> None:
        f, rng = self.faults, self._rng
        with contextlib.suppress(Exception):
            async for msg in src:
                text = msg if isinstance(msg, str) else ""
                if from_display and any(d in text for d in self.drop_from_display):
                    self.counts["dropped"] += 1
                    continue
                if f.loss and rng.random() < f.loss:
                    self.counts["lost"] += 1
                    continue
                copies = 2 if (f.duplicate and rng.random() < f.duplicate) else 1
                self.counts["duplicated"] += copies - 1
                for _ in range(copies):
                    delay = f.extra_delay_s
                    if f.reorder and rng.random() < f.reorder:
                        delay += self.reorder_extra_s
                        self.counts["reordered"] += 1
                    self.counts["forwarded"] += 1
                    if delay <= 0:
                        await dst.send(msg)
                    else:
                        task = asyncio.create_task(self._later(dst, msg, delay))
                        self._tasks.add(task)
                        task.add_done_callback(self._tasks.discard)

    @staticmethod
    async def _later(dst, msg, delay_s: float) -> None:
        await asyncio.sleep(delay_s)
        with contextlib.suppress(Exception):
            await dst.send(msg)


def needs_relay(f: Faults) -> bool:
    return bool(f.loss or f.duplicate or f.reorder or f.extra_delay_s or f.never_ack)


class RealtimeSim(SimBase):
    """One landing in real time against a real display over WebSockets."""

    def __init__(
        self,
        scenario: Scenario,
        options: SimOptions,
        *,
        display: str = "headless",
        host: str = "127.0.0.1",
        port: int = 0,
        connect_timeout_s: float = 20.0,
        render_after_s: float = 0.06,
        token: str | None = None,
        print_qr: bool = True,
    ) -> None:
        self.scenario = scenario
        self.token = token
        self.print_qr = print_qr
        self._feed = None  # the operator page's OperatorFeed, when the web routes exist
        self._t_last_image_s = -1.0
        self.options = options
        self.display_kind = display
        self.host = host
        self.port = port
        self.connect_timeout_s = connect_timeout_s
        # World side: the render must be done before the frame can arrive.
        self.render_after_s = min(render_after_s, 0.8 * scenario.video_latency_s)
        self._build_world(scenario, options)
        self._start_records(scenario, options)
        self.history: DisplayHistory | None = None
        self._rng = np.random.default_rng([scenario.seed, 0x7E])
        self._render_pool = ThreadPoolExecutor(1, thread_name_prefix="sim-render")
        self._pipe_pool = ThreadPoolExecutor(1, thread_name_prefix="station-pipeline")
        self._agent: subprocess.Popen | None = None
        self._t0 = 0.0
        self._done = asyncio.Event()
        self._waiting_frame: tuple | None = None
        self._pipeline_busy = False
        self.n_frames_dropped = 0
        self.n_late_acks = 0
        self._unsent: list = []
        self.url = ""
        self.faults = options.faults
        self._fault_rng = np.random.default_rng([scenario.seed, 0xFA])
        self._relay: FaultyRelay | None = None
        self._last_cmd = None  # the last config sent: what should be on screen
        self._reshow = None  # to show again on a restarted server (as the hub does itself)
        self._agent_clock_offset_s = 0.0
        self.n_agents_started = 0
        self.n_display_connections = 0
        self.n_display_disconnects = 0
        self.n_frames_lost = 0  # frames the injected video faults never delivered
        self.video_link = VideoLink(
            scenario.video_link, np.random.default_rng([scenario.seed, 0x71DE0])
        )
        self._truth: TruthChannel | None = None
        #: Renders submitted and not finished; frames the world could not render in time.
        self._renders_pending = 0
        self.n_frames_unrendered = 0
        self._tb_true: dict[int, float] = {}  # config id -> true presentation (station time)
        self.telemetry = None
        if self.pipeline.config.attitude == "telemetry":
            self.telemetry = AutopilotTelemetry(options.telemetry, seed=scenario.seed)
        self._next_timesync_poll_s = -math.inf

    # --- time ---------------------------------------------------------------

    def now(self) -> float:
        return time.monotonic()

    # --- the run -------------------------------------------------------------

    @property
    def agent_process(self) -> subprocess.Popen | None:
        """The headless display agent this run started (None: an external display)."""
        return self._agent

    async def run(self) -> SimResult:
        from dynmarker.station.sim_display_link import StationLink

        wall0 = time.perf_counter()
        self._t0 = self.now()
        self.recorder.t_offset_s = self._t0
        link = StationLink(self.host, self.port, self._on_events, self.now)
        if self.token:
            # A given token (an external agent knows it): the link's app is rebuilt with it
            # before it starts listening.
            from dynmarker.transports.server import make_app

            link.token = self.token
            link.app = make_app(link.hub, token=self.token)
        await link.start()
        try:
            from dynmarker.transports.web_routes import operator_feed

            self._feed = operator_feed(link.app)
        except (ImportError, KeyError):
            self._feed = None
        self.link = link
        self.url = link.display_url
        if self.print_qr:
            # The operator page needs the token too (issue 15): say where it is.
            print(f"operator page: {link.operator_url}", file=sys.stderr, flush=True)
        if self.display_kind == "headless":
            _, self._truth = await asyncio.get_running_loop().create_datagram_endpoint(
                lambda: TruthChannel(self._on_true_presented), local_addr=("127.0.0.1", 0)
            )
        if needs_relay(self.faults):
            drop = ('"stage":"displayed"',) if self.faults.never_ack else ()
            self._relay = FaultyRelay(
                link.agent_url, self.faults, self.scenario.seed, drop_from_display=drop
            )
            await self._relay.start()
        try:
            # The flight's time origin is set in there, just before the first show.
            await self._connect_display(link)
            tasks = [
                asyncio.create_task(self._physics(), name="sim-physics"),
                asyncio.create_task(self._camera(), name="sim-camera"),
                asyncio.create_task(self._inject_faults(), name="sim-faults"),
            ]
            try:
                await asyncio.wait_for(self._done.wait(), self.scenario.max_time_s)
            except TimeoutError:
                pass
            finally:
                # Also when the time ran out: frames still in flight must not start work.
                self._done.set()
                for t in tasks:
                    t.cancel()
                for t in tasks:
                    with contextlib.suppress(asyncio.CancelledError):
                        await t
                # Let the pipeline worker finish what it has.
                await asyncio.get_running_loop().run_in_executor(self._pipe_pool, lambda: None)
        finally:
            if self._relay is not None:
                await self._relay.stop()
            if self._truth is not None:
                self._truth.transport.close()
            await link.stop()
            self._stop_agent()
            self._render_pool.shutdown(wait=True)
            self._pipe_pool.shutdown(wait=True)
        wall = time.perf_counter() - wall0
        t_end = self.now() - self._t0
        extra = {
            "mode": "realtime",
            "display": self.display_kind,
            "scenario": self.scenario.name,
            "seed": self.scenario.seed,
            "strategy": self.options.pipeline.strategy,
            "timing": self.options.pipeline.timing,
            "id_banks": self.options.pipeline.id_banks,
            "camera": self.scenario.camera,
            "screen": self.scenario.screen,
            "switch_distance_m": round(self.pipeline.controller.switch_distance_m, 3),
            "frames_dropped": self.n_frames_dropped,
            "late_acks": self.n_late_acks,
            "frames_lost_to_faults": self.n_frames_lost,
            "display_connections": self.n_display_connections,
            "display_disconnects": self.n_display_disconnects,
            "agents_started": self.n_agents_started,
            "relay": None if self._relay is None else dict(self._relay.counts),
            "ground_truth": (
                "display acks (no truth channel)" if self._truth is None else "agent truth channel"
            ),
            "truth_records": None if self._truth is None else self._truth.n_received,
            "frames_lost_on_video_link": self.video_link.n_dropped,
            "frames_not_rendered_in_time": self.n_frames_unrendered,
            "video_stalls": len(self.video_link.stalls),
            "calibration_error": self.scenario.calibration_error,
            "video_latency_est_ms": round(1000 * self.video_timing.latency_s, 2),
            "timeline_margin_ms": round(1000 * self.pipeline.margin_s, 2),
            "display_url": self.url,
            "max_tilt_deg": round(self.vehicle.max_tilt_deg, 2),
            "attitude": self.pipeline.config.attitude,
            "attitude_fallback_frames": self.pipeline.n_attitude_fallbacks,
            **self._station_extra(),
            "wall_s": round(wall, 3),
        }
        T_final = self.rig.T_cam_marker(self.vehicle.T_world_cam)
        summary = self.recorder.finish(self.vehicle, self.T_world_marker, t_end, extra, T_final)
        if self._feed is not None:
            self._feed.publish_run_end(None, summary)
        self.log.write_summary(summary)
        self.log.close()
        return SimResult(summary, self.recorder.metrics, self.log, wall)

    async def _connect_display(self, link) -> None:
        if self.display_kind == "headless":
            self._start_agent()
        else:
            from dynmarker.transports.qr import print_display_url

            print_display_url(link.display_url, file=sys.stderr, qr=self.print_qr)
            print(
                f"  (add &ppmm=<pixels per mm of that screen>; this scenario's screen has "
                f"{self.screen.px_per_mm:.2f})\n"
                f"headless agent: dynmarker-display --url '{link.agent_url}'\n"
                "waiting for a display to connect...",
                file=sys.stderr,
                flush=True,
            )
        deadline = self.now() + (self.connect_timeout_s if self.display_kind == "headless" else 600)
        while not link.connected:
            if self._agent is not None and self._agent.poll() is not None:
                stderr = self._agent.stderr
                err = stderr.read().decode(errors="replace") if stderr else ""
                raise RealtimeError(
                    f"the headless display agent exited with code {self._agent.returncode}: "
                    f"{err.strip()[-500:]}"
                )
            if self.now() > deadline:
                raise RealtimeError(
                    f"no display connected to {link.display_url} within "
                    f"{self.connect_timeout_s:g} s"
                )
            await asyncio.sleep(0.02)
        screen = link.screen or self.screen
        if screen != self.screen:
            if self.display_kind == "headless":
                raise RealtimeError(
                    f"the agent's screen {screen} is not the simulated screen {self.screen}"
                )
            # A browser page has its own screen: simulate that one.
            print(
                f"display screen {screen.width_px}x{screen.height_px} px at "
                f"{screen.px_per_mm:.2f} px/mm ({screen.width_mm:.0f}x{screen.height_mm:.0f} mm)",
                file=sys.stderr,
            )
            self._build_world(self.scenario, self.options, screen=screen)
            self.recorder.rig = self.rig
        self.history = DisplayHistory(screen)
        self._started = False
        # The flight starts now: station times in the log count from here, like the
        # vehicle's clock. Before the first show, so every change's t0, tb and tc are
        # on one origin (issue 19: the first t0 was on the origin from before the
        # display connected, and the summary's delay means were off by that wait).
        self._t0 = self.now()
        self.recorder.t_offset_s = self._t0
        self.vehicle.t_s = 0.0
        await self._send_shows_async(await self._pipe(self.pipeline.start, self.now()))

    def _agent_url(self) -> str:
        return self._relay.url if self._relay is not None else self.link.agent_url

    def _start_agent(self) -> None:
        cmd = display_agent_command(
            self._agent_url(),
            self.screen,
            self.scenario.display_refresh_hz,
            clock_offset_s=self._agent_clock_offset_s,
            truth_port=None if self._truth is None else self._truth.port,
        )
        self._agent = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ)
        )
        self.n_agents_started += 1

    def _log_fault(self, kind: str, **fields) -> None:
        self.log.write("fault", self.now() - self._t0, fault=kind, **fields)

    async def _inject_faults(self) -> None:
        """The timed faults, in flight time: kill and restart the agent, jump its clock."""
        f = self.faults
        steps: list[tuple[float, str]] = []
        if f.disconnect_at_s is not None:
            steps += [
                (f.disconnect_at_s, "kill"),
                (f.disconnect_at_s + f.disconnect_for_s, "start"),
            ]
        if f.clock_jump_at_s is not None:
            steps.append((f.clock_jump_at_s, "clock_jump"))
        if f.station_restart_at_s is not None:
            t_back = f.station_restart_at_s + f.station_restart_for_s
            steps += [(f.station_restart_at_s, "station_stop"), (t_back, "station_start")]
        for t_s, what in sorted(steps):
            await asyncio.sleep(max(0.0, self._t0 + t_s - self.now()))
            if what == "station_stop":
                self._log_fault("station_restart", phase="server stopped")
                await self.link.stop()
                continue
            if what == "station_start":
                await self._restart_station_link()
                self._log_fault("station_restart", phase="server started")
                continue
            if self.display_kind != "headless":
                self._log_fault(what, skipped="only the headless agent can be faulted")
                continue
            if what == "kill":
                self._log_fault("display_disconnect", how="agent process killed")
                self._stop_agent(kill=True)
            elif what == "start":
                self._log_fault("display_reconnect", how="new agent process")
                self._start_agent()
            else:
                # The agent's clock is set at start: the jump is a restart with the new offset.
                self._agent_clock_offset_s += f.clock_jump_s
                self._log_fault("display_clock_jump", jump_s=f.clock_jump_s)
                self._stop_agent(kill=True)
                self._start_agent()

    async def _restart_station_link(self) -> None:
        """A new display server on the same port and token (the agent knows both); the
        config that should be on screen is shown again once a display connects."""
        from dynmarker.station.sim_display_link import StationLink
        from dynmarker.transports.server import make_app

        old = self.link
        new = StationLink(self.host, old.port, self._on_events, self.now)
        new.token = old.token
        new.app = make_app(new.hub, token=old.token)
        new.adopt_specs(old)
        await new.start()
        self.link = new
        if self._relay is not None:
            self._relay.upstream_url = new.agent_url
        self._reshow = self._last_cmd

    def _stop_agent(self, kill: bool = False) -> None:
        if self._agent is None:
            return
        if self._agent.poll() is None and kill:
            self._agent.kill()
            self._agent.wait(timeout=5)
        if self._agent.poll() is None:
            self._agent.terminate()
            try:
                self._agent.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._agent.kill()
                self._agent.wait(timeout=5)
        if self._agent.stderr is not None:
            self._agent.stderr.close()

    async def _pipe(self, fn, *args):
        return await asyncio.get_running_loop().run_in_executor(self._pipe_pool, fn, *args)

    # --- display events --------------------------------------------------------

    def _on_events(self, events: list) -> None:
        """Called on the event loop by the station link with every session event."""
        loop = asyncio.get_running_loop()
        t_log = self.now() - self._t0
        for ev in events:
            self._log_event(ev, t_log)
            self.video_timing.on_display_event(ev)
            if isinstance(ev, ShowDisplayed) and self.history is not None:
                spec = self.link.spec_of_config(ev.config_id)
                if spec is not None and self._truth is None:
                    # No truth channel (a browser): its acks are the best record there is.
                    self.history.add(ev.tb_s, ev.config_id, spec)
                if self.now() - ev.tb_s > self.render_after_s:
                    self.n_late_acks += 1
                tb_true = self._tb_true.get(ev.config_id) if self._truth else ev.tb_s
                self.recorder.on_displayed(ev, tb_true)
                if self._feed is not None and spec is not None:
                    self._feed.publish_change(
                        {
                            "config_id": ev.config_id,
                            "kind": spec.kind,
                            "t0_s": ev.t0_s - self._t0,
                            "tb_s": ev.tb_s - self._t0,
                            "tc_s": ev.tc_s - self._t0,
                            "d_ms_s": ev.d_ms_s,
                            "d_mu_s": ev.d_mu_s,
                        }
                    )
                    self._feed.publish_marker(displayed={"config_id": ev.config_id, "spec": spec})
            if isinstance(ev, DisplayConnected):
                continue
            loop.run_in_executor(self._pipe_pool, self.pipeline.on_display_event, ev)
        if self.link.connected and self._reshow is not None:
            # Not a new change: a(t) and the metrics already know this config.
            cmd, self._reshow = self._reshow, None
            self.link.show(cmd.config_id, cmd.displayed_spec)
            self.log.write("reshown", t_log, config_id=cmd.config_id)
        if self.link.connected and self._unsent:
            pending, self._unsent = self._unsent, []
            self._send_shows(pending)

    def _on_true_presented(self, config_id: int, t_presented_s: float) -> None:
        """The truth channel: config ``config_id`` really lit up at ``t_presented_s``."""
        self._tb_true[config_id] = t_presented_s
        if len(self._tb_true) > 512:
            del self._tb_true[next(iter(self._tb_true))]
        spec = self.link.spec_of_config(config_id)
        if spec is not None and self.history is not None:
            self.history.add(t_presented_s, config_id, spec)

    def _log_event(self, ev, t_s: float) -> None:
        """Connections, disconnections and errors of the display go into the run log."""
        from dynmarker.protocol.events import DisplayDisconnected

        if isinstance(ev, DisplayConnected):
            self.n_display_connections += 1
            self.log.write("display_connected", t_s, display_id=ev.display_id)
        elif isinstance(ev, DisplayDisconnected):
            self.n_display_disconnects += 1
            self.log.write(
                "display_disconnected", t_s, display_id=ev.display_id, session_id=ev.session_id
            )
        elif isinstance(ev, (ErrorReceived, ProtocolViolation, ShowRejected)):
            fields = {k: v for k, v in vars(ev).items() if not k.startswith("_")}
            # The event's own time must not collide with the record's t_s argument.
            fields["t_event_s"] = fields.pop("t_s", None)
            self.log.write("display_error", t_s, event=type(ev).__name__, **fields)

    def _send_shows(self, cmds) -> None:
        loop = asyncio.get_running_loop()
        for cmd in cmds:
            if not self.link.connected:
                self._unsent.append(cmd)
                continue
            t0 = self.now()
            self._last_cmd = cmd
            seq = self.link.show(cmd.config_id, cmd.displayed_spec)
            if seq is None:
                continue  # the controlling display cannot show it: reported, logged
            self.recorder.on_sent(cmd, seq, t0)
            loop.run_in_executor(self._pipe_pool, self.pipeline.on_show_sent, cmd, seq, t0)

    async def _send_shows_async(self, cmds) -> None:
        self._send_shows(cmds)

    # --- physics and camera ------------------------------------------------------

    async def _physics(self) -> None:
        dt = 1.0 / self.options.physics_hz
        t_next = self.now()
        t_sim = 0.0
        while True:
            # Catch up in fixed steps with the real clock (a late tick runs several).
            now = self.now() - self._t0
            while t_sim + dt <= now:
                self.vehicle.step(dt)
                t_sim += dt
                if self.telemetry is not None:
                    self._telemetry_sent(self.telemetry.on_physics(self._t0 + t_sim, self.vehicle))
            if self.telemetry is not None:
                self._timesync_poll()
            v = self.vehicle
            if v.touchdown_t_s is not None:
                v.disarm()
                if t_sim >= v.touchdown_t_s + self.options.after_touchdown_s:
                    self._done.set()
                    return
            t_next += dt
            await asyncio.sleep(max(0.0, t_next - self.now()))

    # --- the autopilot's telemetry (same messages as fast mode, real clock) -------

    def _telemetry_sent(self, msgs) -> None:
        loop = asyncio.get_running_loop()
        for m in msgs:
            loop.call_later(max(0.0, m.t_arrival_s - self.now()), self._telemetry_arrived, m)

    def _telemetry_arrived(self, msg) -> None:
        # Stamped on arrival here (as a MAVLink reader thread would), handed to the
        # pipeline's thread: the tracker is only ever touched from there. After the
        # run (its pools are shut down) a late message is dropped quietly.
        if self._done.is_set():
            return
        t = self.now()
        loop = asyncio.get_running_loop()
        loop.run_in_executor(
            self._pipe_pool, deliver_telemetry, self.pipeline.attitude, msg, t, self.pipeline.height
        )

    def _timesync_poll(self) -> None:
        now = self.now()
        if now < self._next_timesync_poll_s or self._done.is_set():
            return
        self._next_timesync_poll_s = now + 0.05
        loop = asyncio.get_running_loop()
        fut = loop.run_in_executor(self._pipe_pool, self.pipeline.attitude.clock.timesync_due, now)

        def asked(f: asyncio.Future) -> None:
            if f.cancelled() or f.exception() is not None or not f.result():
                return
            if not self._done.is_set():
                self._telemetry_sent(self.telemetry.timesync_request(now, self.now()))

        fut.add_done_callback(asked)

    async def _camera(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.scenario.camera_fps
        t_next = self.now()
        while True:
            t_capture = self.now()
            if not self.vehicle.landed and self._frame_lost(t_capture - self._t0):
                self.n_frames_lost += 1
            elif not self.vehicle.landed and self._renders_pending >= 2:
                # The simulator's renderer is behind real time (a loaded machine): this
                # frame is never made, rather than every later frame arriving ever later.
                self.n_frames_unrendered += 1
            elif not self.vehicle.landed:
                self._renders_pending += 1
                snap = self._snapshot(t_capture)
                loop.call_later(self.render_after_s, self._render_frame, snap)
            t_next += period
            await asyncio.sleep(max(0.0, t_next - self.now()))

    def _publish_operator(self, res, image: np.ndarray, frame) -> None:
        """The operator page: every detection and state, camera images at <= 10 Hz."""
        feed = self._feed
        t_s = res.t_capture_s - self._t0
        if t_s - self._t_last_image_s >= 0.1:
            self._t_last_image_s = t_s
            feed.publish_image(image, t_s)
        feed.publish_detection(res.detection, t_s)
        feed.publish_state(
            {
                "phase": res.phase,
                "family": res.family,
                "paired_config": res.config_id,
                "descending": res.descending,
                "z_m": round(frame.p_world_m[2], 3),
                "invalidated": res.invalidated,
            }
        )
        if res.shows:
            cmd = res.shows[-1]
            self._feed.publish_marker(
                commanded={"config_id": cmd.config_id, "spec": cmd.displayed_spec}
            )

    def _frame_lost(self, t_s: float) -> bool:
        f = self.faults
        frozen = f.video_freeze_at_s is not None and (
            f.video_freeze_at_s <= t_s < f.video_freeze_at_s + f.video_freeze_for_s
        )
        return frozen or bool(f.frame_drop and self._fault_rng.random() < f.frame_drop)

    def _snapshot(self, t_capture: float) -> dict:
        v = self.vehicle
        T_world_cam = v.T_world_cam
        w_cam = v.angular_velocity_cam_radps()
        return {
            "t": t_capture,
            "T_world_cam": T_world_cam,
            "v_cam": v.velocity_cam_mps(),
            "w_cam": w_cam,
            "p_world_m": v.state.p_world_m - self.T_world_marker[:3, 3],
        }

    def _render_frame(self, snap: dict) -> None:
        assert self.history is not None
        if self._done.is_set():
            self._renders_pending -= 1
            return  # the run ended (or timed out) while this frame waited: the pools are closing
        shown = self.history.at(snap["t"])
        loop = asyncio.get_running_loop()
        fut = loop.run_in_executor(
            self._render_pool,
            self.rig.capture,
            snap["T_world_cam"],
            shown.framebuffer,
            snap["v_cam"],
            snap["w_cam"],
        )
        sc = self.scenario
        t_arrive = self.video_link.arrival_s(snap["t"])
        if t_arrive is None:
            fut.add_done_callback(
                lambda f: setattr(self, "_renders_pending", self._renders_pending - 1)
            )
            self.n_frames_lost += 1
            return
        truth = {
            "t_capture_true_s": snap["t"],
            "T_cam_marker_true": self.rig.T_cam_marker(snap["T_world_cam"]),
            "p_world_m": snap["p_world_m"],
            "config_on_screen": shown.config_id,
            "family_on_screen": None if shown.config_id is None else shown.spec.kind,
            "latency_true_s": sc.video_latency_s,
        }

        def rendered(f: asyncio.Future) -> None:
            self._renders_pending -= 1
            if f.cancelled() or f.exception() is not None or self._done.is_set():
                return
            delay = max(0.0, t_arrive - self.now())
            frame = CameraFrame(f.result(), t_arrive)
            loop.call_later(delay, self._frame_arrived, frame, truth)

        fut.add_done_callback(rendered)

    def _frame_arrived(self, frame: CameraFrame, truth: dict) -> None:
        if self._done.is_set():
            return
        # Every arrival is stamped (the backlog sees the whole stream), dropped or not.
        stamp = self.video_timing.stamp(frame.t_arrive_s)
        if self._pipeline_busy:
            if self._waiting_frame is not None:
                self.n_frames_dropped += 1
            self._waiting_frame = (frame.image, stamp, truth)
            return
        self._start_processing(frame.image, stamp, truth)

    def _start_processing(self, image, stamp, truth) -> None:
        self._pipeline_busy = True
        vt = self.video_timing
        errors = (vt.capture_time_error_s(), vt.clock_sync_error_s())
        fut = asyncio.get_running_loop().run_in_executor(
            self._pipe_pool, self._process, image, stamp.t_capture_s, errors
        )
        fut.add_done_callback(lambda f: self._processed(f, image, truth, stamp))

    def _process(self, image, t_capture_est, errors):
        self.pipeline.set_timing_errors(*errors)
        return self.pipeline.process_frame(image, t_capture_est, self.now())

    def _processed(self, fut: asyncio.Future, image, truth, stamp=None) -> None:
        self._pipeline_busy = False
        if fut.cancelled():
            return
        exc = fut.exception()
        if exc is not None:
            self._done.set()
            raise exc
        res = fut.result()
        if res.detection is not None and stamp is not None:
            self.video_timing.on_named_detection(
                stamp, res.detection.config_id, res.first_sighting_t_capture_s
            )
        self._send_shows(res.shows)
        frame = self.recorder.on_frame(
            res,
            latency_est_s=None if stamp is None else stamp.latency_s,
            image=image if self.recorder.video is not None else None,
            T_world_marker=self.T_world_marker,
            T_body_cam=self.vehicle.params.T_body_cam,
            **truth,
        )
        if self._feed is not None:
            self._publish_operator(res, image, frame)
        if self._note_search(self.now() - self._t0):
            self._done.set()  # the search gave up (policy abort): the operator takes over
            return
        cmd = VelocityCommand(tuple(float(v) for v in res.v_body_mps), float(res.yaw_rate_radps))
        loop = asyncio.get_running_loop()
        if res.land:
            loop.call_later(self.scenario.command_latency_s, self.vehicle.land)
        else:
            loop.call_later(self.scenario.command_latency_s, self.vehicle.command, cmd)
        if self._waiting_frame is not None:
            waiting, self._waiting_frame = self._waiting_frame, None
            self._start_processing(*waiting)


def run_realtime(
    scenario: Scenario,
    options: SimOptions | None = None,
    *,
    display: str = "headless",
    host: str = "127.0.0.1",
    port: int = 0,
    token: str | None = None,
    print_qr: bool = True,
) -> SimResult:
    sim = RealtimeSim(
        scenario,
        options or SimOptions(),
        display=display,
        host=host,
        port=port,
        token=token,
        print_qr=print_qr,
    )
    return asyncio.run(sim.run())
