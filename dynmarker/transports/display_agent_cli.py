"""``dynmarker-display``: run the headless display agent from the command line."""

from __future__ import annotations

import argparse
import asyncio
import logging
import re
import ssl
import sys

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.transports.display_agent import AgentFatalError, DisplayAgent


def _screen(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)[xX](\d+)", text.strip())
    if not m:
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT in pixels, e.g. 1280x720; got {text!r}"
        )
    return int(m.group(1)), int(m.group(2))


def _truth_addr(text: str | None) -> tuple[str, int] | None:
    if text is None:
        return None
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--truth-udp: expected HOST:PORT, got {text!r}")
    return host, int(port)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--url",
        required=True,
        help="the station's display socket, ws://HOST:PORT/ws/display?token=TOKEN "
        "(the station prints it)",
    )
    parser.add_argument("--display-id", default="headless-1", help="this display's id")
    parser.add_argument("--screen", type=_screen, default=(1280, 720), help="WxH px (1280x720)")
    parser.add_argument("--ppmm", type=float, default=4.0, help="pixels per millimetre (4.0)")
    parser.add_argument(
        "--refresh-hz", type=float, default=60.0, help="refresh rate; 0 presents at once (60)"
    )
    parser.add_argument("--dump-dir", help="write every displayed frame here as PNG")
    parser.add_argument(
        "--clock-offset-s",
        type=float,
        default=0.0,
        help="run the agent's clock ahead of the system's by this (tests clock sync)",
    )
    parser.add_argument(
        "--no-reconnect", action="store_true", help="exit when the connection ends or fails"
    )
    parser.add_argument(
        "--max-retries", type=int, default=None, help="give up after this many failed attempts"
    )
    parser.add_argument(
        "--ca-file", help="PEM certificate to trust for wss:// (e.g. the station's self-signed one)"
    )
    parser.add_argument(
        "--truth-udp",
        metavar="HOST:PORT",
        help="simulator only: also send each true presentation instant to this local UDP port",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log every displayed frame")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="dynmarker-display: %(message)s",
        stream=sys.stderr,
    )
    try:
        ssl_context = None
        if args.ca_file:
            try:
                ssl_context = ssl.create_default_context(cafile=args.ca_file)
            except (OSError, ssl.SSLError) as exc:
                raise ValueError(f"cannot load --ca-file {args.ca_file}: {exc}") from None
        screen = ScreenGeometry(
            width_px=args.screen[0], height_px=args.screen[1], px_per_mm=args.ppmm
        )
        agent = DisplayAgent(
            args.url,
            display_id=args.display_id,
            screen=screen,
            refresh_hz=args.refresh_hz,
            dump_dir=args.dump_dir,
            clock_offset_s=args.clock_offset_s,
            reconnect=not args.no_reconnect,
            max_retries=args.max_retries,
            ssl_context=ssl_context,
            truth_addr=_truth_addr(args.truth_udp),
        )
    except ValueError as exc:
        print(f"dynmarker-display: error: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(agent.run())
    except AgentFatalError as exc:
        print(f"dynmarker-display: error: {exc}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dynmarker-display", description=__doc__)
    add_arguments(parser)
    try:
        return run(parser.parse_args(argv))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
