"""The two command lines: dynmarker-station serve and dynmarker-display."""

import argparse
import asyncio
import socket
import subprocess
import sys

import pytest

from dynmarker.station import serve as station_serve
from dynmarker.transports import display_agent_cli


def parse(module, argv):
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    return parser.parse_args(argv)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_refuses_open_bind_without_token(capsys):
    rc = station_serve.run(parse(station_serve, ["--host", "0.0.0.0", "--no-token"]))
    assert rc == 2
    assert "--allow-insecure-bind" in capsys.readouterr().err


def test_serve_with_demo_agent_prints_each_change_with_delays():
    out = subprocess.run(
        [sys.executable, "-c", "from dynmarker.station.cli import station_main; station_main()",
         "serve", "--port", "0", "--demo-agent", "--changes", "3", "--interval-s", "0",
         "--agent-refresh-hz", "0", "--agent-clock-offset-s", "0.0874", "--no-qr"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("config")]
    assert len(lines) == 3
    for ln in lines:
        assert "d_ms" in ln and "d_mu" in ln
        offset_ms = float(ln.split("clock offset")[1].split("ms")[0])
        rtt_ms = float(ln.split("(rtt")[1].split("ms")[0])
        # The estimate's guaranteed error bound is half the round trip it came from.
        assert abs(offset_ms - 87.4) <= rtt_ms / 2 + 0.01


def agent_cli(argv):
    return display_agent_cli.run(parse(display_agent_cli, argv))


def test_agent_cli_wrong_url(capsys):
    assert agent_cli(["--url", "http//nonsense"]) == 1
    err = capsys.readouterr().err
    assert "wrong URL" in err and "ws://HOST:PORT/ws/display" in err


def test_agent_cli_refused_connection(capsys, caplog):
    port = free_port()
    assert agent_cli(["--url", f"ws://127.0.0.1:{port}/ws/display", "--max-retries", "1"]) == 1
    err = capsys.readouterr().err
    assert "cannot connect" in err and "connection refused (is the station running?)" in err
    assert "retrying in 0.1 s" in caplog.text  # one retry before giving up


def test_agent_cli_bad_screen_argument(capsys):
    with pytest.raises(SystemExit):
        parse(display_agent_cli, ["--url", "ws://x", "--screen", "big"])
    assert "WIDTHxHEIGHT" in capsys.readouterr().err
    assert agent_cli(["--url", "ws://x", "--screen", "8x8"]) == 2


async def test_agent_cli_wrong_path_says_http_status(make_station):
    station = await make_station()
    url = f"ws://127.0.0.1:{station.port}/nope"
    # Not subprocess.run: the station serves on this test's event loop.
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "dynmarker.transports.display_agent_cli", "--url", url,
        stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    _, err = await asyncio.wait_for(proc.communicate(), 30)
    assert proc.returncode == 1
    assert "HTTP 404" in err.decode() and "/ws/display" in err.decode()


def test_serve_says_so_when_the_port_is_taken(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = station_serve.run(parse(station_serve, ["--port", str(port), "--no-qr"]))
    assert rc == 1
    assert f"cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err


def test_sigterm_to_serve_stops_the_demo_agent():
    """Issue 15 item 11: SIGTERM (docker stop, systemd) must not leave the agent running."""
    import os
    import re
    import signal
    import time

    proc = subprocess.Popen(
        [sys.executable, "-c", "from dynmarker.station.cli import station_main; station_main()",
         "serve", "--port", "0", "--demo-agent", "--interval-s", "0.1", "--no-qr"],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    agent_pid = None
    try:
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            m = re.search(r"started headless agent \(pid (\d+)\)", line)
            if m:
                agent_pid = int(m.group(1))
            if line.startswith("config"):
                break  # the agent is connected and showing
        assert agent_pid is not None
        os.kill(agent_pid, 0)  # running
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=15) == 0
        assert "stopped by signal 15" in proc.stdout.read()
        time.sleep(0.2)
        with pytest.raises(ProcessLookupError):
            os.kill(agent_pid, 0)
    finally:
        if proc.poll() is None:
            proc.kill()
        if agent_pid is not None:
            with __import__("contextlib").suppress(ProcessLookupError):
                os.kill(agent_pid, signal.SIGKILL)
