"""A real-time landing over real WebSockets with a real headless display agent process."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dynmarker.station.runlog import read_log


def test_realtime_landing_with_the_headless_agent(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-c",
        "import sys; from dynmarker.station.cli import station_main; sys.exit(station_main())",
        "sim",
        "--mode",
        "realtime",
        "--start-height-m",
        "1.1",
        "--start-offset-m",
        "0.25",
        "--start-yaw-deg",
        "20",
        "--max-time-s",
        "30",
        "--out",
        str(out),
        "--json",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads(proc.stdout)
    assert s["mode"] == "realtime" and s["display"] == "headless"
    assert s["landed"]
    assert s["final_error_m"] < 0.08
    assert s["yaw_error_deg"] < 5.0
    assert s["wrong_model_poses"] == 0
    assert s["marker_changes"] >= 2  # the agent displayed and acked WhyCon, then ArUco
    # Every change was timed by the real display: tb between t0 and tc.
    changes = [r for r in read_log(out) if r["type"] == "change"]
    assert len(changes) == s["marker_changes"]
    for c in changes:
        assert c["t0_s"] <= c["tb_s"] + 0.002 and c["tb_s"] <= c["tc_s"] + 0.002
    # Ground truth came from the agent's sim-only truth channel, not from its acks: the
    # true presentation instants differ from the station's clock-synced tb (issue 12).
    assert s["ground_truth"] == "agent truth channel"
    assert s["truth_records"] >= s["marker_changes"]
    diffs = [abs(c["tb_true_s"] - c["tb_s"]) for c in changes]
    assert all(d < 0.03 for d in diffs)
    assert max(diffs) > 1e-6
    assert (out / "landing.png").stat().st_size > 10_000
    # The summary's delay statistics are those of the per-change records (issue 19: the
    # first change's t0 was on the time origin from before the display connected).
    delays = s["delays_ms"]
    for key in ("d_ms", "d_mu"):
        per_change = [1000 * c[f"{key}_s"] for c in changes]
        assert delays[f"{key}_mean"] == pytest.approx(np.mean(per_change), abs=0.011), key
        assert delays[f"{key}_max"] == pytest.approx(max(per_change), abs=0.011), key
    shows = {r["config_id"]: r for r in read_log(out) if r["type"] == "show"}
    for c in changes:
        # The pipeline's send instant and the session's t0 are one call apart.
        assert shows[c["config_id"]]["t_s"] == pytest.approx(c["t0_s"], abs=0.005)
