"""``dynmarker-station serve --cycle`` with a display too small for every demo marker.

Issue 19: the cycle used to ``continue`` without awaiting when no demo marker
fitted, printing millions of "skipping" lines at full CPU and never serving
the socket again. It must say so once, wait, and resume when a display whose
screen fits connects. Real processes: the station and two headless agents.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time

SERVE = "from dynmarker.station.cli import station_main; station_main()"


class Lines:
    """The station's stdout, read on a thread so the test never blocks on a pipe."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self.n_bytes = 0
        self._t = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._t.start()

    def _read(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.n_bytes += len(line)
            if len(self.lines) < 10_000:
                self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for ln in list(self.lines):
                m = re.search(pattern, ln)
                if m:
                    return m
            time.sleep(0.05)
        raise AssertionError(f"no line matching {pattern!r} in {self.lines[-20:]}")


def agent(url: str, screen: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "dynmarker.transports.display_agent_cli", "--url", url,
           "--screen", screen, "--ppmm", "4", "--refresh-hz", "0",
           "--display-id", "pad"]  # fmt: skip
    return subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ)
    )


def test_cycle_waits_once_when_nothing_fits_then_resumes_on_a_larger_screen():
    station = subprocess.Popen(
        [
            sys.executable,
            "-c",
            SERVE,
            "serve",
            "--port",
            "0",
            "--cycle",
            "--no-qr",
            "--interval-s",
            "0",
        ],  # fmt: skip
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    out = Lines(station)
    agents = []
    try:
        url = out.wait_for(r"dynmarker-display --url '([^']+)'", 20).group(1)
        # 64 x 48 px at 4 px/mm: 16 x 12 mm, smaller than every demo marker.
        agents.append(agent(url, "64x48"))
        out.wait_for(r"no demo marker fits display pad", 20)
        time.sleep(2.0)  # the old loop printed ~150 000 lines per second here
        says = [ln for ln in out.lines if "no demo marker fits" in ln or "skipping" in ln]
        assert len(says) == 1, says[:5]
        assert out.n_bytes < 5_000, f"{out.n_bytes} bytes of output while waiting"
        assert not any(ln.startswith("config") for ln in out.lines)
        # The same display comes back with a large screen: the demo resumes on it.
        agents[0].terminate()
        agents[0].wait(10)
        agents.append(agent(url, "1280x720"))
        out.wait_for(r"^config\s+\d+\s+whycon", 20)
        out.wait_for(r"^config\s+\d+\s+aruco", 20)
        assert len([ln for ln in out.lines if "no demo marker fits" in ln]) == 1
    finally:
        for p in agents:
            p.terminate()
        station.terminate()
        for p in [*agents, station]:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
