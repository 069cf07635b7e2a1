"""``dynmarker-station run --display web`` over real sockets: the station server in the run
process, a real headless display agent process, the operator page, then a replay."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import cv2
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.station.pipeline import PipelineConfig, StationPipeline
from dynmarker.station.run import pipeline_T_body_cam
from dynmarker.vehicles.landing_target import CameraMount

BIN = Path(sys.executable).parent
CAMERA = preset("640x480")
# The agent's screen: a 9.7" 2048x1536 tablet.
SCREEN = ScreenGeometry(width_px=2048, height_px=1536, px_per_mm=10.4)
N_FRAMES = 48


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    d = tmp_path_factory.mktemp("web")
    pipe = StationPipeline(CAMERA, SCREEN, pipeline_T_body_cam(CameraMount()), PipelineConfig())
    spec = pipe.start(0.0)[0].displayed_spec  # what the station shows first on this screen
    fb = render(spec, SCREEN)
    synth = SyntheticCamera(CAMERA, SCREEN)
    video = d / "hover.mkv"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480), False)
    for i in range(N_FRAMES):
        w.write(synth.capture(fb, viewing_T_cam_marker(2.4, tilt_rad=0.05), rng=i))
    w.release()
    cal = d / "camera.yaml"
    fs = cv2.FileStorage(str(cal), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", CAMERA.K)
    fs.write("distortion_coefficients", CAMERA.dist.reshape(1, -1))
    fs.release()
    return {"dir": d, "video": video, "cal": cal}


def test_web_display_with_a_real_headless_agent_then_replay(rig, tmp_path):
    rec = tmp_path / "rec"
    station = subprocess.Popen(
        [
            str(BIN / "dynmarker-station"),
            "run",
            "--camera",
            str(rig["video"]),
            "--calibration",
            str(rig["cal"]),
            "--display",
            "web",
            "--port",
            "0",
            "--no-qr",
            "--display-timeout-s",
            "30",
            "--vehicle",
            "sim",
            "--control",
            "velocity",
            "--record",
            str(rec),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "DYNMARKER_TOKEN": "t0ken-for-tests"},
    )
    agent = None
    try:
        agent_url = None
        deadline = time.monotonic() + 30
        lines = []
        while agent_url is None and time.monotonic() < deadline:
            line = station.stderr.readline()
            assert line, f"station exited early: {''.join(lines)}"
            lines.append(line)
            m = re.search(r"--url '(ws://[^']+)'", line)
            agent_url = m.group(1) if m else None
        assert agent_url and "token=t0ken-for-tests" in agent_url, "the token came from the env"
        port = int(re.search(r":(\d+)/ws/display", agent_url).group(1))
        agent = subprocess.Popen(
            [
                str(BIN / "dynmarker-display"),
                "--url",
                agent_url,
                "--screen",
                "2048x1536",
                "--ppmm",
                "10.4",
                "--refresh-hz",
                "60",
                "--no-reconnect",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        # While the video plays, the operator page shows the camera and the detections.
        state = {}
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not state.get("detection", {}).get("found"):
            try:
                # The operator routes need the token (the display's, by default).
                with urllib.request.urlopen(
                    f"http://127.0.0.1:{port}/operator/state.json?token=t0ken-for-tests",
                    timeout=2,
                ) as r:
                    state = json.loads(r.read())
            except OSError:
                pass
            time.sleep(0.05)
        assert state["detection"]["found"], state
        assert state["marker"]["commanded"]["spec"]["kind"] == "whycon"
        out, err = station.communicate(timeout=60)
        assert station.returncode == 0, err
    finally:
        for p in (station, agent):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(timeout=10)
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["frames"] >= 10 and summary["paired"] >= 10
    assert summary["marker_changes"] >= 1
    timeline = [json.loads(x) for x in (rec / "timeline.jsonl").read_text().splitlines()]
    displayed = [e for e in timeline if e.get("type") == "ShowDisplayed"]
    assert displayed and displayed[0]["fields"]["config_id"] == 0
    assert displayed[0]["fields"]["tb_s"] >= displayed[0]["fields"]["t0_s"]
    meta = json.loads((rec / "meta.json").read_text())
    assert meta["display"] == "web"
    assert meta["screen"] == {"width_px": 2048, "height_px": 1536, "px_per_mm": 10.4}

    replay = subprocess.run(
        [str(BIN / "dynmarker-station"), "run", "--camera", str(rec), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert replay.returncode == 0, replay.stdout + replay.stderr
    r = json.loads(replay.stdout.strip().splitlines()[-1])
    assert r["replay_compared"] == summary["frames"] and r["replay_mismatches"] == []


def test_no_display_connecting_is_a_clear_error(rig):
    done = subprocess.run(
        [
            str(BIN / "dynmarker-station"),
            "run",
            "--camera",
            str(rig["video"]),
            "--calibration",
            str(rig["cal"]),
            "--port",
            "0",
            "--no-qr",
            "--display-timeout-s",
            "0.5",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "no display connected within 0.5 s" in done.stderr
    assert "/display?token=" in done.stderr
