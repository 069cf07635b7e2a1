"""Video of the camera frames with the detections drawn (cv2.VideoWriter).

MP4 (mp4v) when the OpenCV build can write it, else MJPG in an AVI. The
drawing is ``dynmarker.vision.draw.draw_detections``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dynmarker.geometry.camera import CameraModel
from dynmarker.vision.draw import draw_detections
from dynmarker.vision.results import Detection


class FrameVideo:
    """Writes annotated frames; opens the file on the first frame (its size decides)."""

    def __init__(self, path_stem: str | Path, fps: float, camera: CameraModel) -> None:
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.path_stem = Path(path_stem)
        self.fps = float(fps)
        self.camera = camera
        self.path: Path | None = None
        self._writer: cv2.VideoWriter | None = None
        self.n_frames = 0

    def _open(self, size: tuple[int, int]) -> None:
        for ext, fourcc in ((".mp4", "mp4v"), (".avi", "MJPG")):
            path = self.path_stem.with_suffix(ext)
            w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), self.fps, size)
            if w.isOpened():
                self._writer, self.path = w, path
                return
            w.release()
        raise RuntimeError(f"OpenCV cannot write a video at {self.path_stem} (mp4v nor MJPG)")

    def add(self, image_gray: np.ndarray, detections: list[Detection], text: str = "") -> None:
        img = draw_detections(
            np.asarray(image_gray, dtype=np.uint8), detections, self.camera, status=text or None
        )
        if self._writer is None:
            self._open((img.shape[1], img.shape[0]))
        assert self._writer is not None
        self._writer.write(img)
        self.n_frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
