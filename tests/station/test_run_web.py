"""``dynmarker-station run --display web`` over real sockets: the station server in the run
process, a real headless display agent process, the operator page, then a replay; and a
display that never shows the first marker (a frozen page, a refusal) is a clear error."""

from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import cv2
import pytest
from websockets.asyncio.client import connect

from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.messages import Ack, Error, Hello, Pong, encode_message, parse_message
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
    # The timeline's margin around a presented time: a frame captured within it of the
    # first marker's tb may still show the blank screen, so the station never pairs it.
    return {"dir": d, "video": video, "cal": cal, "margin_s": pipe.margin_s}


def test_web_display_with_a_real_headless_agent_then_replay(rig, tmp_path):
    rec = tmp_path / "rec"
    station = subprocess.Popen(
        [*_web_run_args(rig, 30), "--display", "web", "--vehicle", "sim"]
        + ["--control", "velocity", "--record", str(rec), "--json"],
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
    # Every frame of the file was either perceived or dropped as stale (newest wins).
    assert summary["frames"] + summary["frames_dropped"] == N_FRAMES
    assert summary["marker_changes"] >= 1
    timeline = [json.loads(x) for x in (rec / "timeline.jsonl").read_text().splitlines()]
    displayed = [e for e in timeline if e.get("type") == "ShowDisplayed"]
    assert displayed and displayed[0]["fields"]["config_id"] == 0
    first = displayed[0]["fields"]
    assert first["tb_s"] >= first["t0_s"]
    # The video plays once the first marker is on screen: no frame is lost to the wait,
    # and the first frame's poll applied the ack (a replay applies it there too).
    frames = [json.loads(x) for x in (rec / "frames.jsonl").read_text().splitlines()]
    assert frames[0]["t_arrival_s"] > first["tc_s"]
    assert displayed[0]["frame"] == frames[0]["index"]
    # Paired are exactly the detected frames captured at least the margin after tb:
    # the video shows the marker in every frame, so all of them.
    results = [json.loads(x) for x in (rec / "results.jsonl").read_text().splitlines()]
    assert len(results) == summary["frames"] and all(r["detected"] for r in results)
    after_tb = [r["index"] for r in results if r["t_capture_s"] >= first["tb_s"] + rig["margin_s"]]
    paired = [r["index"] for r in results if r["T_cam_marker"] is not None]
    assert paired == after_tb and summary["paired"] == len(paired)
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


def _web_run_args(rig, display_timeout_s: float) -> list[str]:
    """``dynmarker-station run`` on the rig's video with the web display (the default)."""
    return [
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
        str(display_timeout_s),
    ]


def test_no_display_connecting_is_a_clear_error(rig):
    done = subprocess.run(
        _web_run_args(rig, 0.5),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "no display connected within 0.5 s" in done.stderr
    assert "/display?token=" in done.stderr


async def _display_that_never_shows(url: str, answer: str) -> None:
    """A display on a real socket that syncs its clock but never puts a marker on screen:
    ``freeze`` acks each show as received only (a hidden page draws nothing), ``refuse``
    answers it with spec_does_not_fit. Runs until the station closes the socket."""
    async with connect(url) as ws:
        hello = Hello(display_id="frozen", agent="headless", screen=SCREEN)
        await ws.send(encode_message(hello))
        async for text in ws:
            m = parse_message(text)
            t = time.monotonic()
            if m.type == "ping":
                pong = Pong(ping_id=m.ping_id, t1_station_s=m.t1_station_s, t2_display_s=t,
                            t3_display_s=t)  # fmt: skip
                await ws.send(encode_message(pong))
            elif m.type == "show" and answer == "freeze":
                ack = Ack(seq=m.seq, config_id=m.config_id, stage="received", t_display_s=t)
                await ws.send(encode_message(ack))
            elif m.type == "show":
                err = Error(code="spec_does_not_fit", message="needs 80 mm, 40 mm here", seq=m.seq)
                await ws.send(encode_message(err))


@pytest.mark.parametrize("answer", ["freeze", "refuse"])
def test_a_display_that_never_shows_the_first_marker_is_a_clear_error(rig, tmp_path, answer):
    rec = tmp_path / "rec"
    timeout_s = 3.0
    station = subprocess.Popen(
        [*_web_run_args(rig, timeout_s), "--record", str(rec)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        url = None
        while url is None:
            line = station.stderr.readline()
            assert line, "station exited before printing the agent URL"
            m = re.search(r"--url '(ws://[^']+)'", line)
            url = m.group(1) if m else None
        display = threading.Thread(
            target=asyncio.run, args=(_display_that_never_shows(url, answer),), daemon=True
        )
        t_connect = time.monotonic()
        display.start()
        _, err = station.communicate(timeout=60)
        waited_s = time.monotonic() - t_connect
    finally:
        if station.poll() is None:
            station.terminate()
            station.wait(timeout=10)
    assert station.returncode == 2, err
    if answer == "freeze":
        assert "waiting up to 3 s for the display to show the first marker" in err
        assert "did not show the first marker (config 0) within 3 s" in err
        assert waited_s >= timeout_s
    else:
        assert "the display refused the first marker (config 0): spec_does_not_fit" in err
        assert "waiting up to" not in err and waited_s < timeout_s
    # The video never played: not a frame was perceived or recorded.
    assert (rec / "frames.jsonl").read_text() == ""
