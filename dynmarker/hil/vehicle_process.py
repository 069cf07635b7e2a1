"""The simulated vehicle as its own process: the world, seen only through real links.

    python -m dynmarker.hil.vehicle_process --autopilot px4 \\
        --mavlink udpout:127.0.0.1:14550 --camera-port 8554 \\
        --display-url 'ws://127.0.0.1:8080/ws/display?token=...' --result vehicle.json

It owns the world: the vehicle (``dynmarker.sim.vehicle``) in the air in its
autopilot's precision-land mode (``dynmarker.sim.precland``), the screen on the
ground, and the downward camera. It *is* the display too: a real headless
display agent connected to the station's ``/ws/display``, and the camera
renders what that agent presented, at the instant it presented it. Links:

- MAVLink (``autopilot_link``): HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED,
  TIMESYNC out; LANDING_TARGET (and anything else, counted) in;
- the camera as MJPEG over HTTP on 127.0.0.1 (``mjpeg_server``), which the
  station's ``run --camera http://...`` reader opens.

At touchdown it disarms, streams ``--after-touchdown-s`` more, then ends the
stream (a powered-down camera) and writes ``--result``: landed, the final
horizontal error of the body origin from the screen centre, and the MAVLink
message counts both ways.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from dynmarker.geometry.camera import preset as camera_preset
from dynmarker.hil.autopilot_link import AutopilotLink
from dynmarker.hil.mjpeg_server import MjpegServer
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.sim.precland import R_NED_WORLD, PrecisionLander, PrecLandParams
from dynmarker.sim.rangefinder import Rangefinder, RangefinderParams
from dynmarker.sim.scenarios import SCENARIOS
from dynmarker.sim.vehicle import Vehicle, VelocityCommand, screen_pose
from dynmarker.sim.world import CameraRig, DisplayHistory
from dynmarker.transports.display_agent import DisplayAgent

#: A downward camera with the image top towards the nose (``run``'s default mount):
#: image x = body right, image y = body backwards, optical axis = body down (FLU).
R_BODY_CAM_TOP_FORWARD = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_BODY_CAM_FLU_M = (0.04, 0.0, 0.06)
PHYSICS_DT_S = 0.005


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), required=True)
    p.add_argument("--mavlink", required=True, help="pymavlink connection, e.g. udpout:H:P")
    p.add_argument("--camera-port", type=int, default=0)
    p.add_argument("--display-url", required=True)
    p.add_argument("--scenario", choices=tuple(SCENARIOS), default="default")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--fps", type=float, default=15.0)
    p.add_argument("--max-time-s", type=float, default=90.0)
    p.add_argument("--after-touchdown-s", type=float, default=1.0)
    p.add_argument("--lag-s", type=float, default=0.10, help="ArduPilot PLND_LAG")
    p.add_argument("--result", type=Path, required=True)


class VehicleWorld:
    def __init__(self, args: argparse.Namespace) -> None:
        sc = SCENARIOS[args.scenario]
        if args.seed is not None:
            sc = sc.sample(args.seed)
        self.sc = sc
        self.args = args
        self.screen = screen_preset(sc.screen).geometry()
        self.T_world_marker = screen_pose()
        params = replace(
            sc.vehicle,
            R_body_cam=R_BODY_CAM_TOP_FORWARD,
            t_body_cam_m=T_BODY_CAM_FLU_M,
            command_timeout_s=math.inf,  # the land controller commands every step
        )
        self.vehicle = Vehicle(sc.start_p_world_m, sc.start_yaw_rad, params, sc.wind, sc.seed)
        self.rig = CameraRig(
            camera_preset(sc.camera), self.screen, self.T_world_marker, sc.image, seed=sc.seed
        )
        self.history = DisplayHistory(self.screen)
        self.lander = PrecisionLander(
            args.autopilot, np.array(T_BODY_CAM_FLU_M), PrecLandParams(lag_s=args.lag_s)
        )
        # The height report the station's beacon fixes are placed with.
        self.rangefinder = Rangefinder(RangefinderParams(), seed=sc.seed)
        self.t0 = time.monotonic()
        self.link = AutopilotLink(args.mavlink, args.autopilot, t_boot_s=self.t0)
        self.camera = MjpegServer("127.0.0.1", args.camera_port)
        self.agent = DisplayAgent(
            args.display_url, display_id="sim-vehicle", screen=self.screen, max_retries=None
        )
        self._agent_loop: asyncio.AbstractEventLoop | None = None
        self._agent_error: str | None = None
        self._n_log_seen = 0
        self.frames_rendered = 0
        self.frames_skipped = 0
        self.t_first_target_s: float | None = None

    # --- the display (the agent runs on its own event loop) -------------------
    def start_agent(self) -> threading.Thread:
        def main() -> None:
            loop = asyncio.new_event_loop()
            self._agent_loop = loop
            try:
                loop.run_until_complete(self.agent.run())
            except Exception as exc:  # a fatal agent error ends the flight, reported
                self._agent_error = f"{type(exc).__name__}: {exc}"
            finally:
                loop.close()

        th = threading.Thread(target=main, name="display-agent", daemon=True)
        th.start()
        return th

    def stop_agent(self) -> None:
        if self._agent_loop is not None and not self._agent_loop.is_closed():
            try:
                self._agent_loop.call_soon_threadsafe(self.agent.stop)
            except RuntimeError:
                pass

    def _sync_display(self) -> None:
        # What the agent presented since last time, at its presentation instant
        # (its clock is this host's monotonic clock, offset 0).
        log = self.agent.displayed_log
        for _ in range(3):
            try:
                frames = list(log)
                break
            except RuntimeError:  # appended to while copied: try again
                continue
        else:
            return
        new = frames[self._n_log_seen :] if len(frames) >= self._n_log_seen else frames
        self._n_log_seen = len(frames)
        for f in new:
            self.history.add(f.t_display_s, f.config_id, f.spec)

    # --- the flight -----------------------------------------------------------
    def _render(self, T_world_cam, fb: np.ndarray, v_cam, omega_cam) -> None:
        img = self.rig.capture(T_world_cam, fb, v_cam, omega_cam)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        if ok:
            self.camera.publish(buf.tobytes())
            self.frames_rendered += 1

    def fly(self) -> dict:
        args = self.args
        veh = self.vehicle
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="render")
        pending = None
        t_prev = time.monotonic()
        next_frame = t_prev
        t_touchdown_wall: float | None = None
        end_reason = "max time"
        while True:
            now = time.monotonic()
            if now - self.t0 > args.max_time_s:
                break
            if self._agent_error is not None:
                end_reason = f"display agent: {self._agent_error}"
                break
            for msg in self.link.poll(now):
                if msg.get_type() == "LANDING_TARGET":
                    used = self.lander.on_landing_target(
                        msg.frame, (msg.x, msg.y, msg.z), msg.position_valid, now
                    )
                    if used and self.t_first_target_s is None:
                        self.t_first_target_s = now
            # Physics to now, the land controller commanding each step.
            while t_prev < now:
                dt = min(PHYSICS_DT_S, now - t_prev)
                t_prev += dt
                s = veh.state
                self.lander.record_pose(t_prev, s.p_world_m, veh.R_world_body)
                v_w = self.lander.velocity_world_mps(t_prev, s.p_world_m)
                c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
                v_b = (c * v_w[0] + sn * v_w[1], -sn * v_w[0] + c * v_w[1], float(v_w[2]))
                veh.command(VelocityCommand(v_b, 0.0))
                veh.step(dt)
                self.rangefinder.step(dt, veh)
            if veh.touchdown_t_s is not None and t_touchdown_wall is None:
                t_touchdown_wall = now
                veh.disarm()
            s = veh.state
            self.link.send_due(
                now,
                # Body FLU in the z-up world -> FRD in NED: roll, -pitch, -yaw.
                roll_pitch_yaw_ned=(s.roll_rad, -s.pitch_rad, -s.yaw_rad),
                p_ned_m=R_NED_WORLD @ s.p_world_m,
                v_ned_mps=R_NED_WORLD @ s.v_world_mps,
                armed=t_touchdown_wall is None,
                range_reading=lambda: self.rangefinder.reading_cm(veh),
            )
            if t_touchdown_wall is not None and now - t_touchdown_wall >= args.after_touchdown_s:
                end_reason = "landed"
                break
            if now >= next_frame:
                next_frame = max(next_frame + 1.0 / args.fps, now)
                self._sync_display()
                if pending is not None and not pending.done():
                    self.frames_skipped += 1  # rendering is slower than the frame rate
                else:
                    if pending is not None:
                        pending.result()  # a render error surfaces here
                    fb = self.history.at(now).framebuffer
                    pending = pool.submit(
                        self._render,
                        veh.T_world_cam,
                        fb,
                        veh.velocity_cam_mps(),
                        veh.angular_velocity_cam_radps(),
                    )
            time.sleep(0.002)
        pool.shutdown(wait=True)
        return self._result(end_reason)

    def _result(self, end_reason: str) -> dict:
        veh = self.vehicle
        p = veh.state.p_world_m
        err = float(np.hypot(*(p[:2] - self.T_world_marker[:2, 3])))
        landed = veh.touchdown_t_s is not None
        st = self.lander.stats
        return {
            "autopilot": self.args.autopilot,
            "scenario": self.sc.name,
            "landed": landed,
            "end": end_reason,
            "final_error_cm": round(100 * err, 2),
            "final_p_world_m": [round(float(v), 4) for v in p],
            "touchdown_after_first_target_s": (
                None
                if not landed or self.t_first_target_s is None
                else round(self.t0 + veh.touchdown_t_s - self.t_first_target_s, 2)
            ),
            "start_p_world_m": [round(float(v), 3) for v in self.sc.start_p_world_m],
            "camera_frames_rendered": self.frames_rendered,
            "camera_frames_skipped": self.frames_skipped,
            "camera_frames_streamed": self.camera.n_frames_sent,
            "display_presented": self.history.n_presented,
            "max_tilt_deg": round(veh.max_tilt_deg, 2),
            "precland": {
                "targets_used": st.targets_used,
                "targets_rejected": st.targets_rejected,
                "target_timeouts": st.target_timeouts,
                "final_approach": st.final_approach_t_s is not None,
            },
            "mavlink_received": dict(self.link.received),
            "mavlink_sent": dict(self.link.sent),
            "rangefinder": {
                "readings": self.rangefinder.n_sent,
                "out_of_range": self.rangefinder.n_out_of_range,
                "out_of_range_aloft": self.rangefinder.n_out_of_range_aloft,
            },
            "timesync_rtt_ms_median": (
                round(float(np.median(self.link.timesync_rtt_ms)), 2)
                if self.link.timesync_rtt_ms
                else None
            ),
        }

    def close(self) -> None:
        self.camera.close()
        self.stop_agent()
        self.link.close()


def run(args: argparse.Namespace) -> int:
    world = VehicleWorld(args)
    agent_thread = world.start_agent()
    try:
        result = world.fly()
    finally:
        world.close()
    agent_thread.join(timeout=3.0)
    args.result.write_text(json.dumps(result, indent=2) + "\n")
    return 0 if result["landed"] else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dynmarker.hil.vehicle_process")
    add_arguments(p)
    args = p.parse_args(argv)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
