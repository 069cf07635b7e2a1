"""Video of the camera frames with the detections drawn (cv2.VideoWriter).

MP4 (mp4v) when the OpenCV build can write it, else MJPG in an AVI. The
drawing uses ``dynmarker.vision.draw`` when it offers ``draw_detection``,
and a plain outline of the image points otherwise.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dynmarker.vision.results import Detection


def _draw_fallback(img_bgr: np.ndarray, det: Detection) -> None:
    if det.image_points_px is not None and len(det.image_points_px):
        pts = np.asarray(det.image_points_px, dtype=np.float64).reshape(-1, 2)
        colour = (0, 200, 0) if det.family == "aruco_board" else (255, 128, 0)
        for x, y in pts:
            cv2.circle(img_bgr, (int(round(x)), int(round(y))), 2, colour, -1)


def draw_detection(img_bgr: np.ndarray, det: Detection, camera=None) -> None:
    """Draw ``det`` into ``img_bgr`` in place."""
    try:
        from dynmarker.vision import draw as vdraw
    except ImportError:
        vdraw = None
    fn = getattr(vdraw, "draw_detection", None) if vdraw is not None else None
    if fn is not None:
        try:
            out = fn(img_bgr, det, camera) if camera is not None else fn(img_bgr, det)
            if isinstance(out, np.ndarray) and out.shape == img_bgr.shape:
                img_bgr[...] = out
            return
        except TypeError:
            pass
    _draw_fallback(img_bgr, det)


class FrameVideo:
    """Writes annotated frames; opens the file on the first frame (its size decides)."""

    def __init__(self, path_stem: str | Path, fps: float, camera=None) -> None:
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
        img = cv2.cvtColor(np.asarray(image_gray, dtype=np.uint8), cv2.COLOR_GRAY2BGR)
        for det in detections:
            draw_detection(img, det, self.camera)
        if text:
            cv2.putText(img, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 255), 1)
        if self._writer is None:
            self._open((img.shape[1], img.shape[0]))
        assert self._writer is not None
        self._writer.write(img)
        self.n_frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
