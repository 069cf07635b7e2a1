"""Command-line entry points. Each subcommand lives in its own module that
provides ``add_arguments(parser)`` and ``run(args) -> int``; this file only
dispatches, so the modules stay independent."""

from __future__ import annotations

import argparse
import importlib
import sys

STATION_COMMANDS = {
    "serve": ("dynmarker.station.serve", "serve displays and print each marker change"),
    "sim": ("dynmarker.station.sim_cli", "simulated landing, no hardware"),
    "demo": (
        "dynmarker.station.demo",
        "the demo: a landing only the dynamic marker makes, beside the static markers",
    ),
    "run": ("dynmarker.station.run", "real camera, display and vehicle"),
    "print-marker": (
        "dynmarker.station.print_marker",
        "the static marker (or any spec) as PDF, SVG and PNG at true size",
    ),
}


def _dispatch(prog: str, description: str, commands: dict, argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = {}
    for name, (module_name, help_text) in commands.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # not built yet
        modules[name] = module
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def station_main(argv: list[str] | None = None) -> int:
    return _dispatch("dynmarker-station", "dynmarker ground station", STATION_COMMANDS, argv)


def display_main(argv: list[str] | None = None) -> int:
    from dynmarker.transports import display_agent_cli

    parser = argparse.ArgumentParser(
        prog="dynmarker-display", description="headless dynmarker display agent"
    )
    display_agent_cli.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return int(display_agent_cli.run(args) or 0)
    except KeyboardInterrupt:
        return 130
