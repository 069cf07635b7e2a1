"""``python -m dynmarker.bench.run_edges --json``: the real run's edges, measured.

* camera hand-off: a 30 fps source (a lossless video paced like a camera)
  read by ``CameraReader`` while a consumer spends ``--work-ms`` per frame:
  arrival → handed to perception (p50/p95), and frames dropped because
  perception was busy (the drop-oldest queue of one at work);
* recorder: the cost of ``RunRecorder.frame`` for a 640×480 frame in the
  run loop (PNG encoding is in its writer thread);
* MAVLink over loopback UDP to a pymavlink receiver: velocity setpoint stream
  rate and its largest gaps, and ``on_frame`` → LANDING_TARGET received.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def _pcts(values_s: list[float]) -> tuple[float, float]:
    a = np.asarray(values_s) * 1000.0
    return float(np.percentile(a, 50)), float(np.percentile(a, 95))


def bench_camera(tmp: Path, n_frames: int, work_ms: float) -> dict:
    import cv2

    from dynmarker.cameras.capture import CameraReader

    path = tmp / "bench.mkv"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480), False)
    rng = np.random.default_rng(0)
    for _ in range(n_frames):
        w.write(rng.integers(0, 255, (480, 640), dtype=np.uint8))
    w.release()
    handoff = []
    with CameraReader(str(path), pace=True) as cam:
        while (f := cam.read(timeout_s=5.0)) is not None:
            handoff.append(time.monotonic() - f.t_arrival_s)
            time.sleep(work_ms / 1000.0)
        dropped = cam.frames_dropped
    p50, p95 = _pcts(handoff)
    return {
        "camera_handoff_ms_p50": round(p50, 3),
        "camera_handoff_ms_p95": round(p95, 3),
        "camera_frames": n_frames,
        "camera_frames_delivered": len(handoff),
        "camera_frames_dropped": dropped,
        "camera_work_ms": work_ms,
    }


def bench_recorder(tmp: Path, n_frames: int) -> dict:
    from dynmarker.geometry.camera import preset
    from dynmarker.station.recording import RunRecorder

    rec = RunRecorder(tmp / "rec", camera=preset("640x480"))
    img = np.random.default_rng(1).integers(0, 255, (480, 640), dtype=np.uint8)
    costs = []
    for i in range(n_frames):
        t = time.perf_counter()
        rec.frame(i, img, 0.0, 0.0)
        costs.append(time.perf_counter() - t)
        time.sleep(1 / 30)
    t = time.perf_counter()
    rec.close()
    flush_s = time.perf_counter() - t
    p50, p95 = _pcts(costs)
    return {
        "recorder_frame_ms_p50": round(p50, 3),
        "recorder_frame_ms_p95": round(p95, 3),
        "recorder_frames_waited": rec.frames_waited,
        "recorder_close_s": round(flush_s, 3),
    }


def bench_mavlink(duration_s: float) -> dict:
    from dynmarker.geometry.transforms import make_T
    from dynmarker.vehicles.base import TargetObservation, VelocityCommand
    from dynmarker.vehicles.mavlink import MavlinkVehicle, mavutil

    rx = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="ardupilotmega")
    port = rx.port.getsockname()[1]
    out: dict = {}
    try:
        v = MavlinkVehicle(f"udpout:127.0.0.1:{port}", control="velocity")
        v.start()
        cmd = VelocityCommand(np.array([0.1, 0.0, 0.2]))
        obs = TargetObservation(0.0, make_T(np.eye(3), [0, 0, 2.0]))
        v.on_frame(obs, cmd, 0.0)
        t_sp = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            m = rx.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True, timeout=0.1)
            if m is not None:
                t_sp.append(time.monotonic())
            if m is not None and len(t_sp) % 5 == 0:
                v.on_frame(obs, cmd, 0.0)  # a slow perception: the stream must not depend on it
        v.close()
        gaps = np.diff(t_sp)
        out["setpoint_rate_hz"] = round(len(t_sp) / duration_s, 2)
        out["setpoint_gap_ms_p95"] = round(float(np.percentile(gaps, 95)) * 1000, 2)
        out["setpoint_gap_ms_max"] = round(float(gaps.max()) * 1000, 2)

        v = MavlinkVehicle(f"udpout:127.0.0.1:{port}", control="landing-target")
        v.start()
        lat = []
        for _ in range(200):
            t0 = time.monotonic()
            v.on_frame(obs, None, t0)
            m = rx.recv_match(type="LANDING_TARGET", blocking=True, timeout=1.0)
            if m is not None:
                lat.append(time.monotonic() - t0)
        v.close()
        p50, p95 = _pcts(lat)
        out["landing_target_ms_p50"] = round(p50, 3)
        out["landing_target_ms_p95"] = round(p95, 3)
        out["landing_targets_received"] = len(lat)
    finally:
        rx.close()
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=150, help="camera and recorder frames")
    p.add_argument("--work-ms", type=float, default=45.0, help="perception time per frame")
    p.add_argument("--mavlink-s", type=float, default=3.0, help="setpoint stream duration")
    p.add_argument("--json", action="store_true")


def run(args) -> int:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        result = {}
        result.update(bench_camera(tmp, args.frames, args.work_ms))
        result.update(bench_recorder(tmp, args.frames))
        result.update(bench_mavlink(args.mavlink_s))
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dynmarker.bench.run_edges", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
