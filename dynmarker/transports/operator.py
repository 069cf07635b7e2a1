"""What the operator page at / shows, and the routes that stream it.

Whoever runs the loop (the simulator, ``dynmarker-station run``) publishes to
an ``OperatorFeed``: camera JPEGs, detections, the marker commanded and
displayed, the pose, the controller's state, each marker change with its
measured delays, and the landing plot when a run ends. Publishing never
blocks and is safe from any thread (detection runs in a pool); only the
newest camera frame is kept, a slow page skips frames.

Routes (added by ``add_operator_routes``):

* ``/ws/operator``: WebSocket. First a ``snapshot`` text message with the
  latest of everything, then one JSON text per update
  (``{"type": "detection" | "marker" | "pose" | "state" | "change" |
  "run_end" | "frame", ...}``); a ``frame`` text (its metadata) is followed
  by one binary message, the JPEG.
* ``/camera.mjpg``: the camera as multipart MJPEG, for any viewer.
* ``/operator/state.json``: the snapshot as JSON. ``/operator/plot.png``: the
  landing plot (404 before a run ends).

Every route needs the operator token (``?token=`` or ``Authorization:
Bearer``) and a browser Origin of the station's own (see
``transports.http_auth``): the camera shows where the vehicle is and what the
station detects. The WebSocket refuses after the upgrade with a close code
(4401 token, 4403 Origin) a page can read; the HTTP routes with 401 / 403.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from aiohttp import WSMsgType, web

from dynmarker.protocol import close_codes
from dynmarker.transports.http_auth import operator_refusal, require_operator
from dynmarker.vision.results import Detection

#: Marker changes kept for the timeline (the page shows the most recent ones).
TIMELINE_LENGTH = 200


def _jsonable(value: Any) -> Any:
    """Plain JSON types: numpy arrays and scalars to lists and floats, NaN/inf to None."""
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "model_dump"):  # pydantic models: marker specs, screen geometry
        return _jsonable(value.model_dump(mode="json"))
    return value


def detection_to_json(detection: Detection) -> dict[str, Any]:
    """A detection as the operator page draws it: image points, position, yaw, quality."""
    T = np.asarray(detection.T_cam_marker, dtype=np.float64)
    R = T[:3, :3]
    # Yaw of the marker's x axis about the camera's optical axis, for a heading readout.
    yaw_rad = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return _jsonable(
        {
            "t_capture_s": detection.t_capture_s,
            "family": detection.family,
            "config_id": detection.config_id,
            "t_cam_marker_m": T[:3, 3],
            "distance_m": detection.distance_m,
            "yaw_rad": yaw_rad if detection.yaw_observable else None,
            "yaw_observable": detection.yaw_observable,
            "quality": detection.quality,
            "reprojection_error_px": detection.reprojection_error_px,
            "markers_used": list(detection.markers_used),
            "image_points_px": detection.image_points_px,
            "diameter_ratio": detection.diameter_ratio,
        }
    )


class _Subscriber:
    """One page: latest-wins slots per kind, plus timeline entries in order."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.wake = asyncio.Event()
        self.latest: dict[str, dict[str, Any]] = {}
        self.changes: list[dict[str, Any]] = []
        self.frame: tuple[dict[str, Any], bytes] | None = None


class _MjpegViewer:
    """One /camera.mjpg stream: woken on each new frame, ended at shutdown."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.wake = asyncio.Event()
        self.closing = False


class OperatorFeed:
    """The operator page's data. All ``publish_*`` methods are thread-safe and never block."""

    def __init__(self, timeline_length: int = TIMELINE_LENGTH, clock=time.monotonic) -> None:
        self._lock = threading.Lock()
        self._clock = clock
        self._latest: dict[str, dict[str, Any]] = {}
        self._timeline: deque[dict[str, Any]] = deque(maxlen=timeline_length)
        self._frame: tuple[dict[str, Any], bytes] | None = None
        self._frame_seq = 0
        self._plot_png: bytes | None = None
        self._subscribers: set[_Subscriber] = set()
        self._mjpeg_viewers: set[_MjpegViewer] = set()

    # --- publishing (any thread) ---------------------------------------------

    def publish_frame(
        self,
        jpeg: bytes,
        t_capture_s: float,
        width_px: int | None = None,
        height_px: int | None = None,
    ) -> None:
        """A camera frame, already JPEG-encoded; captured at ``t_capture_s`` (station time)."""
        if not isinstance(jpeg, (bytes, bytearray, memoryview)) or bytes(jpeg[:2]) != b"\xff\xd8":
            raise ValueError("publish_frame needs JPEG bytes (starting FF D8)")
        with self._lock:
            self._frame_seq += 1
            meta = _jsonable(
                {
                    "type": "frame",
                    "frame_seq": self._frame_seq,
                    "t_capture_s": t_capture_s,
                    "width_px": width_px,
                    "height_px": height_px,
                    "n_bytes": len(jpeg),
                }
            )
            self._frame = (meta, bytes(jpeg))
            for sub in self._subscribers:
                sub.frame = self._frame
        self._notify()

    def publish_image(self, image: np.ndarray, t_capture_s: float, quality: int = 80) -> None:
        """A camera frame as a uint8 array (H, W) or (H, W, 3) BGR: JPEG-encoded here."""
        import cv2  # encoding only

        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise ValueError(
                f"expected a uint8 (H, W) or (H, W, 3) image, got {image.dtype} {image.shape}"
            )
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        if not ok:
            raise ValueError("OpenCV could not encode the frame as JPEG")
        self.publish_frame(buf.tobytes(), t_capture_s, image.shape[1], image.shape[0])

    def publish_detection(
        self, detection: Detection | None, t_capture_s: float | None = None
    ) -> None:
        """The detection in the latest processed frame, or None when nothing was found."""
        if detection is None:
            body: dict[str, Any] = {"found": False, "t_capture_s": t_capture_s}
        else:
            body = {"found": True, **detection_to_json(detection)}
        self._set("detection", body)

    def publish_marker(
        self, commanded: Mapping[str, Any] | None = None, displayed: Mapping[str, Any] | None = None
    ) -> None:
        """The marker the controller commands and the one the display acknowledged.

        Each is e.g. ``{"config_id": 3, "spec": <MarkerSpec or dict>}``; a side left
        None keeps its previous value.
        """
        with self._lock:
            prev = self._latest.get("marker", {})
        body = {
            "commanded": _jsonable(commanded) if commanded is not None else prev.get("commanded"),
            "displayed": _jsonable(displayed) if displayed is not None else prev.get("displayed"),
        }
        self._set("marker", body)

    def publish_pose(
        self,
        t_s: float,
        position_m: Sequence[float],
        yaw_rad: float | None = None,
        frame: str = "world",
    ) -> None:
        """The vehicle's (or camera's) estimated position in ``frame``, metres; yaw in radians."""
        self._set(
            "pose", {"t_s": t_s, "frame": frame, "position_m": list(position_m), "yaw_rad": yaw_rad}
        )

    def publish_state(self, state: Mapping[str, Any]) -> None:
        """The controllers' state as flat key -> value (mode, family, height, d_wait, ...)."""
        self._set("state", {"state": dict(state)})

    def publish_change(self, change: Mapping[str, Any]) -> None:
        """One marker change for the timeline: config_id, kind, t0_s, tb_s, tc_s, d_*_s, ..."""
        entry = _jsonable({"type": "change", **change})
        with self._lock:
            self._timeline.append(entry)
            for sub in self._subscribers:
                sub.changes.append(entry)
        self._notify()

    def publish_run_end(
        self, plot_png: bytes | None, summary: Mapping[str, Any] | None = None
    ) -> None:
        """The run is over: the landing plot (PNG bytes) and a summary (landed, error_m, ...)."""
        if plot_png is not None and bytes(plot_png[:8]) != b"\x89PNG\r\n\x1a\n":
            raise ValueError("publish_run_end needs PNG bytes for the plot")
        with self._lock:
            self._plot_png = bytes(plot_png) if plot_png is not None else None
            seq = self._frame_seq
        self._set(
            "run_end",
            {
                "summary": dict(summary or {}),
                "plot_url": f"operator/plot.png?v={seq}" if plot_png else None,
            },
        )

    # --- reading ---------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        """The latest of every kind and the timeline, as sent first to a new page."""
        with self._lock:
            return {
                "type": "snapshot",
                **{k: v for k, v in self._latest.items()},
                "timeline": list(self._timeline),
                "frame": self._frame[0] if self._frame else None,
                "has_plot": self._plot_png is not None,
            }

    @property
    def plot_png(self) -> bytes | None:
        with self._lock:
            return self._plot_png

    @property
    def latest_frame(self) -> tuple[dict[str, Any], bytes] | None:
        with self._lock:
            return self._frame

    # --- internals -------------------------------------------------------------

    def _set(self, kind: str, body: Mapping[str, Any]) -> None:
        msg = _jsonable({"type": kind, "t_published_s": self._clock(), **body})
        with self._lock:
            self._latest[kind] = msg
            for sub in self._subscribers:
                sub.latest[kind] = msg
        self._notify()

    def _notify(self) -> None:
        with self._lock:
            targets = [(s.loop, s.wake) for s in self._subscribers]
            targets += [(v.loop, v.wake) for v in self._mjpeg_viewers]
        for loop, event in targets:
            with contextlib.suppress(RuntimeError):  # that loop has closed
                loop.call_soon_threadsafe(event.set)

    def _subscribe(self) -> _Subscriber:
        sub = _Subscriber(asyncio.get_running_loop())
        with self._lock:
            self._subscribers.add(sub)
        return sub

    def _unsubscribe(self, sub: _Subscriber) -> None:
        with self._lock:
            self._subscribers.discard(sub)

    @staticmethod
    def _drain(sub: _Subscriber, lock: threading.Lock):
        with lock:
            latest, sub.latest = sub.latest, {}
            changes, sub.changes = sub.changes, []
            frame, sub.frame = sub.frame, None
            sub.wake.clear()
        return latest, changes, frame


OPERATOR_FEED_KEY = web.AppKey("dynmarker_operator_feed", OperatorFeed)
_OPERATOR_SOCKETS_KEY = web.AppKey("dynmarker_operator_sockets", set)


async def _close_operator_sockets(app: web.Application) -> None:
    # Open pages would otherwise hold the server's shutdown for its whole timeout.
    sockets = app[_OPERATOR_SOCKETS_KEY]
    for ws in [s for s in sockets if isinstance(s, web.WebSocketResponse)]:
        await ws.close(code=1001, message=b"station shutting down")
    for viewer in [s for s in sockets if isinstance(s, _MjpegViewer)]:
        viewer.closing = True  # the stream ends at its next wake-up
        viewer.wake.set()


def add_operator_routes(app: web.Application, feed: OperatorFeed) -> None:
    """Install ``feed`` as the app's operator feed and add its routes."""
    app[OPERATOR_FEED_KEY] = feed
    app[_OPERATOR_SOCKETS_KEY] = set()
    app.on_shutdown.append(_close_operator_sockets)
    app.router.add_get("/ws/operator", _operator_ws)
    app.router.add_get("/camera.mjpg", _mjpeg)
    app.router.add_get("/operator/state.json", _state_json)
    app.router.add_get("/operator/plot.png", _plot_png)


async def _operator_ws(request: web.Request) -> web.StreamResponse:
    feed = request.app[OPERATOR_FEED_KEY]
    # The page only listens: anything it sends is small and ignored.
    ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=4096)
    refusal = operator_refusal(request)
    await ws.prepare(request)
    if refusal is not None:
        status, reason = refusal
        code = close_codes.UNAUTHORIZED if status == 401 else close_codes.FORBIDDEN_ORIGIN
        await ws.close(code=code, message=reason.encode("utf-8")[:120])
        return ws
    sub = feed._subscribe()
    request.app[_OPERATOR_SOCKETS_KEY].add(ws)

    async def writer() -> None:
        await ws.send_json(feed.snapshot())
        frame = feed.latest_frame
        if frame is not None:
            await ws.send_json(frame[0])
            await ws.send_bytes(frame[1])
        while not ws.closed:
            await sub.wake.wait()
            latest, changes, frame = OperatorFeed._drain(sub, feed._lock)
            for msg in changes:
                await ws.send_json(msg)
            for msg in latest.values():
                await ws.send_json(msg)
            if frame is not None:
                await ws.send_json(frame[0])
                await ws.send_bytes(frame[1])

    task = asyncio.create_task(writer())
    try:
        async for msg in ws:
            if msg.type == WSMsgType.ERROR:
                break  # the page only listens; anything it sends is ignored
    finally:
        request.app[_OPERATOR_SOCKETS_KEY].discard(ws)
        feed._unsubscribe(sub)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, ConnectionResetError):
            await task
    return ws


_BOUNDARY = "dynmarkerframe"


async def _mjpeg(request: web.Request) -> web.StreamResponse:
    require_operator(request)
    feed = request.app[OPERATOR_FEED_KEY]
    resp = web.StreamResponse(
        headers={
            "Content-Type": f"multipart/x-mixed-replace; boundary={_BOUNDARY}",
            "Cache-Control": "no-cache",
        }
    )
    await resp.prepare(request)
    viewer = _MjpegViewer(asyncio.get_running_loop())
    with feed._lock:
        feed._mjpeg_viewers.add(viewer)
    request.app[_OPERATOR_SOCKETS_KEY].add(viewer)
    last_seq = -1
    try:
        while not viewer.closing:
            frame = feed.latest_frame
            if frame is not None and frame[0]["frame_seq"] != last_seq:
                last_seq = frame[0]["frame_seq"]
                jpeg = frame[1]
                head = (
                    f"--{_BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                    f"Content-Length: {len(jpeg)}\r\n\r\n"
                ).encode("ascii")
                await resp.write(head + jpeg + b"\r\n")
            viewer.wake.clear()
            latest = feed.latest_frame
            if latest is None or latest[0]["frame_seq"] == last_seq:
                await viewer.wake.wait()
    except ConnectionResetError:
        pass  # the viewer went away
    finally:
        request.app[_OPERATOR_SOCKETS_KEY].discard(viewer)
        with feed._lock:
            feed._mjpeg_viewers.discard(viewer)
    return resp


async def _state_json(request: web.Request) -> web.Response:
    require_operator(request)
    return web.json_response(request.app[OPERATOR_FEED_KEY].snapshot())


async def _plot_png(request: web.Request) -> web.Response:
    require_operator(request)
    png = request.app[OPERATOR_FEED_KEY].plot_png
    if png is None:
        raise web.HTTPNotFound(text="no landing plot yet: it appears when a run ends")
    return web.Response(body=png, content_type="image/png", headers={"Cache-Control": "no-cache"})
