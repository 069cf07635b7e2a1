"""A real HTTP MJPEG camera for tests (multipart/x-mixed-replace, like an IP camera):
it streams ``n_frames`` JPEG frames and then either closes the connection (a camera
that dies) or stalls with the connection open (a camera that freezes)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np


class MjpegCamera:
    def __init__(
        self,
        frame_at: Callable[[int], np.ndarray],
        n_frames: int,
        *,
        fps: float = 30.0,
        then: str = "close",
    ) -> None:
        if then not in ("close", "stall"):
            raise ValueError(then)
        self.release = threading.Event()
        cam = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (http.server API)
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                try:
                    for i in range(n_frames):
                        ok, buf = cv2.imencode(".jpg", frame_at(i), [cv2.IMWRITE_JPEG_QUALITY, 95])
                        head = b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n"
                        self.wfile.write(head % len(buf))
                        self.wfile.write(buf.tobytes() + b"\r\n")
                        self.wfile.flush()
                        time.sleep(1.0 / fps)
                    if then == "stall":
                        cam.release.wait(10.0)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/stream.mjpg"

    def close(self) -> None:
        self.release.set()
        self.server.shutdown()
        self.server.server_close()
