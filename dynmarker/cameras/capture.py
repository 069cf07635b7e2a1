"""Threaded camera reader: cv2.VideoCapture in a thread, newest frame wins.

Sources (``parse_camera_source``): a device index (``0``), a video file, an
RTSP/HTTP/UDP URL, or a GStreamer pipeline (anything containing ``!``, for
an OpenCV built with GStreamer). A recorded run folder is read by
``dynmarker.cameras.replay`` instead.

Every frame carries its capture time in station time: the arrival time
(``time.monotonic()`` when ``read()`` returned) minus the video latency,
configured (``latency_s``) or measured elsewhere and set with
``set_latency_s``. The hand-over to perception is a queue of one that drops
the oldest frame, so perception always works on the newest frame and never
on a backlog — for a live source. A video file is paced at its own frame
rate by default (it behaves like a camera); ``pace=False`` with
``drop_frames=False`` reads every frame as fast as the consumer takes them.

Failures are loud: a source that does not open raises ``CameraOpenError``
naming it; a live source that stops delivering frames (read fails, or
nothing arrives for ``stall_timeout_s``) makes ``read()`` raise
``CameraStoppedError``. Only a video *file* can end normally (``read()``
returns None).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

log = logging.getLogger(__name__)

SourceKind = Literal["device", "file", "url", "gstreamer"]


class CameraError(RuntimeError):
    """Base of camera failures."""


class CameraOpenError(CameraError):
    """The source could not be opened."""


class CameraStoppedError(CameraError):
    """A live source stopped delivering frames mid-run."""


@dataclass(frozen=True)
class CameraSource:
    kind: SourceKind
    target: int | str

    @property
    def live(self) -> bool:
        """Whether the end of frames is a failure (everything but a file)."""
        return self.kind != "file"

    def __str__(self) -> str:
        return f"{self.kind} {self.target}"


@dataclass(frozen=True)
class Frame:
    """One camera frame: grayscale uint8 (H, W), times in station seconds."""

    image: np.ndarray
    t_capture_s: float
    t_arrival_s: float
    index: int  # 0-based count of frames read from the source (gaps = dropped)


def parse_camera_source(text: str) -> CameraSource:
    """Classify ``--camera`` text. Raises ValueError with what was wrong."""
    s = str(text).strip()
    if not s:
        raise ValueError("empty camera source: give a device index, a file, a URL or a pipeline")
    if s.isdigit():
        return CameraSource("device", int(s))
    if "!" in s:
        return CameraSource("gstreamer", s)
    if "://" in s:
        return CameraSource("url", s)
    if s.startswith("/dev/video"):
        return CameraSource("device", s)
    if os.path.isdir(s):
        raise ValueError(
            f"camera source {s!r} is a directory but not a recorded run (no frames.jsonl)"
        )
    if os.path.isfile(s):
        return CameraSource("file", s)
    raise ValueError(
        f"camera source {s!r}: no such file, and not a device index, URL (rtsp://, http://)"
        " or GStreamer pipeline"
    )


def _to_gray(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img if img.dtype == np.uint8 else img.astype(np.uint8)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


class CameraReader:
    """Reads ``source`` in a background thread; ``read()`` hands out the newest frame."""

    def __init__(
        self,
        source: CameraSource | str,
        *,
        latency_s: float = 0.0,
        pace: bool | None = None,
        drop_frames: bool = True,
        width_px: int | None = None,
        height_px: int | None = None,
        fps: float | None = None,
        stall_timeout_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.source = parse_camera_source(source) if isinstance(source, str) else source
        if latency_s < 0 or not np.isfinite(latency_s):
            raise ValueError(f"latency_s must be finite and >= 0, got {latency_s}")
        if stall_timeout_s <= 0:
            raise ValueError(f"stall_timeout_s must be > 0, got {stall_timeout_s}")
        self._latency_s = float(latency_s)
        self.pace = (self.source.kind == "file") if pace is None else bool(pace)
        self.drop_frames = drop_frames
        self._size_request = (width_px, height_px)
        self._fps_request = fps
        self.stall_timeout_s = float(stall_timeout_s)
        self._clock = clock
        self._cap: cv2.VideoCapture | None = None
        self._thread: threading.Thread | None = None
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._ended = False
        self._error: CameraError | None = None
        self._stop = threading.Event()
        self._last_arrival_s: float | None = None
        self._started_s: float | None = None  # when the reader thread started
        self.frames_read = 0
        self.frames_dropped = 0
        self.frames_delivered = 0
        self.fps: float = 0.0
        self.size_px: tuple[int, int] = (0, 0)

    # -------------------------------------------------------------- life cycle
    def __enter__(self) -> CameraReader:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_latency_s(self, latency_s: float) -> None:
        """Use a measured video latency for the frames read from now on."""
        if latency_s < 0 or not np.isfinite(latency_s):
            raise ValueError(f"latency_s must be finite and >= 0, got {latency_s}")
        self._latency_s = float(latency_s)

    @property
    def latency_s(self) -> float:
        return self._latency_s

    def open(self) -> None:
        """Open the source (raises CameraOpenError); no frame is read until ``start``.

        Separate from ``start`` so a run can fail on a bad camera before it sends
        anything, yet begin a video file's playback only once it is ready for it.
        Opening twice is a no-op.
        """
        if self._cap is not None:
            return
        src = self.source
        if src.kind == "gstreamer":
            cap = cv2.VideoCapture(src.target, cv2.CAP_GSTREAMER)
        elif src.kind == "file":
            if not os.path.isfile(src.target):
                raise CameraOpenError(f"camera source {src.target!r}: no such file")
            cap = cv2.VideoCapture(src.target)
        else:
            cap = cv2.VideoCapture(src.target)
        if not cap.isOpened():
            cap.release()
            hint = ""
            if src.kind == "gstreamer" and "GStreamer:                   NO" in (
                cv2.getBuildInformation()
            ):
                hint = " (this OpenCV is built without GStreamer)"
            raise CameraOpenError(f"cannot open camera source {src}{hint}")
        w, h = self._size_request
        if w:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
        if h:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
        if self._fps_request:
            cap.set(cv2.CAP_PROP_FPS, self._fps_request)
        if src.kind == "device":
            # Ask the driver for a minimal buffer: stale frames are latency.
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.size_px = (
            int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
        self._cap = cap

    def start(self) -> None:
        """Open the source if it is not open yet, and start the reader thread (once)."""
        self.open()
        if self._thread is not None:
            return
        self._stop.clear()
        self._started_s = self._clock()
        self._thread = threading.Thread(target=self._run, name="camera-reader", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=3.0)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    # ---------------------------------------------------------------- consumer
    def read(self, timeout_s: float | None = None) -> Frame | None:
        """The newest frame not handed out yet; blocks until one arrives.

        Returns None when a file ended (or on ``timeout_s`` with nothing new);
        raises CameraStoppedError when a live source failed or stalled.
        """
        if self._started_s is None:
            raise RuntimeError("CameraReader.read() before start()")
        deadline = None if timeout_s is None else self._clock() + timeout_s
        with self._cond:
            while True:
                if self._latest is not None:
                    frame, self._latest = self._latest, None
                    self.frames_delivered += 1
                    self._cond.notify_all()  # a non-dropping producer waits for this
                    return frame
                if self._error is not None:
                    raise self._error
                if self._ended:
                    return None
                now = self._clock()
                last = self._last_arrival_s if self._last_arrival_s is not None else self._started_s
                if self.source.live and now - last > self.stall_timeout_s:
                    self._error = CameraStoppedError(
                        f"camera {self.source}: no frame for {now - last:.1f} s"
                        f" (stall timeout {self.stall_timeout_s:.1f} s)"
                    )
                    raise self._error
                wait = 0.05
                if deadline is not None:
                    if now >= deadline:
                        return None
                    wait = min(wait, deadline - now)
                self._cond.wait(wait)

    # ---------------------------------------------------------------- producer
    def _run(self) -> None:
        period_s = 1.0 / self.fps if (self.pace and self.fps > 0) else 0.0
        next_due = self._clock()
        index = 0
        try:
            while not self._stop.is_set():
                ok, img = self._cap.read()
                t_arrival = self._clock()
                if not ok or img is None:
                    with self._cond:
                        if self.source.live:
                            self._error = CameraStoppedError(
                                f"camera {self.source} stopped delivering frames after"
                                f" {index} frame(s)"
                            )
                            log.error("%s", self._error)
                        self._ended = True
                        self._cond.notify_all()
                    return
                if period_s:
                    # A file plays like a camera: one frame per period, arriving "now".
                    next_due += period_s
                    delay = next_due - self._clock()
                    if delay > 0:
                        self._stop.wait(delay)
                    t_arrival = self._clock()
                frame = Frame(_to_gray(img), t_arrival - self._latency_s, t_arrival, index)
                index += 1
                with self._cond:
                    if not self.drop_frames:
                        while self._latest is not None and not self._stop.is_set():
                            self._cond.wait(0.05)
                    if self._latest is not None:
                        self.frames_dropped += 1
                    self._latest = frame
                    self._last_arrival_s = t_arrival
                    self.frames_read = index
                    self._cond.notify_all()
        except Exception as exc:  # a backend exception must reach the consumer, not vanish
            with self._cond:
                self._error = CameraStoppedError(f"camera {self.source} failed: {exc}")
                self._ended = True
                self._cond.notify_all()
