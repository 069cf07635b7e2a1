"""The threaded camera reader on real sources: lossless video files, and a real HTTP
MJPEG camera that dies or freezes mid-stream."""

from __future__ import annotations

import importlib.util
import pathlib
import time

import cv2
import numpy as np
import pytest

from dynmarker.cameras.capture import (
    CameraOpenError,
    CameraReader,
    CameraStoppedError,
    parse_camera_source,
)

_spec = importlib.util.spec_from_file_location(
    "mjpeg_http", pathlib.Path(__file__).with_name("mjpeg_http.py")
)
mjpeg_http = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mjpeg_http)

W, H = 160, 120


def numbered_frame(i: int) -> np.ndarray:
    """A frame whose pixels name its index (robust to JPEG: big flat blocks)."""
    img = np.full((H, W), 40, np.uint8)
    img[:, : W // 2] = 20 + 10 * (i % 20)
    rng = np.random.default_rng(i)
    img[H // 2 :, W // 2 :] = rng.integers(0, 255, (H - H // 2, W - W // 2), dtype=np.uint8)
    return img


@pytest.fixture(scope="module")
def video_file(tmp_path_factory) -> tuple[pathlib.Path, list[np.ndarray]]:
    path = tmp_path_factory.mktemp("video") / "numbered.mkv"
    frames = [numbered_frame(i) for i in range(24)]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (W, H), False)
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    return path, frames


def test_parse_sources(tmp_path):
    f = tmp_path / "a.mp4"
    f.write_bytes(b"x")
    assert parse_camera_source("0").kind == "device"
    assert parse_camera_source("0").target == 0
    assert parse_camera_source("/dev/video2").kind == "device"
    assert parse_camera_source("rtsp://10.0.0.2:8554/cam").kind == "url"
    assert parse_camera_source("http://x/stream.mjpg").kind == "url"
    assert parse_camera_source("v4l2src ! videoconvert ! appsink").kind == "gstreamer"
    assert parse_camera_source(str(f)).kind == "file"
    assert not parse_camera_source(str(f)).live and parse_camera_source("0").live
    with pytest.raises(ValueError, match="no such file"):
        parse_camera_source(str(tmp_path / "missing.mp4"))
    with pytest.raises(ValueError, match="not a recorded run"):
        parse_camera_source(str(tmp_path))
    with pytest.raises(ValueError, match="empty camera source"):
        parse_camera_source(" ")


def test_file_every_frame_in_order_with_capture_times(video_file):
    path, frames = video_file
    t0 = time.monotonic()
    with CameraReader(str(path), latency_s=0.120, pace=False, drop_frames=False) as cam:
        assert cam.size_px == (W, H) and cam.fps == pytest.approx(30.0)
        got = []
        while (f := cam.read(timeout_s=5.0)) is not None:
            got.append(f)
    assert [f.index for f in got] == list(range(len(frames)))
    for f, expected in zip(got, frames, strict=True):
        np.testing.assert_array_equal(f.image, expected)  # FFV1 is lossless
        assert f.t_capture_s == pytest.approx(f.t_arrival_s - 0.120)
        assert t0 <= f.t_arrival_s <= time.monotonic()
    assert cam.frames_dropped == 0


def test_paced_file_plays_like_a_camera(video_file):
    path, frames = video_file
    t0 = time.monotonic()
    with CameraReader(str(path), drop_frames=False) as cam:
        n = 0
        while cam.read(timeout_s=5.0) is not None:
            n += 1
    # 24 frames at 30 fps cannot arrive in less than 23 frame periods.
    assert n == len(frames)
    assert time.monotonic() - t0 >= 23 / 30.0 * 0.95


def test_an_opened_file_plays_only_from_start(video_file):
    # ``run`` opens the camera first (a bad one fails before anything is sent) and plays
    # a file once the display shows the marker: opening must not start the clock.
    path, frames = video_file
    cam = CameraReader(str(path), drop_frames=False)
    try:
        cam.open()
        assert cam.size_px == (W, H) and cam.fps == pytest.approx(30.0)
        with pytest.raises(RuntimeError, match="before start"):
            cam.read(timeout_s=0.1)
        time.sleep(0.3)  # nine frame periods: a file playing since open() would be far on
        t_start = time.monotonic()
        cam.start()
        cam.start()  # once: a second start neither restarts nor doubles the reader
        got = []
        while (f := cam.read(timeout_s=5.0)) is not None:
            got.append(f)
    finally:
        cam.close()
    assert [f.index for f in got] == list(range(len(frames)))
    # Frame k arrives (k + 1) periods after start, paced from start, not from open.
    for f in got:
        assert f.t_arrival_s >= t_start + (f.index + 1) / 30.0 * 0.95
    np.testing.assert_array_equal(got[0].image, frames[0])


def test_slow_consumer_gets_the_newest_frame(video_file):
    path, frames = video_file
    with CameraReader(str(path), pace=True) as cam:
        got = []
        while (f := cam.read(timeout_s=5.0)) is not None:
            got.append(f)
            time.sleep(0.1)  # perception 3x slower than the camera
    idx = [f.index for f in got]
    assert idx == sorted(set(idx)), "frames come out newest-first, never repeated"
    assert len(got) < len(frames) and cam.frames_dropped > 0
    assert cam.frames_dropped + len(got) == len(frames)
    for f in got:
        np.testing.assert_array_equal(f.image, frames[f.index])


def test_open_failures_are_clear(tmp_path):
    bogus = tmp_path / "not_a_video.mp4"
    bogus.write_text("this is not a video")
    with pytest.raises(CameraOpenError, match="cannot open camera source file"):
        CameraReader(str(bogus)).start()
    with pytest.raises(CameraOpenError, match="cannot open camera source device 97"):
        CameraReader("97").start()
    with pytest.raises(CameraOpenError, match="cannot open camera source url"):
        CameraReader("http://127.0.0.1:9/none.mjpg").start()
    with pytest.raises(ValueError, match="latency_s"):
        CameraReader("0", latency_s=-1)


def test_http_camera_that_dies_mid_stream_raises():
    cam_server = mjpeg_http.MjpegCamera(numbered_frame, 10, then="close")
    try:
        with CameraReader(cam_server.url, drop_frames=False) as cam:
            n = 0
            with pytest.raises(CameraStoppedError, match="stopped delivering frames after 10"):
                while True:
                    f = cam.read(timeout_s=5.0)
                    assert f is not None
                    assert abs(float(f.image[:, : W // 2].mean()) - (20 + 10 * f.index)) < 3
                    n += 1
            assert n == 10
    finally:
        cam_server.close()


def test_http_camera_that_freezes_raises_after_the_stall_timeout():
    cam_server = mjpeg_http.MjpegCamera(numbered_frame, 3, then="stall")
    try:
        cam = CameraReader(cam_server.url, stall_timeout_s=0.5)
        cam.start()
        try:
            seen = 0
            with pytest.raises(CameraStoppedError, match=r"no frame for 0\.\d s"):
                while True:
                    if cam.read(timeout_s=5.0) is not None:
                        seen += 1
            assert 1 <= seen <= 3
        finally:
            cam_server.release.set()
            cam.close()
    finally:
        cam_server.close()


def test_gstreamer_pipeline_without_gstreamer_says_so():
    has_gst = "GStreamer:                   YES" in cv2.getBuildInformation()
    if has_gst:
        pytest.skip("this OpenCV has GStreamer: the pipeline would open")
    with pytest.raises(CameraOpenError, match="built without GStreamer"):
        CameraReader("videotestsrc num-buffers=3 ! videoconvert ! appsink").start()
