"""The hardware path in the loop, end to end on 127.0.0.1: ``dynmarker-station sim
--vehicle-link mavlink`` runs the simulated vehicle as its own process (MAVLink like
PX4, MJPEG camera, the headless display agent) and the unmodified ``run`` as another,
over real sockets; the vehicle's own truth says where it touched down."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from dynmarker.hil.autopilot_link import AutopilotLink

STATION = [
    sys.executable,
    "-c",
    "import sys; from dynmarker.station.cli import station_main; sys.exit(station_main())",
]


def test_px4_precision_landing_through_the_run_path(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [*STATION, "sim", "--vehicle-link", "mavlink", "--autopilot", "px4", "--json"]
        + ["--out", str(out), "--max-time-s", "60"],
        capture_output=True,
        text=True,
        timeout=150,
    )
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 0, (s, (out / "station.stderr.txt").read_text()[-2000:])
    assert s["landed"] and s["problems"] == []
    assert s["final_error_cm"] < 5.0
    mv = s["mavlink"]
    # The vehicle heard the station: LANDING_TARGET (PX4: LOCAL_NED, all used),
    # its heartbeats, its answers to our TIMESYNC, SET_MESSAGE_INTERVAL for telemetry.
    got, sent = mv["vehicle_received"], mv["vehicle_sent"]
    assert got["LANDING_TARGET"] > 0 and got["HEARTBEAT"] > 0 and got["TIMESYNC"] > 0
    assert got.get("COMMAND_LONG", 0) >= 2
    assert got["LANDING_TARGET"] == mv["station_landing_targets_sent"]
    assert s["world"]["precland"]["targets_used"] == got["LANDING_TARGET"]
    assert s["world"]["precland"]["targets_rejected"] == 0
    assert sent["ATTITUDE"] > 0 and sent["LOCAL_POSITION_NED"] > 0 and sent["HEARTBEAT"] > 0
    assert mv["station_autopilot_heartbeats_heard"] > 0
    assert mv["timesync_rtt_ms_median"] is not None and mv["timesync_rtt_ms_median"] > 0
    # The station's run: live frames over HTTP, paired with the presented marker,
    # ended by the vehicle's camera going dark after touchdown.
    st = s["station"]
    assert st["paired"] > 50 and st["marker_changes"] >= 2
    # A show superseded before it was drawn is never presented: at most one per change.
    assert 2 <= s["world"]["display_presented"] <= st["marker_changes"]
    assert s["station_exit_code"] == 3 and st["safe_state"] == "camera stopped"
    # The station levelled its poses with the vehicle's ATTITUDE, mapped onto its
    # clock by TIMESYNC (answered by the vehicle with its boot clock): most of them.
    lev = s["station_poses_levelled_by"]
    assert lev.get("telemetry", 0) > 0.8 * st["paired"], lev
    assert got["TIMESYNC"] > 0 and sent["TIMESYNC answer"] > 0
    # The vehicle's rangefinder (DISTANCE_SENSOR, 20 Hz) reached the station's tracker.
    assert sent["DISTANCE_SENSOR"] > 100
    # (The vehicle sends from its boot, before the station listens, and after it ends.)
    # The station counts invalid exactly the readings outside the sensor's range: on the
    # ground after touchdown (how many depends on how soon the station ends), none aloft.
    b, rf = st["beacon"], s["world"]["rangefinder"]
    assert rf["readings"] == sent["DISTANCE_SENSOR"] and rf["out_of_range_aloft"] == 0
    assert b["height_reports"] - b["height_reports_invalid"] > 100
    assert 0 < b["height_reports_invalid"] <= rf["out_of_range"]
    assert (out / "summary.json").exists() and (out / "calibration.yaml").exists()


def test_unsupported_combinations_exit_2():
    proc = subprocess.run(
        [*STATION, "sim", "--vehicle-link", "mavlink", "--mode", "fast"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "--mode fast" in proc.stderr and "Traceback" not in proc.stderr


def test_autopilot_link_refuses_unknown_autopilot():
    with pytest.raises(ValueError, match="ardupilot or px4"):
        AutopilotLink("udpout:127.0.0.1:9", "inav", t_boot_s=0.0)


def test_the_station_command_keeps_a_token_that_starts_with_a_dash(tmp_path):
    # CI's HIL landing once failed before flying: the drawn token began with
    # '-' and "--token <it>" was read as an option.
    import argparse

    from dynmarker.station.run import add_arguments
    from dynmarker.station.sim_hil import station_command

    cmd = station_command(
        cam_port=1,
        calibration=tmp_path / "c.yaml",
        web_port=2,
        token="-Xy_dash-first",
        mav_port=3,
        autopilot="px4",
        record_dir=tmp_path / "rec",
    )
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(cmd[cmd.index("run") + 1 :])
    assert args.token == "-Xy_dash-first"
    assert args.port == 2 and args.autopilot == "px4"
