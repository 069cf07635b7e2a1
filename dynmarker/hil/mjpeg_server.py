"""An MJPEG-over-HTTP camera (multipart/x-mixed-replace, as IP cameras serve it).

``publish(jpeg)`` hands the newest frame to every connected client; a client
that is slower than the camera skips frames (newest wins), as a real camera
does. ``close()`` ends every stream: the station sees its camera stop.
"""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

PATH = "/stream.mjpg"


class MjpegServer:
    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._cond = threading.Condition()
        self._jpeg: bytes | None = None
        self._seq = 0
        self._closed = False
        self.n_clients = 0
        self.n_frames_sent = 0
        srv = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (http.server API)
                if self.path.split("?")[0] != PATH:
                    self.send_error(404, f"the stream is at {PATH}")
                    return
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                srv.n_clients += 1
                seen = 0
                try:
                    while True:
                        with srv._cond:
                            srv._cond.wait_for(lambda s=seen: srv._closed or srv._seq != s, 1.0)
                            if srv._closed:
                                return
                            if srv._seq == seen:
                                continue
                            seen, jpeg = srv._seq, srv._jpeg
                        head = b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n"
                        self.wfile.write(head % len(jpeg) + jpeg + b"\r\n")
                        self.wfile.flush()
                        srv.n_frames_sent += 1
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args) -> None:
                pass

        self.server = ThreadingHTTPServer((host, port), Handler)
        self.server.daemon_threads = True
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self._thread.start()
        self.url = f"http://{host}:{self.server.server_address[1]}{PATH}"

    def publish(self, jpeg: bytes) -> None:
        with self._cond:
            self._jpeg = jpeg
            self._seq += 1
            self._cond.notify_all()

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self.server.shutdown()
        self.server.server_close()
