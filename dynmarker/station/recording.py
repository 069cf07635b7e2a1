"""Recording a real run so that replaying it reproduces its detections and commands.

A run folder holds::

    meta.json        camera model (K, dist, size), screen, marker, options
    frames/          every processed camera frame, lossless PNG (grey)
    frames.jsonl     one line per frame: index, file, t_capture_s, t_arrival_s
    timeline.jsonl   the display timeline: one line per marker change with
                     config_id, spec, t0_s (show sent), tb_s (on screen, station
                     time, once known) and tc_s (displayed-ack received)
    results.jsonl    one line per frame: what perception found and what was
                     commanded (pose, config, velocity, vehicle message kind)

PNG because replay must feed perception the very pixels it saw live (a
lossy re-encode would move edges, and with them the poses). Times are
station time (``time.monotonic()`` seconds) of the recording run; replay
uses them as they are.
"""

from __future__ import annotations

import json
import math
import queue
import threading
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dynmarker.geometry.camera import CameraModel

FORMAT_VERSION = 1
META = "meta.json"
FRAMES = "frames.jsonl"
TIMELINE = "timeline.jsonl"
RESULTS = "results.jsonl"
FRAME_DIR = "frames"


def jsonable(obj: Any) -> Any:
    """numpy arrays, dataclasses and pydantic models to plain JSON values (NaN -> None)."""
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "model_dump"):
        return jsonable(obj.model_dump(mode="json"))
    if is_dataclass(obj) and not isinstance(obj, type):
        return jsonable(asdict(obj))
    return str(obj)


def camera_to_json(camera: CameraModel) -> dict:
    return {
        "name": camera.name,
        "width_px": camera.width_px,
        "height_px": camera.height_px,
        "K": camera.K.tolist(),
        "dist": camera.dist.tolist(),
    }


def camera_from_json(d: dict) -> CameraModel:
    try:
        return CameraModel(
            width_px=int(d["width_px"]),
            height_px=int(d["height_px"]),
            K=np.array(d["K"], dtype=np.float64),
            dist=np.array(d["dist"], dtype=np.float64),
            name=str(d.get("name", "recorded")),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"recorded camera model is malformed: {exc}") from exc


class RunRecorder:
    """Writes a run folder as the run goes. Thread-safe; ``close()`` flushes.

    PNG encoding (~15 ms for 640×480 on a small machine) happens in a writer
    thread, so recording does not halve the frame rate perception keeps up
    with. Its queue is bounded: if the disk falls behind by ``queue_frames``
    frames, ``frame()`` waits (a recording must be complete to replay).
    """

    def __init__(
        self,
        folder: str | Path,
        *,
        camera: CameraModel,
        meta: dict | None = None,
        queue_frames: int = 64,
    ):
        self.folder = Path(folder)
        if (self.folder / FRAMES).exists():
            raise ValueError(f"{self.folder} already holds a recording; pick an empty folder")
        (self.folder / FRAME_DIR).mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        full_meta = {"format_version": FORMAT_VERSION, "camera": camera_to_json(camera)}
        full_meta.update(meta or {})
        (self.folder / META).write_text(json.dumps(jsonable(full_meta), indent=2) + "\n")
        self._frames = open(self.folder / FRAMES, "a", encoding="utf-8")  # noqa: SIM115
        self._timeline = open(self.folder / TIMELINE, "a", encoding="utf-8")  # noqa: SIM115
        self._results = open(self.folder / RESULTS, "a", encoding="utf-8")  # noqa: SIM115
        self.frames_written = 0
        self.frames_waited = 0  # frame() calls that found the writer queue full
        self._queue: queue.Queue = queue.Queue(maxsize=queue_frames)
        self._write_error: OSError | None = None
        self._writer = threading.Thread(target=self._write_pngs, name="recorder", daemon=True)
        self._writer.start()

    def _write_pngs(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            path, image = item
            # PNG level 1: lossless, and the cheapest level that still compresses.
            if not cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                self._write_error = OSError(f"cannot write {path}")

    def frame(self, index: int, image: np.ndarray, t_capture_s: float, t_arrival_s: float) -> None:
        """Record one frame (the image must not be modified afterwards)."""
        if self._write_error is not None:
            raise self._write_error
        name = f"{FRAME_DIR}/{index:06d}.png"
        if self._queue.full():
            self.frames_waited += 1
        self._queue.put((self.folder / name, image))
        line = {
            "index": index,
            "file": name,
            "t_capture_s": t_capture_s,
            "t_arrival_s": t_arrival_s,
        }
        with self._lock:
            self._frames.write(json.dumps(jsonable(line)) + "\n")
            self.frames_written += 1

    def display_event(self, record: dict) -> None:
        """One timeline entry: config_id, spec, t0_s, tb_s, tc_s (None while unknown)."""
        with self._lock:
            self._timeline.write(json.dumps(jsonable(record)) + "\n")

    def result(self, record: dict) -> None:
        with self._lock:
            self._results.write(json.dumps(jsonable(record)) + "\n")

    def close(self) -> None:
        if self._writer.is_alive():
            self._queue.put(None)
            self._writer.join()
        with self._lock:
            for f in (self._frames, self._timeline, self._results):
                if not f.closed:
                    f.close()
