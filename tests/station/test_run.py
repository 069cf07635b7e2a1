"""``dynmarker-station run`` end to end: a video made with the synthetic camera played
through the real pipeline, recorded and replayed; MAVLink to a pymavlink receiver; bad
calibration files; a camera that dies mid-run."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import time

import cv2
import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.station.cli import station_main
from dynmarker.station.pipeline import PipelineConfig, StationPipeline
from dynmarker.station.run import pipeline_T_body_cam
from dynmarker.vehicles.landing_target import CameraMount
from dynmarker.vehicles.mavlink import mavutil

_spec = importlib.util.spec_from_file_location(
    "mjpeg_http", pathlib.Path(__file__).parents[1] / "cameras" / "mjpeg_http.py"
)
mjpeg_http = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mjpeg_http)
_spec = importlib.util.spec_from_file_location(
    "mavlink_peer", pathlib.Path(__file__).parents[1] / "vehicles" / "mavlink_peer.py"
)
mavlink_peer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mavlink_peer)
AutopilotPeer = mavlink_peer.AutopilotPeer

N_FRAMES = 16
CAMERA = preset("640x480")
SCREEN = screen_preset("tablet").geometry()


def truth_poses() -> list[np.ndarray]:
    return [
        viewing_T_cam_marker(2.2 - 0.05 * i, tilt_rad=0.12, tilt_azimuth_rad=0.3 * i)
        for i in range(N_FRAMES)
    ]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A lossless video of the marker the station's first config shows, and its calibration."""
    d = tmp_path_factory.mktemp("run")
    pipe = StationPipeline(
        CAMERA, SCREEN, pipeline_T_body_cam(CameraMount()), PipelineConfig(strategy="static_whycon")
    )
    spec = pipe.start(0.0)[0].displayed_spec
    fb = render(spec, SCREEN)
    synth = SyntheticCamera(CAMERA, SCREEN)
    frames = [synth.capture(fb, T, rng=i) for i, T in enumerate(truth_poses())]
    video = d / "flight.mkv"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480), False)
    for f in frames:
        w.write(f)
    w.release()
    cal = d / "camera.yaml"
    fs = cv2.FileStorage(str(cal), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", CAMERA.K)
    fs.write("distortion_coefficients", CAMERA.dist.reshape(1, -1))
    fs.release()
    return {"dir": d, "video": video, "cal": cal, "frames": frames, "spec": spec}


def drain(peer, quiet_s: float = 0.3) -> list:
    """Everything the peer received, once nothing new came for ``quiet_s``."""
    n = -1
    while n != len(peer.received):
        n = len(peer.received)
        time.sleep(quiet_s)
    return [m for m in list(peer.received) if m.get_type() != "BAD_DATA"]


def run_json(argv, capsys) -> tuple[int, dict | None]:
    rc = station_main(["run", *argv, "--json"])
    captured = capsys.readouterr()
    run_json.last_err = captured.err
    out = captured.out.strip().splitlines()
    return rc, (json.loads(out[-1]) if out else None)


def results(folder: pathlib.Path) -> list[dict]:
    return [json.loads(x) for x in (folder / "results.jsonl").read_text().splitlines()]


def test_video_through_run_gives_the_simulator_detections_and_replays(rig, tmp_path, capsys):
    rec = tmp_path / "rec"
    argv = [
        "--camera",
        str(rig["video"]),
        "--calibration",
        str(rig["cal"]),
        "--display",
        "static",
        "--screen",
        "tablet",
        "--vehicle",
        "sim",
        "--control",
        "landing-target",
        "--pace",
        "fast",
        "--record",
        str(rec),
    ]
    rc, summary = run_json(argv, capsys)
    assert rc == 0
    assert summary["frames"] == N_FRAMES and summary["frames_dropped"] == 0
    assert summary["paired"] == N_FRAMES

    # The same frames through the same pipeline directly: identical detections.
    pipe = StationPipeline(
        CAMERA, SCREEN, pipeline_T_body_cam(CameraMount()), PipelineConfig(strategy="static_whycon")
    )
    from dynmarker.station.run import StaticDisplay

    disp = StaticDisplay(SCREEN, 0.0)
    for cmd in pipe.start(0.0):
        r = disp.show(cmd, 0.0)
        pipe.on_show_sent(cmd, r.seq, r.t0_s)
    for ev in disp.poll_events(0, 0.0):
        pipe.on_display_event(ev)
    got = results(rec)
    for i, (row, T_true) in enumerate(zip(got, truth_poses(), strict=True)):
        direct = pipe.process_frame(rig["frames"][i], row["t_capture_s"], row["t_s"])
        np.testing.assert_allclose(row["T_cam_marker"], direct.T_cam_marker, atol=1e-12)
        t_run = np.array(row["T_cam_marker"])[:3, 3]
        # ... and within 2 % of the distance of the ground truth it was rendered from.
        assert np.linalg.norm(t_run - T_true[:3, 3]) < 0.02 * np.linalg.norm(T_true[:3, 3])
        msg = row["vehicle_message"]
        assert msg["message"] == "LandingTargetFields" and msg["frame"] == 12
        np.testing.assert_allclose(
            [msg["x_m"], msg["y_m"], msg["z_m"]], CameraMount().R_body_cam @ t_run, atol=1e-12
        )
    meta = json.loads((rec / "meta.json").read_text())
    assert meta["camera"]["width_px"] == 640 and meta["strategy"] == "static_whycon"
    assert len(list((rec / "frames").glob("*.png"))) == N_FRAMES

    # Replay: no calibration or vehicle given; everything comes from the folder.
    rc, replay = run_json(["--camera", str(rec)], capsys)
    assert rc == 0, replay["replay_mismatches"]
    assert replay["replay_compared"] == N_FRAMES
    assert replay["replay_mismatches"] == []
    assert replay["vehicle"]["name"] == "sim"
    assert replay["vehicle"]["landing_targets_sent"] == N_FRAMES


def test_replay_detects_a_tampered_recording(rig, tmp_path, capsys):
    rec = tmp_path / "rec"
    argv = [
        "--camera",
        str(rig["video"]),
        "--calibration",
        str(rig["cal"]),
        "--display",
        "static",
        "--vehicle",
        "sim",
        "--control",
        "velocity",
        "--pace",
        "fast",
        "--record",
        str(rec),
        "--max-frames",
        "6",
    ]
    rc, _ = run_json(argv, capsys)
    assert rc == 0
    # Blank one recorded frame: the replay must notice that its detection is gone.
    png = sorted((rec / "frames").glob("*.png"))[3]
    cv2.imwrite(str(png), np.full((480, 640), 128, np.uint8))
    rc = station_main(["run", "--camera", str(rec)])
    out = capsys.readouterr().out
    assert rc == 5
    assert "frame 3: detected True -> False" in out


def test_mavlink_landing_target_from_video(rig, tmp_path, capsys):
    # The autopilot must be heard before the first frame: a peer that heartbeats.
    peer = AutopilotPeer("ardupilotmega")
    port = peer.port
    try:
        argv = [
            "--camera",
            str(rig["video"]),
            "--calibration",
            str(rig["cal"]),
            "--display",
            "static",
            "--vehicle",
            f"mavlink:udpout:127.0.0.1:{port}",
            "--autopilot",
            "ardupilot",
            "--control",
            "landing-target",
            "--pace",
            "fast",
            "--record",
            str(tmp_path / "rec"),
        ]
        rc, summary = run_json(argv, capsys)
        assert rc == 0
        deadline = time.monotonic() + 3.0
        while len(peer.of("LANDING_TARGET")) < N_FRAMES and time.monotonic() < deadline:
            time.sleep(0.05)
        msgs = peer.of("LANDING_TARGET")
        assert len(msgs) == N_FRAMES
        assert summary["vehicle"]["autopilot_heartbeats_heard"] >= 1
        # The latency from capture to LANDING_TARGET, for ArduPilot's PLND_LAG.
        lat = summary["command_latency_ms"]
        assert lat["n"] == N_FRAMES and 0 < lat["median"] <= lat["p90"] < 5000
        assert f"set PLND_LAG to about {max(0.02, round(lat['p90'] / 1000, 2)):.2f} s" in (
            run_json.last_err
        )
        for m, row in zip(msgs, results(tmp_path / "rec"), strict=True):
            p_body = CameraMount().R_body_cam @ np.array(row["T_cam_marker"])[:3, 3]
            np.testing.assert_allclose([m.x, m.y, m.z], p_body, atol=1e-5)
            assert m.frame == 12 and m.position_valid == 1
            assert m.time_usec == round(row["t_capture_s"] * 1e6)
        # Replaying a MAVLink run never reconnects to the vehicle: it computes the same
        # messages with the dry-run link and checks them against the recorded ones.
        rc, replay = run_json(["--camera", str(tmp_path / "rec")], capsys)
        assert rc == 0 and replay["replay_mismatches"] == []
        assert replay["vehicle"]["name"] == "sim"
        assert replay["vehicle"]["landing_targets_sent"] == N_FRAMES
        time.sleep(0.3)
        assert len(peer.of("LANDING_TARGET")) == N_FRAMES
    finally:
        peer.close()


def test_missing_or_malformed_calibration_is_a_clear_error(rig, tmp_path, capsys):
    base = ["run", "--camera", str(rig["video"]), "--display", "static"]
    assert station_main([*base, "--calibration", str(tmp_path / "nope.yaml")]) == 2
    err = capsys.readouterr().err
    assert "nope.yaml: calibration file not found" in err and "Traceback" not in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\nimage_width: 640\nimage_height: 480\n")
    assert station_main([*base, "--calibration", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "camera_matrix" in err and str(bad) in err
    garbage = tmp_path / "garbage.yaml"
    garbage.write_text("camera_matrix: [1, 2\n  : :\n")
    assert station_main([*base, "--calibration", str(garbage)]) == 2
    assert str(garbage) in capsys.readouterr().err
    assert station_main(base) == 2
    assert "--calibration FILE is required" in capsys.readouterr().err
    # A calibration for another image size is refused at the first frame.
    other = tmp_path / "other.yaml"
    fs = cv2.FileStorage(str(other), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", preset("1280x720").K)
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    assert station_main([*base, "--calibration", str(other), "--pace", "fast"]) == 3
    assert "calibration is for 1280x720" in capsys.readouterr().err


def test_bad_camera_and_vehicle_arguments(rig, tmp_path, capsys):
    cal = str(rig["cal"])
    assert station_main(["run", "--camera", str(tmp_path / "x.mp4"), "--calibration", cal]) == 3
    assert "no such file" in capsys.readouterr().err
    assert station_main(["run", "--camera", "96", "--calibration", cal, "--display", "static"]) == 3
    assert "cannot open camera source device 96" in capsys.readouterr().err
    argv = [
        "run",
        "--camera",
        str(rig["video"]),
        "--calibration",
        cal,
        "--display",
        "static",
        "--control",
        "velocity",
    ]
    assert station_main(argv) == 2
    assert "--control velocity needs a vehicle" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        station_main(["run", "--camera", "0", "--vehicle", "mavlink:"])
    assert "--vehicle must be none, sim or mavlink:<connection>" in capsys.readouterr().err


def test_camera_dying_mid_run_stops_commands_and_reports_safe_state(rig, capsys):
    frames = rig["frames"]
    cam = mjpeg_http.MjpegCamera(lambda i: frames[i % len(frames)], 12, then="close")
    rx = AutopilotPeer("ardupilotmega")
    port = rx.port
    try:
        argv = [
            "--camera",
            cam.url,
            "--calibration",
            str(rig["cal"]),
            "--display",
            "static",
            "--vehicle",
            f"mavlink:udpout:127.0.0.1:{port}",
            "--control",
            "velocity",
            "--safe-hold-s",
            "0.6",
        ]
        rc, summary = run_json(argv, capsys)
        err = run_json.last_err
        assert rc == 3
        assert summary["camera_error"] and "stopped delivering frames" in summary["camera_error"]
        assert summary["safe_state"] == "camera stopped"
        assert summary["paired"] >= 1, "the live frames were used before the camera died"
        got = drain(rx)
        kinds = [m.get_type() for m in got]
        i_text = next(
            i
            for i, m in enumerate(got)
            if m.get_type() == "STATUSTEXT" and "camera stopped" in m.text
        )
        moving = [
            m
            for m in got[:i_text]
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and (m.vx, m.vy, m.vz) != (0, 0, 0)
        ]
        assert moving, "PBVS velocity was streamed while the camera worked"
        after = [m for m in got[i_text:] if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert len(after) >= 5 and all(
            (m.vx, m.vy, m.vz, m.yaw_rate) == (0, 0, 0, 0) for m in after
        )
        hb = [m for m in got[i_text:] if m.get_type() == "HEARTBEAT"]
        assert hb and hb[-1].system_status == mavutil.mavlink.MAV_STATE_CRITICAL
        assert "LANDING_TARGET" not in kinds
        assert "vehicle link in safe state" in err
    finally:
        rx.close()
        cam.close()


@pytest.mark.parametrize(
    "autopilot,control,message",
    [
        ("px4", "landing-target", "LandingTargetFields"),
        ("ardupilot", "velocity", "VelocitySetpoint"),
    ],
)
def test_dry_run_commands_replay_identically(rig, tmp_path, capsys, autopilot, control, message):
    rec = tmp_path / "rec"
    argv = [
        "--camera",
        str(rig["video"]),
        "--calibration",
        str(rig["cal"]),
        "--display",
        "static",
        "--vehicle",
        "sim",
        "--autopilot",
        autopilot,
        "--control",
        control,
        "--pace",
        "fast",
        "--record",
        str(rec),
        "--max-frames",
        "8",
    ]
    rc, summary = run_json(argv, capsys)
    assert rc == 0 and summary["frames"] == 8
    rows = results(rec)
    assert all(r["vehicle_message"]["message"] == message for r in rows)
    if control == "velocity":
        # Tracking at hover height from 2 m: the PBVS commands a climb (body up = NED -z).
        assert all(r["vehicle_message"]["vz_mps"] < 0 for r in rows)
        assert all(r["vehicle_message"]["coordinate_frame"] == 9 for r in rows)
    else:
        assert all(r["vehicle_message"]["frame"] == 1 for r in rows)
    rc, replay = run_json(["--camera", str(rec)], capsys)
    assert rc == 0 and replay["replay_compared"] == 8 and replay["replay_mismatches"] == []


def test_normal_end_leaves_the_vehicle_hovering_not_flying(rig, capsys):
    rx = AutopilotPeer("common")
    port = rx.port
    try:
        argv = [
            "--camera",
            str(rig["video"]),
            "--calibration",
            str(rig["cal"]),
            "--display",
            "static",
            "--vehicle",
            f"mavlink:udpout:127.0.0.1:{port}",
            "--autopilot",
            "px4",
            "--control",
            "velocity",
            "--pace",
            "fast",
            "--safe-hold-s",
            "0.5",
        ]
        rc, summary = run_json(argv, capsys)
        assert rc == 0 and summary["safe_state"] == "run ended"
        got = drain(rx)
        i_end = next(i for i, m in enumerate(got) if m.get_type() == "STATUSTEXT")
        assert "run ended" in got[i_end].text
        assert got[i_end].severity == mavutil.mavlink.MAV_SEVERITY_INFO
        before = [m for m in got[:i_end] if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        after = [m for m in got[i_end:] if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert any(m.vz != 0 for m in before) and all(m.coordinate_frame == 8 for m in before)
        assert len(after) >= 5 and all((m.vx, m.vy, m.vz) == (0, 0, 0) for m in after)
        hb = [m for m in got[i_end:] if m.get_type() == "HEARTBEAT"]
        assert hb and hb[-1].system_status == mavutil.mavlink.MAV_STATE_STANDBY
    finally:
        rx.close()


def test_static_aruco_board_gives_full_pose_in_landing_target(rig, tmp_path, capsys):
    from dynmarker.vehicles.landing_target import R_from_quaternion_wxyz

    pipe = StationPipeline(
        CAMERA, SCREEN, pipeline_T_body_cam(CameraMount()), PipelineConfig(strategy="static_aruco")
    )
    spec = pipe.start(0.0)[0].displayed_spec
    assert spec.kind == "aruco_board"
    fb = render(spec, SCREEN)
    synth = SyntheticCamera(CAMERA, SCREEN)
    T_true = viewing_T_cam_marker(0.8, tilt_rad=0.1, yaw_rad=0.3)
    video = tmp_path / "aruco.mkv"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480), False)
    for i in range(6):
        w.write(synth.capture(fb, T_true, rng=i))
    w.release()
    rec = tmp_path / "rec"
    argv = [
        "--camera",
        str(video),
        "--calibration",
        str(rig["cal"]),
        "--display",
        "static",
        "--marker",
        "aruco",
        "--vehicle",
        "sim",
        "--control",
        "landing-target",
        "--pace",
        "fast",
        "--record",
        str(rec),
    ]
    rc, summary = run_json(argv, capsys)
    assert rc == 0 and summary["paired"] == 6
    R_body_marker_true = CameraMount().R_body_cam @ T_true[:3, :3]
    for row in results(rec):
        msg = row["vehicle_message"]
        R = R_from_quaternion_wxyz(np.array(msg["q_wxyz"]))
        angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ R_body_marker_true) - 1) / 2, -1, 1)))
        assert angle < 2.0, f"LANDING_TARGET q is {angle:.2f} deg off the true orientation"
        p = CameraMount().R_body_cam @ T_true[:3, 3]
        np.testing.assert_allclose([msg["x_m"], msg["y_m"], msg["z_m"]], p, atol=0.02)


def test_replay_reads_hub_events_and_refuses_malformed_ones(rig, tmp_path, capsys):
    rec = tmp_path / "rec"
    argv = [
        "--camera",
        str(rig["video"]),
        "--calibration",
        str(rig["cal"]),
        "--display",
        "static",
        "--pace",
        "fast",
        "--record",
        str(rec),
        "--max-frames",
        "4",
    ]
    rc, _ = run_json(argv, capsys)
    assert rc == 0
    timeline = rec / "timeline.jsonl"
    good = timeline.read_text()
    disconnect = {
        "kind": "event",
        "frame": 2,
        "type": "DisplayDisconnected",
        "fields": {"display_id": "tablet", "session_id": "s1", "t_s": 1.0},
    }
    timeline.write_text(good + json.dumps(disconnect) + "\n")
    rc, replay = run_json(["--camera", str(rec)], capsys)
    assert rc == 0 and replay["replay_mismatches"] == []
    broken = {"kind": "event", "frame": 2, "type": "ShowDisplayed", "fields": {"seq": 1}}
    timeline.write_text(good + json.dumps(broken) + "\n")
    assert station_main(["run", "--camera", str(rec)]) == 2
    assert "recorded ShowDisplayed event is malformed" in capsys.readouterr().err
    (rec / "frames.jsonl").write_text("{not json\n")
    assert station_main(["run", "--camera", str(rec)]) == 2
    assert "frames.jsonl:1: not JSON" in capsys.readouterr().err


def test_run_takes_the_search_policy_and_refuses_a_bad_one(rig, capsys):
    base = ["--camera", str(rig["video"]), "--calibration", str(rig["cal"]), "--display", "static"]
    rc, summary = run_json([*base, "--search-policy", "abort", "--search-timeout-s", "12"], capsys)
    assert rc == 0
    assert summary["search"]["configured"] is True and summary["search"]["policy"] == "abort"
    # Off by default: a real vehicle flies no pattern it was not asked for.
    rc, summary = run_json(base, capsys)
    assert rc == 0 and summary["search"] == {"configured": False}
    assert summary["beacon"]["height_reports"] == 0  # no autopilot: no height report
    rc, _ = run_json([*base, "--search-policy", "strict", "--search-timeout-s", "-1"], capsys)
    assert rc == 2 and "--search-timeout-s must be > 0" in run_json.last_err
    with pytest.raises(SystemExit):
        station_main(["run", *base, "--search-policy", "sometimes"])
    assert "invalid choice: 'sometimes'" in capsys.readouterr().err
