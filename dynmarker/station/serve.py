"""``dynmarker-station serve``: serve displays and print each marker change with its delays.

Starts the station's aiohttp server (display socket, and the display and
operator pages when they are installed). With ``--demo-agent`` it also
starts a headless display agent as a subprocess and cycles marker changes,
printing d_ms, d_mu and the display's clock offset for each: the interim
demo until the simulator lands.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import signal
import sys

from dynmarker.markers.render import check_fits
from dynmarker.markers.specs import ArucoBoard, WhyCon
from dynmarker.protocol.events import ErrorReceived, ProtocolViolation
from dynmarker.transports.access import check_bind, make_token
from dynmarker.transports.display_hub import (
    ChangeRecord,
    DisplayDisconnected,
    DisplayHub,
    ShowRejectedError,
)
from dynmarker.transports.server import display_ws_url, make_app, start_server

#: What the demo cycles through: the approach of a landing, large WhyCon to small boards.
DEMO_SPECS = [
    WhyCon(outer_diameter_mm=140, inner_diameter_mm=70),
    WhyCon(outer_diameter_mm=100, inner_diameter_mm=45),
    ArucoBoard(ids=(0,), marker_length_mm=120),
    ArucoBoard(ids=(4, 5, 6, 7), cols=2, rows=2, marker_length_mm=60, separation_mm=10),
    ArucoBoard(
        ids=tuple(range(10, 19)),
        cols=3,
        rows=3,
        marker_length_mm=40,
        separation_mm=8,
        rotation_deg=90,
    ),
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="bind address (127.0.0.1)")
    parser.add_argument("--port", type=int, default=8765, help="port, 0 = any free one (8765)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--token", help="display access token (default: a random one)")
    group.add_argument(
        "--no-token", action="store_true", help="no token; refused beyond loopback unless forced"
    )
    parser.add_argument(
        "--allow-insecure-bind",
        action="store_true",
        help="listen beyond loopback with --no-token anyway (prints a warning)",
    )
    parser.add_argument(
        "--operator-token",
        help="token for the operator page, camera and QR code (default: the display token)",
    )
    parser.add_argument(
        "--public-host",
        action="append",
        default=[],
        metavar="NAME",
        help="a name clients use for this station (DNS name, proxy address) besides the "
        "bound addresses and localhost; requests naming any other host are refused "
        "(repeatable)",
    )
    parser.add_argument(
        "--allowed-origin",
        action="append",
        default=None,
        help="browser origin allowed to open the display socket (repeatable; default: own)",
    )
    parser.add_argument("--demo-agent", action="store_true", help="start a headless agent too")
    parser.add_argument(
        "--cycle",
        action="store_true",
        help="cycle demo markers on any display (implied by --demo-agent)",
    )
    parser.add_argument("--changes", type=int, default=0, help="stop after N changes (0: never)")
    parser.add_argument("--interval-s", type=float, default=0.5, help="time between changes")
    parser.add_argument("--agent-refresh-hz", type=float, default=60.0)
    parser.add_argument(
        "--agent-clock-offset-s",
        type=float,
        default=0.25,
        help="the demo agent's clock runs this far ahead; the station should measure it",
    )
    parser.add_argument("--no-qr", action="store_true", help="do not print the QR code")
    try:
        from dynmarker.transports.tls import add_tls_arguments
    except ModuleNotFoundError:
        return
    add_tls_arguments(parser)


def run(args: argparse.Namespace) -> int:
    token = None if args.no_token else (args.token or make_token())
    try:
        warning = check_bind(args.host, token, args.allow_insecure_bind)
    except ValueError as exc:
        print(f"dynmarker-station serve: error: {exc}", file=sys.stderr)
        return 2
    if warning:
        print(warning, file=sys.stderr)
    try:
        return asyncio.run(_serve(args, token))
    except OSError as exc:
        print(
            f"dynmarker-station serve: error: cannot listen on {args.host}:{args.port}: {exc}",
            file=sys.stderr,
        )
        return 1


async def _serve(args: argparse.Namespace, token: str | None) -> int:
    ssl_context = None
    if getattr(args, "tls", "off") != "off" or getattr(args, "cert", None):
        from dynmarker.transports.tls import ssl_context_from_args

        ssl_context = ssl_context_from_args(args, args.host)
    hub = DisplayHub()
    app = make_app(
        hub,
        token=token,
        operator_token=getattr(args, "operator_token", None),
        allowed_origins=args.allowed_origin,
        public_hosts=getattr(args, "public_host", []),
    )
    runner, port = await start_server(app, args.host, args.port, ssl_context=ssl_context)
    # SIGTERM (systemd, docker stop, kill) must run the cleanup below like Ctrl-C does,
    # or the demo agent outlives the station.
    main_task = asyncio.current_task()
    loop = asyncio.get_running_loop()
    stopped_by: list[int] = []

    def stop(signum: int) -> None:
        stopped_by.append(signum)
        if main_task is not None:
            main_task.cancel()

    for signum in (signal.SIGTERM, signal.SIGINT):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(signum, stop, signum)
    tls = ssl_context is not None
    ws_url = display_ws_url(args.host, port, token, tls=tls)
    _announce(app, args, port, token, tls, ws_url)
    events = asyncio.create_task(_print_events(hub))
    agent = None
    try:
        if args.demo_agent:
            agent_url = display_ws_url(
                "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host, port, token, tls=tls
            )
            agent = await _start_agent(args, agent_url, _ca_file(args) if tls else None)
        if args.demo_agent or args.cycle:
            await _cycle(hub, args)
        else:
            await asyncio.Event().wait()  # serve until interrupted
    except asyncio.CancelledError:
        if not stopped_by:
            raise
    finally:
        events.cancel()
        if agent is not None and agent.returncode is None:
            agent.terminate()
            try:
                await asyncio.wait_for(asyncio.shield(agent.wait()), 5.0)
            except (TimeoutError, asyncio.CancelledError):
                agent.kill()
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(agent.wait(), 5.0)
        await runner.cleanup()
        for signum in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.remove_signal_handler(signum)
    if stopped_by:
        print(f"station: stopped by signal {stopped_by[0]}, demo agent stopped", flush=True)
    return 0


def _announce(app, args, port: int, token: str | None, tls: bool, ws_url: str) -> None:
    print(f"station: serving on {'https' if tls else 'http'}://{args.host}:{port}")
    print(f"station: headless displays connect with  dynmarker-display --url '{ws_url}'")
    try:
        from dynmarker.transports.qr import print_display_url
        from dynmarker.transports.tls import display_urls
        from dynmarker.transports.web_routes import WEB_CONFIG_KEY, set_display_url
    except ModuleNotFoundError:
        return
    if WEB_CONFIG_KEY not in app:
        return
    query = f"?token={token}" if token else ""
    urls = [u + query for u in display_urls(args.host, port, tls)]
    if args.host in ("127.0.0.1", "localhost", "::1"):
        urls = [u for u in urls if "127.0.0.1" in u or "localhost" in u] or urls
    set_display_url(app, urls[0])
    print_display_url(urls[0], qr=not args.no_qr)
    from dynmarker.transports.web_routes import operator_url

    base = urls[0].split("/display", 1)[0]
    print(f"station: operator page (camera, detections): {operator_url(app, base)}", flush=True)


def _ca_file(args: argparse.Namespace) -> str:
    """The certificate the demo agent must trust: the given one, or --tls auto's."""
    if getattr(args, "cert", None):
        return str(args.cert)
    from dynmarker.transports.tls import DEFAULT_CACHE_DIR

    return str(DEFAULT_CACHE_DIR / "station.crt")


async def _start_agent(
    args: argparse.Namespace, url: str, ca_file: str | None
) -> asyncio.subprocess.Process:
    cmd = [
        sys.executable, "-m", "dynmarker.transports.display_agent_cli",
        "--url", url, "--display-id", "demo-agent",
        "--refresh-hz", str(args.agent_refresh_hz),
        "--clock-offset-s", str(args.agent_clock_offset_s),
    ]  # fmt: skip
    if ca_file is not None:
        cmd += ["--ca-file", ca_file]
    proc = await asyncio.create_subprocess_exec(*cmd)
    print(
        f"station: started headless agent (pid {proc.pid}), clock "
        f"{args.agent_clock_offset_s * 1000:+.1f} ms ahead"
    )
    return proc


def _fitting_demo_specs(info) -> list[int]:
    """Indices of the demo specs that fit ``info``'s screen (the controlling display's)."""
    out = []
    for k, spec in enumerate(DEMO_SPECS):
        try:
            check_fits(spec, info.screen)
        except ValueError:
            continue
        out.append(k)
    return out


def _controlling(hub: DisplayHub):
    return next((d for d in hub.displays() if d.controlling), None)


async def _wait_for_fitting_display(hub: DisplayHub, said: set) -> None:
    """Wait (without spinning) until the controlling display can show a demo marker.

    Says so once per screen: a display too small for every demo marker is told
    about once, not once per attempt (issue 19: 4.4 million lines in 30 s).
    """

    def ready():
        info = _controlling(hub)
        return info if info is not None and _fitting_demo_specs(info) else None

    info = _controlling(hub)
    if info is not None and not _fitting_demo_specs(info):
        key = (info.display_id, info.screen)
        if key not in said:
            said.add(key)
            w_mm, h_mm = info.screen.size_mm
            print(
                f"station: no demo marker fits display {info.display_id}'s screen "
                f"({info.screen.width_px}x{info.screen.height_px} px, {w_mm:.1f} x {h_mm:.1f} mm);"
                " waiting for a display with a larger screen",
                flush=True,
            )
    await hub.wait_until(ready, timeout_s=math.inf, what="a display a demo marker fits")


async def _cycle(hub: DisplayHub, args: argparse.Namespace) -> None:
    info = await hub.wait_for_display(timeout_s=30.0)
    print(
        f"station: display {info.display_id} ({info.agent}, {info.screen.width_px}x"
        f"{info.screen.height_px} px) connected"
    )
    said: set = set()  # (display id, screen) already told that nothing fits
    k = 0
    while args.changes == 0 or k < args.changes:
        info = _controlling(hub)
        if info is None or not _fitting_demo_specs(info):
            await _wait_for_fitting_display(hub, said)
            continue
        fitting = _fitting_demo_specs(info)
        spec = DEMO_SPECS[fitting[k % len(fitting)]]
        try:
            config_id = hub.show(spec)
        except ValueError as exc:  # the screen changed between the check and the show
            print(f"station: not shown: {exc}", flush=True)
            await asyncio.sleep(args.interval_s)
            continue
        try:
            rec = await hub.wait_displayed(config_id, timeout_s=10.0)
            print(format_change(rec))
        except ShowRejectedError as exc:  # the display refused it (spec_does_not_fit): next one
            print(f"station: config {config_id} refused by the display: {exc}", flush=True)
        except TimeoutError:
            print(
                f"station: config {config_id} not displayed within 10 s (is a display connected?)"
            )
            await hub.wait_for_display(timeout_s=3600.0)
        k += 1
        await asyncio.sleep(args.interval_s)


def format_change(rec: ChangeRecord) -> str:
    """One line per marker change: which config, and its measured delays."""
    spec = rec.spec
    what = spec.kind if not isinstance(spec, ArucoBoard) else f"aruco {spec.cols}x{spec.rows}"
    return (
        f"config {rec.config_id:4d}  {what:<12}  d_ms {rec.d_ms_s * 1000:7.2f} ms  "
        f"d_mu {rec.d_mu_s * 1000:7.2f} ms  clock offset {rec.clock_offset_s * 1000:+9.3f} ms "
        f"(rtt {rec.clock_rtt_s * 1000:.2f} ms)  retransmits {rec.retransmits}"
    )


async def _print_events(hub: DisplayHub) -> None:
    q = hub.subscribe()
    while True:
        ev = await q.get()
        inner = ev.event
        if isinstance(inner, DisplayDisconnected):
            print(f"station: display {inner.display_id or '(no hello)'} disconnected")
        elif isinstance(inner, ErrorReceived | ProtocolViolation):
            kind = "reports" if isinstance(inner, ErrorReceived) else "sent bad input"
            print(f"station: display {ev.display_id or '?'} {kind}: {inner.code}: {inner.message}")
