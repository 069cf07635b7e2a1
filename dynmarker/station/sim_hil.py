"""``dynmarker-station sim --vehicle-link mavlink``: the hardware path flown in simulation.

Three things run, as they would in a field test, on 127.0.0.1:

- the simulated vehicle, a separate process (``dynmarker.hil.vehicle_process``)
  that speaks MAVLink like ``--autopilot`` and serves its camera as MJPEG over
  HTTP; it is also the display (a headless agent on the station's
  ``/ws/display``) and renders its camera from what that display presented;
- the station: the unmodified ``dynmarker-station run`` in its own process,
  ``--camera http://...`` ``--vehicle mavlink:udpin:...`` ``--display web``
  ``--control landing-target``, its calibration a file as an operator would
  write it (the scenario's careful-calibration error included);
- this driver, which only starts both, waits, and merges their summaries (and
  counts, from the station's own ``--record`` results, how each pose was
  levelled: ``telemetry`` is the autopilot's ATTITUDE mapped by TIMESYNC).

The station never arms the vehicle or changes its mode: the vehicle starts in
the air in precision-land mode (``dynmarker.sim.precland``). At touchdown the
vehicle's camera stream ends, so the station's run ends the way it does when
its camera stops (exit code 3, safe state "camera stopped"); that is expected
here and reported as ``station_exit_code`` beside the vehicle's truth.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2

from dynmarker.geometry.camera import preset as camera_preset
from dynmarker.sim.calibration_error import station_camera
from dynmarker.sim.scenarios import Scenario
from dynmarker.transports.access import make_token

#: The vehicle's camera lever arm in body FRD, as the operator measures it for ``run``.
CAMERA_OFFSET_FRD_M = "0.04,0,-0.06"
STATION_CAMERA_STOPPED = 3


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_calibration(path: Path, scenario: Scenario) -> None:
    """The station's calibration file: the lens with the scenario's calibration error."""
    cam = station_camera(camera_preset(scenario.camera), scenario.calibration_error, scenario.seed)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", cam.width_px)
    fs.write("image_height", cam.height_px)
    fs.write("camera_matrix", cam.K)
    fs.write("distortion_coefficients", cam.dist.reshape(1, -1))
    fs.release()


def _last_json_line(text: str) -> dict | None:
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                return None
    return None


def levelled_by_counts(record_dir: Path) -> dict[str, int] | None:
    """How the station levelled each pose, from its own recording (``results.jsonl``):
    ``telemetry`` means the autopilot's ATTITUDE, mapped by TIMESYNC, at capture time."""
    path = record_dir / "results.jsonl"
    if not path.exists():
        return None
    counts: dict[str, int] = {}
    for line in path.read_text().splitlines():
        try:
            r = json.loads(line)
        except ValueError:
            continue
        if r.get("T_cam_marker") is not None:
            key = str(r.get("levelled_by"))
            counts[key] = counts.get(key, 0) + 1
    return counts


def station_command(
    *,
    cam_port: int,
    calibration: Path,
    web_port: int,
    token: str,
    mav_port: int,
    autopilot: str,
    record_dir: Path,
) -> list[str]:
    """The ``dynmarker-station run`` command line of one HIL landing.

    The token goes as ``--token=VALUE``: a value starting with '-' given as a
    separate argument reads as an option to argparse.
    """
    return [
        sys.executable,
        "-c",
        "import sys; from dynmarker.station.cli import station_main; sys.exit(station_main())",
        "run",
        "--camera",
        f"http://127.0.0.1:{cam_port}/stream.mjpg",
        "--calibration",
        str(calibration),
        "--display",
        "web",
        "--host",
        "127.0.0.1",
        "--port",
        str(web_port),
        f"--token={token}",
        "--no-qr",
        "--display-timeout-s",
        "30",
        "--vehicle",
        f"mavlink:udpin:127.0.0.1:{mav_port}",
        "--autopilot",
        autopilot,
        "--control",
        "landing-target",
        "--camera-offset-m",
        CAMERA_OFFSET_FRD_M,
        "--video-latency-ms",
        "auto",
        "--safe-hold-s",
        "0.3",
        "--record",
        str(record_dir),
        "--json",
    ]


def run_hil(
    scenario: Scenario,
    autopilot: str,
    run_dir: Path,
    *,
    scenario_name: str,
    seed: int | None,
    max_time_s: float = 90.0,
    fps: float = 15.0,
    quiet: bool = True,
) -> dict:
    """Fly one landing through ``run``; returns the merged summary."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    cal = run_dir / "calibration.yaml"
    write_calibration(cal, scenario)
    token = make_token()
    web_port, cam_port, mav_port = free_port(), free_port(), free_port(socket.SOCK_DGRAM)
    env = dict(os.environ)
    py = sys.executable
    vehicle_json = run_dir / "vehicle.json"
    vehicle_cmd = [
        py,
        "-m",
        "dynmarker.hil.vehicle_process",
        "--autopilot",
        autopilot,
        "--mavlink",
        f"udpout:127.0.0.1:{mav_port}",
        "--camera-port",
        str(cam_port),
        "--display-url",
        f"ws://127.0.0.1:{web_port}/ws/display?token={token}",
        "--scenario",
        scenario_name,
        "--fps",
        str(fps),
        "--max-time-s",
        str(max_time_s),
        "--result",
        str(vehicle_json),
    ]
    if seed is not None:
        vehicle_cmd += ["--seed", str(seed)]
    station_cmd = station_command(
        cam_port=cam_port,
        calibration=cal,
        web_port=web_port,
        token=token,
        mav_port=mav_port,
        autopilot=autopilot,
        record_dir=run_dir / "station-run",
    )
    t0 = time.monotonic()
    station_err = open(run_dir / "station.stderr.txt", "w")
    vehicle_err = open(run_dir / "vehicle.stderr.txt", "w")
    station = subprocess.Popen(
        station_cmd, stdout=subprocess.PIPE, stderr=station_err, text=True, env=env
    )
    vehicle = subprocess.Popen(vehicle_cmd, stdout=subprocess.DEVNULL, stderr=vehicle_err, env=env)
    try:
        vehicle_rc = vehicle.wait(timeout=max_time_s + 30)
        station_out, _ = station.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        for p in (vehicle, station):
            if p.poll() is None:
                p.kill()
        station_out = station.communicate()[0] if station.stdout else ""
        vehicle_rc = vehicle.wait()
    finally:
        station_err.close()
        vehicle_err.close()
    station_rc = station.wait()
    wall = time.monotonic() - t0
    (run_dir / "station.json").write_text(station_out or "")
    station_summary = _last_json_line(station_out or "")
    world = json.loads(vehicle_json.read_text()) if vehicle_json.exists() else None
    problems = []
    if world is None:
        tail = (run_dir / "vehicle.stderr.txt").read_text().strip().splitlines()[-1:]
        problems.append(
            f"vehicle process wrote no result (exit {vehicle_rc}): {tail[0] if tail else ''}"
        )
    if station_summary is None:
        problems.append(f"station run printed no summary (exit {station_rc})")
    st_vehicle = (station_summary or {}).get("vehicle") or {}
    landed = bool(world and world["landed"])
    summary = {
        "mode": "hil",
        "vehicle_link": "mavlink",
        "autopilot": autopilot,
        "scenario": scenario.name,
        "landed": landed,
        "final_error_cm": None if world is None else world["final_error_cm"],
        "touchdown_after_first_target_s": (world or {}).get("touchdown_after_first_target_s"),
        "mavlink": {
            "vehicle_received": (world or {}).get("mavlink_received"),
            "vehicle_sent": (world or {}).get("mavlink_sent"),
            "station_landing_targets_sent": st_vehicle.get("landing_targets_sent"),
            "station_heartbeats_sent": st_vehicle.get("heartbeats_sent"),
            "station_autopilot_heartbeats_heard": st_vehicle.get("autopilot_heartbeats_heard"),
            "timesync_rtt_ms_median": (world or {}).get("timesync_rtt_ms_median"),
        },
        "station": {
            k: (station_summary or {}).get(k)
            for k in (
                "frames",
                "detections",
                "paired",
                "invalidated",
                "marker_changes",
                "frames_dropped",
                "video_latency_ms",
                "command_latency_ms",
                "camera_error",
                "vehicle_error",
                "safe_state",
                "beacon",
            )
        },
        "station_poses_levelled_by": levelled_by_counts(run_dir / "station-run"),
        "station_exit_code": station_rc,
        "vehicle_exit_code": vehicle_rc,
        "world": {
            k: (world or {}).get(k)
            for k in (
                "end",
                "final_p_world_m",
                "start_p_world_m",
                "camera_frames_rendered",
                "camera_frames_skipped",
                "camera_frames_streamed",
                "display_presented",
                "max_tilt_deg",
                "precland",
                "rangefinder",
            )
        },
        "problems": problems,
        "wall_s": round(wall, 2),
        "run_dir": str(run_dir),
    }
    return summary
