"""docker-compose.yml, Dockerfile and .dockerignore, checked without a Docker engine:
every service runs a real entry point whose options parse with the real parsers, and
ports, URLs, variables and healthchecks agree with each other."""

from __future__ import annotations

import argparse
import importlib
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from urllib.parse import urlparse

import pytest
import yaml

from dynmarker.station.cli import STATION_COMMANDS
from dynmarker.transports.server import DISPLAY_WS_PATH

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SERVICES = COMPOSE["services"]
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
VAR = re.compile(r"\$\{(\w+)(?::?-([^}]*))?\}")


def substitute(text: str) -> str:
    """Compose interpolation with the defaults only (what `docker compose up` uses bare)."""

    def repl(m: re.Match) -> str:
        if m.group(2) is None:
            raise AssertionError(f"${{{m.group(1)}}} has no default: {text!r}")
        return m.group(2)

    return VAR.sub(repl, str(text))


def command_of(name: str) -> list[str]:
    cmd = SERVICES[name]["command"]
    assert isinstance(cmd, list), f"{name}: use the exec (list) form for command"
    return [substitute(a) for a in cmd]


def parser_for(argv: list[str]) -> tuple[argparse.ArgumentParser, list[str]]:
    """The real argparse parser of the entry point and subcommand that argv starts with."""
    exe = argv[0]
    assert exe in SCRIPTS, f"{exe} is not an entry point of the package ({', '.join(SCRIPTS)})"
    parser = argparse.ArgumentParser(prog=exe, exit_on_error=False)
    if exe == "dynmarker-station":
        sub = argv[1]
        assert sub in STATION_COMMANDS, f"unknown station subcommand {sub!r}"
        module = importlib.import_module(STATION_COMMANDS[sub][0])
        rest = argv[2:]
    elif exe == "dynmarker-display":
        module = importlib.import_module("dynmarker.transports.display_agent_cli")
        rest = argv[1:]
    else:
        pytest.fail(f"no parser known for {exe}")
    module.add_arguments(parser)
    return parser, rest


def option(argv: list[str], name: str) -> str:
    i = argv.index(name)
    return argv[i + 1]


def port_maps(name: str) -> list[tuple[int, int, str]]:
    out = []
    for p in SERVICES[name].get("ports", []):
        spec, _, proto = substitute(p).partition("/")
        host, container = spec.rsplit(":", 1)
        out.append((int(host.rsplit(":", 1)[-1]), int(container), proto or "tcp"))
    return out


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_every_command_parses_with_the_real_parser(name):
    argv = command_of(name)
    parser, rest = parser_for(argv)
    try:
        args = parser.parse_args(rest)
    except (argparse.ArgumentError, SystemExit) as exc:
        pytest.fail(f"{name}: {' '.join(argv)!r} does not parse: {exc}")
    assert args is not None


@pytest.mark.parametrize("exe", sorted({command_of(n)[0] for n in SERVICES}))
def test_entry_points_answer_help(exe):
    script = Path(sys.executable).with_name(exe)
    assert script.exists(), f"{exe} is not installed next to {sys.executable}"
    subs = sorted({command_of(n)[1] for n in SERVICES if command_of(n)[0] == exe})
    for sub in subs if exe == "dynmarker-station" else [None]:
        argv = [str(script), *([sub] if sub else []), "--help"]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        assert "usage:" in done.stdout


def test_ports_healthchecks_and_urls_agree():
    stations = {}
    for name, svc in SERVICES.items():
        assert "healthcheck" in svc, f"{name} has no healthcheck"
        argv = command_of(name)
        if "--port" not in argv:
            continue
        port = int(option(argv, "--port"))
        stations[name] = port
        assert option(argv, "--host") == "0.0.0.0", f"{name} must listen beyond loopback"
        tcp = [c for _, c, proto in port_maps(name) if proto == "tcp"]
        assert port in tcp, f"{name}: --port {port} is not published ({tcp})"
        assert int(substitute(svc["environment"]["DYNMARKER_PORT"])) == port
        health = " ".join(svc["healthcheck"]["test"])
        assert f"127.0.0.1:{port}/" in health, f"{name}: healthcheck probes another port"
    assert {"station", "station-camera"} <= set(stations)
    # The headless agent connects to a station service, on its port, at the socket path.
    agent = command_of("display")
    url = urlparse(option(agent, "--url"))
    assert url.scheme == "ws" and url.path == DISPLAY_WS_PATH
    assert url.hostname in stations, f"the agent connects to {url.hostname}, not a station"
    assert url.port == stations[url.hostname]
    assert SERVICES["display"]["depends_on"][url.hostname]["condition"] == "service_healthy"
    assert set(SERVICES["display"]["profiles"]) <= set(SERVICES[url.hostname]["profiles"])
    health = " ".join(SERVICES["display"]["healthcheck"]["test"])
    assert f"{url.hostname}:{url.port}/" in health
    # No two services fight over a host port, whichever profiles are active.
    host_ports = [(h, proto) for n in SERVICES for h, _, proto in port_maps(n)]
    assert len(host_ports) == len(set(host_ports)), host_ports
    # MAVLink's UDP port is published where a mavlink:udpin connection would listen.
    assert (14550, 14550, "udp") in port_maps("station-camera")


def test_variables_have_defaults_and_match_the_cli():
    raw = (ROOT / "docker-compose.yml").read_text()
    matches = list(VAR.finditer(raw))
    assert matches, "configuration by environment: the compose file uses no variables"
    for m in matches:
        # A default everywhere: compose interpolates every service, profiles or not.
        assert m.group(2) is not None, f"${{{m.group(1)}}} has no default"
    cam = command_of("station-camera")
    assert option(cam, "--camera") == "0"
    assert option(cam, "--vehicle") == "none", "the default must not talk to a vehicle"
    assert "--control" not in cam, "control must be asked for explicitly, not by default"
    assert option(cam, "--calibration").startswith("/config/")
    assert option(cam, "--video-latency-ms") == "auto"
    mounts = [v.split(":")[1] for v in SERVICES["station-camera"]["volumes"]]
    assert "/config" in mounts and "/app/runs" in mounts
    # Relative run folders resolve under the image's WORKDIR, where ./runs is mounted.
    workdir = re.findall(r"^WORKDIR (\S+)", (ROOT / "Dockerfile").read_text(), re.M)[-1]
    assert f"{workdir}/runs" in mounts
    assert option(cam, "--record").startswith("runs/")
    assert option(command_of("display"), "--dump-dir").startswith("runs/")
    assert all(
        f"{workdir}/runs" in [v.split(":")[1] for v in svc["volumes"]] for svc in SERVICES.values()
    )
    # Station and agent share one token variable; unset, it is empty: the station then
    # makes a random token (and refuses the agent), never a well-known default.
    raw_cam = SERVICES["station-camera"]["command"]
    raw_token = raw_cam[raw_cam.index("--token") + 1]
    assert raw_token == "${DYNMARKER_TOKEN:-}"
    raw_url = SERVICES["display"]["command"][SERVICES["display"]["command"].index("--url") + 1]
    assert raw_url.endswith("?token=" + raw_token)
    assert option(command_of("display"), "--screen") == "2048x1536"
    # The URL printed for the tablet names the published host port, not the container's.
    public = option(cam, "--public-address")
    assert int(public.rsplit(":", 1)[1]) in [
        h
        for h, c, p in port_maps("station-camera")
        if c == int(option(cam, "--port")) and p == "tcp"
    ]


def test_dockerfile_and_dockerignore():
    docker = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim\b", docker, re.M)
    exposed = {int(p) for p in re.findall(r"^EXPOSE (\d+)", docker, re.M)}
    assert set(stations_ports()) <= exposed
    assert "HEALTHCHECK" in docker and re.search(r"^USER (?!root)\w+", docker, re.M)
    ignored = {
        line.strip()
        for line in (ROOT / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    assert {".git", ".venv"} <= ignored
    for src in re.findall(r"^COPY (.+) \S+$", docker, re.M):
        for part in src.split():
            assert (ROOT / part).exists(), f"Dockerfile copies {part}, which does not exist"
            assert part not in ignored, f"{part} is copied but .dockerignore drops it"
    for name in SERVICES:
        assert SERVICES[name]["build"] == "." and SERVICES[name]["image"] == "dynmarker:local"


def stations_ports() -> list[int]:
    return [int(option(command_of(n), "--port")) for n in SERVICES if "--port" in command_of(n)]
