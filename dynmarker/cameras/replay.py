"""Reading a recorded run folder (see ``dynmarker.station.recording``) back as a camera.

``ReplayCamera`` has the reader interface of ``CameraReader`` (start, read,
close), hands out every recorded frame in order with its *recorded* capture
and arrival times, and never drops one: a replay must see what the live run
saw. ``load_run`` gives the display timeline and the per-frame results the
live run logged, for the run loop to replay and compare against.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2

from dynmarker.cameras.capture import CameraOpenError, Frame
from dynmarker.station.recording import FRAMES, META, RESULTS, TIMELINE, camera_from_json


def is_run_folder(path: str | Path) -> bool:
    p = Path(path)
    return p.is_dir() and (p / FRAMES).is_file()


def _read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{n}: not JSON: {exc.msg}") from None
    return out


@dataclass(frozen=True)
class RecordedRun:
    folder: Path
    meta: dict
    frames: list[dict]
    timeline: list[dict]
    results: list[dict]

    @property
    def camera(self):
        if "camera" not in self.meta:
            raise ValueError(f"{self.folder / META}: no 'camera' entry")
        return camera_from_json(self.meta["camera"])


def load_run(folder: str | Path) -> RecordedRun:
    p = Path(folder)
    if not is_run_folder(p):
        raise ValueError(f"{p} is not a recorded run folder (no {FRAMES})")
    meta_path = p / META
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.is_file() else {}
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta_path}: not JSON: {exc.msg}") from None
    frames = _read_jsonl(p / FRAMES)
    for n, f in enumerate(frames, 1):
        for key in ("index", "file", "t_capture_s"):
            if key not in f:
                raise ValueError(f"{p / FRAMES}:{n}: missing field {key!r}")
    return RecordedRun(p, meta, frames, _read_jsonl(p / TIMELINE), _read_jsonl(p / RESULTS))


class ReplayCamera:
    """A recorded run's frames, in order, with their recorded times. Never drops."""

    def __init__(self, folder: str | Path) -> None:
        self.run = load_run(folder)
        self.folder = self.run.folder
        self._i = 0
        self.latency_s = 0.0  # recorded capture times already include it
        self.frames_dropped = 0
        self.frames_delivered = 0
        self.fps = 0.0
        self.size_px = (0, 0)
        self._started = False

    class _Source:
        kind = "replay"
        live = False

        def __init__(self, folder: Path) -> None:
            self.target = str(folder)

        def __str__(self) -> str:
            return f"replay {self.target}"

    @property
    def source(self) -> ReplayCamera._Source:
        return ReplayCamera._Source(self.folder)

    def __enter__(self) -> ReplayCamera:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        """Check that there are frames (raises CameraOpenError); ``start`` is the same."""
        self.start()

    def start(self) -> None:
        if not self.run.frames:
            raise CameraOpenError(f"recorded run {self.folder} has no frames")
        self._started = True
        cam = self.run.meta.get("camera", {})
        self.size_px = (int(cam.get("width_px", 0)), int(cam.get("height_px", 0)))

    def read(self, timeout_s: float | None = None) -> Frame | None:
        if not self._started:
            raise RuntimeError("ReplayCamera.read() before start()")
        if self._i >= len(self.run.frames):
            return None
        rec = self.run.frames[self._i]
        self._i += 1
        path = self.folder / rec["file"]
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise CameraOpenError(f"recorded frame {path} is missing or unreadable")
        self.frames_delivered += 1
        t_capture_s = float(rec["t_capture_s"])
        return Frame(
            image=image,
            t_capture_s=t_capture_s,
            t_arrival_s=float(rec.get("t_arrival_s", t_capture_s)),
            index=int(rec["index"]),
        )

    def close(self) -> None:
        self._started = False
