"""``sim --display web --token T``: an external agent (docker-compose's display service)
connects with the token from the printed URL; a wrong token is refused."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

from dynmarker.markers.screen_presets import screen_preset
from dynmarker.sim.scenarios import scenario

TOKEN = "compose-t0ken_1"


def agent(url: str, *extra: str) -> subprocess.Popen:
    g = screen_preset(scenario("default").screen).geometry()
    cmd = [
        sys.executable,
        "-c",
        "import sys; from dynmarker.station.cli import display_main; sys.exit(display_main())",
        "--url",
        url,
        "--screen",
        f"{g.width_px}x{g.height_px}",
        "--ppmm",
        repr(g.px_per_mm),
        *extra,
    ]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def test_external_agent_with_the_token_lands_and_a_wrong_token_is_refused(tmp_path):
    out = tmp_path / "run"
    sim = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from dynmarker.station.cli import station_main; sys.exit(station_main())",
            "sim",
            "--display",
            "web",
            "--token",
            TOKEN,
            "--no-qr",
            "--start-height-m",
            "1.1",
            "--start-offset-m",
            "0.25",
            "--camera",
            "320x240",
            "--max-time-s",
            "30",
            "--out",
            str(out),
            "--json",
            "--no-plot",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    procs = [sim]
    try:
        lines = []
        deadline = time.monotonic() + 30
        url = None
        while url is None and time.monotonic() < deadline:
            line = sim.stderr.readline()
            assert line, f"sim exited early: {''.join(lines)}"
            lines.append(line)
            m = re.search(r"dynmarker-display --url '([^']+)'", line)
            url = m.group(1) if m else None
        printed = "".join(lines)
        assert url is not None, printed
        assert f"token={TOKEN}" in url
        assert re.search(rf"display: open http://127\.0\.0\.1:\d+/display\?token={TOKEN}", printed)
        wrong = agent(url.replace(TOKEN, "not-the-token"), "--no-reconnect")
        procs.append(wrong)
        assert wrong.wait(timeout=30) != 0
        assert "token" in wrong.stderr.read().lower()
        good = agent(url)
        procs.append(good)
        stdout, stderr = sim.communicate(timeout=90)
        assert sim.returncode == 0, stderr[-2000:]
        s = json.loads(stdout)
        assert s["display"] == "web" and s["landed"]
        assert s["unsafe_descents"] == 0 and s["wrong_model_poses"] == 0
        assert s["display_connections"] == 1
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)
