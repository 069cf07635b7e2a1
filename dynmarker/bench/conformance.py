"""``dynmarker-bench conformance``: check a display, or a station, against PROTOCOL.md.

Against a display (the kit plays the station)::

    dynmarker-bench conformance --url ws://127.0.0.1:0/ws/display \\
        [--display-cmd "dynmarker-display --url {url} --no-reconnect"]

The kit listens at ``--url`` (port 0: any free port; it prints the URL to give
the display, and the page URL for a browser), waits for one display to
connect, runs every check and prints the JSON report. ``--display-cmd`` starts
the display under test itself (``{url}`` and ``{page_url}`` are substituted).

Against a station (the kit plays a display)::

    dynmarker-bench conformance --station-url 'ws://HOST:PORT/ws/display?token=...'

The station must be cycling markers (e.g. ``dynmarker-station serve --cycle``)
for the show checks. Exit code 0 only when every check passed.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import shlex
import sys
from urllib.parse import urlparse

from dynmarker.bench.conformance_report import Report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    side = parser.add_mutually_exclusive_group(required=True)
    side.add_argument(
        "--url",
        help="check a display: listen here (ws://HOST:PORT/ws/display, port 0 = any) "
        "and play the station",
    )
    side.add_argument(
        "--station-url",
        help="check a station: connect here (its display socket, with ?token=) and play a display",
    )
    parser.add_argument(
        "--display-cmd",
        help="with --url: start the display under test ({url}, {page_url} substituted)",
    )
    parser.add_argument(
        "--connect-timeout-s", type=float, default=60.0, help="wait this long for the display"
    )
    parser.add_argument("--json", action="store_true", help="only the JSON report on stdout")


def _listen_address(url: str) -> tuple[str, int]:
    u = urlparse(url)
    if u.scheme != "ws" or not u.hostname:
        raise ValueError(f"--url must be ws://HOST:PORT/ws/display, got {url!r}")
    if u.path not in ("", "/", "/ws/display"):
        raise ValueError(f"--url path must be /ws/display, got {u.path!r}")
    return u.hostname, u.port or 0


async def _check_display(args: argparse.Namespace) -> Report:
    from dynmarker.bench.conformance_display import KitServer, run_display_kit

    host, port = _listen_address(args.url)
    server = await KitServer(host, port).start()
    proc = None
    try:
        print(f"conformance: displays connect to {server.url}", file=sys.stderr, flush=True)
        print(f"conformance: a browser opens {server.page_url}", file=sys.stderr, flush=True)
        if args.display_cmd:
            cmd = args.display_cmd.format(url=server.url, page_url=server.page_url)
            proc = await asyncio.create_subprocess_exec(
                *shlex.split(cmd), stdout=asyncio.subprocess.DEVNULL
            )
        return await run_display_kit(server, args.connect_timeout_s)
    finally:
        if proc is not None and proc.returncode is None:
            proc.terminate()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(proc.wait(), 5.0)
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        await server.stop()


async def _check_station(args: argparse.Namespace) -> Report:
    from dynmarker.bench.conformance_station import run_station_kit

    return await run_station_kit(args.station_url)


def run(args: argparse.Namespace) -> int:
    try:
        if args.url is not None:
            _listen_address(args.url)
            report = asyncio.run(_check_display(args))
        else:
            if not args.station_url.startswith(("ws://", "wss://")):
                raise ValueError(
                    f"--station-url must be ws://... or wss://..., got {args.station_url!r}"
                )
            report = asyncio.run(_check_station(args))
    except (ValueError, OSError) as exc:
        print(f"dynmarker-bench conformance: error: {exc}", file=sys.stderr)
        return 2
    print(report.to_json())
    if not args.json:
        failed = report.failed()
        summary = f"{report.n_passed}/{len(report.checks)} checks passed"
        print(summary + (f"; failed: {', '.join(failed)}" if failed else ""), file=sys.stderr)
    return 0 if report.ok else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dynmarker-bench conformance", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
