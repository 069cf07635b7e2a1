"""`run` with a MAVLink autopilot that is not there, or goes quiet, or (PX4) never sends
the telemetry LANDING_TARGET needs: a warning on the terminal, the safe state on the link,
exit code 4, and no command sent into the void. A pymavlink peer on 127.0.0.1 plays the
autopilot."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import time

import cv2
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.station.cli import station_main
from dynmarker.station.print_marker import static_spec
from dynmarker.vehicles.mavlink import mavutil

_spec = importlib.util.spec_from_file_location(
    "mavlink_peer", pathlib.Path(__file__).parents[1] / "vehicles" / "mavlink_peer.py"
)
mavlink_peer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mavlink_peer)
AutopilotPeer = mavlink_peer.AutopilotPeer

CAMERA = preset("640x480")
SCREEN = screen_preset("tablet").geometry()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A 4 s video (at 30 fps) of the static WhyCon seen from 1.5 m, and its calibration."""
    d = tmp_path_factory.mktemp("run_mavlink")
    synth = SyntheticCamera(CAMERA, SCREEN)
    fb = render(static_spec("tablet", "whycon", None), SCREEN)
    frames = [synth.capture(fb, viewing_T_cam_marker(1.5, tilt_rad=0.1), rng=i) for i in range(4)]
    video = d / "flight.mkv"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480), False)
    for i in range(120):
        w.write(frames[i % len(frames)])
    w.release()
    cal = d / "camera.yaml"
    fs = cv2.FileStorage(str(cal), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", CAMERA.K)
    fs.write("distortion_coefficients", CAMERA.dist.reshape(1, -1))
    fs.release()
    return {"video": video, "cal": cal}


def _run(rig, peer, capsys, *extra):
    argv = ["run", "--camera", str(rig["video"]), "--calibration", str(rig["cal"])]
    argv += ["--display", "static", "--vehicle", peer.url, "--autopilot-timeout-s", "0.7"]
    argv += ["--safe-hold-s", "0.3", "--json", *extra]
    rc = station_main(argv)
    cap = capsys.readouterr()
    lines = cap.out.strip().splitlines()
    return rc, (json.loads(lines[-1]) if lines else None), cap.err


def _settle(peer):
    n = -1
    while n != len(peer.received):
        n = len(peer.received)
        time.sleep(0.3)


@pytest.mark.parametrize("control", ["landing-target", "velocity"])
def test_no_autopilot_heartbeat_exits_4_with_nothing_sent(rig, capsys, control):
    peer = AutopilotPeer("ardupilotmega", heartbeat=False)
    try:
        rc, summary, err = _run(rig, peer, capsys, "--control", control, "--pace", "fast")
        _settle(peer)
        assert rc == 4 and summary is None
        assert "warning: no ardupilot heartbeat" in err and "within 0.7 s" in err
        assert "no command was sent" in err and "Traceback" not in err
        kinds = {m.get_type() for m in peer.received}
        # Velocity control streams hover (zero) setpoints from the start, as PX4's
        # offboard mode needs; nothing that moves the vehicle, no LANDING_TARGET.
        assert kinds <= {"HEARTBEAT", "STATUSTEXT", "SET_POSITION_TARGET_LOCAL_NED"}, kinds
        sps = peer.of("SET_POSITION_TARGET_LOCAL_NED")
        assert all((m.vx, m.vy, m.vz, m.yaw_rate) == (0, 0, 0, 0) for m in sps)
        assert bool(sps) == (control == "velocity")
        assert summary is None
        texts = [m.text for m in peer.of("STATUSTEXT")]
        assert texts == ["dynmarker: autopilot not heard"]
        last = peer.of("HEARTBEAT")[-1]
        assert last.system_status == mavutil.mavlink.MAV_STATE_CRITICAL
    finally:
        peer.close()


def test_px4_landing_target_without_telemetry_exits_4_with_no_landing_target(rig, capsys):
    peer = AutopilotPeer("common", telemetry=False)
    try:
        argv = ["--autopilot", "px4", "--control", "landing-target", "--pace", "fast"]
        rc, summary, err = _run(rig, peer, capsys, *argv)
        _settle(peer)
        assert rc == 4
        assert "PX4 sent no ATTITUDE + LOCAL_POSITION_NED" in err and "within 0.7 s" in err
        assert not peer.of("LANDING_TARGET")
        # It asked for the telemetry before giving up.
        assert any(
            m.command == mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            for m in peer.of("COMMAND_LONG")
        )
    finally:
        peer.close()


def test_px4_landing_target_with_telemetry_sends_every_pose(rig, capsys):
    peer = AutopilotPeer("common", telemetry=True)
    try:
        argv = ["--autopilot", "px4", "--control", "landing-target", "--pace", "fast"]
        rc, summary, err = _run(rig, peer, capsys, *argv, "--max-frames", "20")
        _settle(peer)
        assert rc == 0, err
        assert summary["paired"] == 20 and summary["vehicle"]["landing_targets_sent"] == 20
        assert len(peer.of("LANDING_TARGET")) == 20
        assert all(
            m.frame == mavutil.mavlink.MAV_FRAME_LOCAL_NED for m in peer.of("LANDING_TARGET")
        )
        assert summary["command_latency_ms"]["n"] == 20
        assert "PLND_LAG" not in err  # that advice is for ArduPilot
    finally:
        peer.close()


def test_heartbeat_lost_mid_run_enters_safe_state_and_exits_4(rig, capsys):
    peer = AutopilotPeer("ardupilotmega")
    try:
        import threading

        def go_quiet():  # the autopilot dies once the first LANDING_TARGETs came in
            deadline = time.monotonic() + 10
            while not peer.of("LANDING_TARGET") and time.monotonic() < deadline:
                time.sleep(0.02)
            peer.heartbeat = False

        t = threading.Thread(target=go_quiet, daemon=True)
        t.start()
        rc, summary, err = _run(rig, peer, capsys, "--control", "landing-target")
        t.join()
        _settle(peer)
        assert rc == 4
        assert summary["vehicle_error"].startswith("autopilot heartbeat lost for")
        assert summary["safe_state"] == summary["vehicle_error"]
        assert "vehicle link in safe state" in err
        # Commands stopped: fewer frames than the 4 s video, and after the STATUSTEXT only
        # heartbeats.
        assert summary["frames"] < 120
        got = list(peer.received)
        i_text = next(i for i, m in enumerate(got) if m.get_type() == "STATUSTEXT")
        assert "heartbeat lost" in got[i_text].text
        assert all(m.get_type() == "HEARTBEAT" for m in got[i_text + 1 :])
    finally:
        peer.close()
