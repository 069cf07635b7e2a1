"""The operator feed over real HTTP/WebSocket on 127.0.0.1: snapshot, updates, MJPEG, plot."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import AsyncIterator

import aiohttp
import cv2
import numpy as np
import pytest
from aiohttp import web

from dynmarker.geometry.transforms import make_T, rot_z
from dynmarker.markers.specs import WhyCon
from dynmarker.transports.operator import OperatorFeed, detection_to_json
from dynmarker.transports.web_routes import access_policy, add_web_routes, operator_feed
from dynmarker.vision.results import Detection


@pytest.fixture
async def served() -> AsyncIterator[tuple[OperatorFeed, str]]:
    app = web.Application()
    add_web_routes(app)
    runner = web.AppRunner(app, shutdown_timeout=1.0)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    port = site._server.sockets[0].getsockname()[1]
    token = access_policy(app).operator_secret
    # The operator routes need the token: the tests below go through it as a page would.
    yield operator_feed(app), f"http://127.0.0.1:{port}", token
    await runner.cleanup()


def _jpeg(value: int, shape=(48, 64)) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full(shape, value, np.uint8))
    assert ok
    return buf.tobytes()


def _png() -> bytes:
    ok, buf = cv2.imencode(".png", np.zeros((8, 8), np.uint8))
    assert ok
    return buf.tobytes()


def _detection() -> Detection:
    T = make_T(rot_z(0.5), np.array([0.1, -0.2, 2.0]))
    return Detection(
        t_capture_s=12.5,
        family="aruco_board",
        T_cam_marker=T,
        config_id=4,
        quality=0.9,
        reprojection_error_px=0.4,
        markers_used=(1, 2),
        image_points_px=np.array([[1.0, 2.0], [3.0, 2.0], [3.0, 4.0], [1.0, 4.0]]),
    )


def test_detection_json_has_position_yaw_and_points() -> None:
    d = detection_to_json(_detection())
    assert d["t_cam_marker_m"] == pytest.approx([0.1, -0.2, 2.0])
    assert d["distance_m"] == pytest.approx(np.linalg.norm([0.1, -0.2, 2.0]))
    assert d["yaw_rad"] == pytest.approx(0.5)
    assert d["image_points_px"] == [[1.0, 2.0], [3.0, 2.0], [3.0, 4.0], [1.0, 4.0]]
    assert d["config_id"] == 4 and d["markers_used"] == [1, 2]


def test_bad_publications_are_refused_clearly() -> None:
    feed = OperatorFeed()
    with pytest.raises(ValueError, match="JPEG"):
        feed.publish_frame(b"not a jpeg", 0.0)
    with pytest.raises(ValueError, match="PNG"):
        feed.publish_run_end(b"GIF89a")
    with pytest.raises(ValueError, match="uint8"):
        feed.publish_image(np.zeros((4, 4), np.float32), 0.0)


async def test_snapshot_then_updates_over_the_websocket(served) -> None:
    feed, base, token = served
    feed.publish_marker(
        commanded={"config_id": 3, "spec": WhyCon(outer_diameter_mm=50, inner_diameter_mm=20)}
    )
    feed.publish_change({"config_id": 3, "kind": "whycon", "t0_s": 1.0, "d_ms_s": 0.031})
    feed.publish_frame(_jpeg(100), 1.25, 64, 48)
    async with (
        aiohttp.ClientSession() as http,
        http.ws_connect(f"{base}/ws/operator?token={token}") as ws,
    ):
        snap = await ws.receive_json(timeout=5)
        assert snap["type"] == "snapshot"
        assert snap["marker"]["commanded"]["config_id"] == 3
        assert snap["marker"]["commanded"]["spec"]["outer_diameter_mm"] == 50
        assert snap["marker"]["displayed"] is None
        assert [c["config_id"] for c in snap["timeline"]] == [3]
        meta = await ws.receive_json(timeout=5)
        assert meta["type"] == "frame" and meta["t_capture_s"] == 1.25
        jpeg = await ws.receive_bytes(timeout=5)
        assert jpeg == _jpeg(100)

        # Updates published from another thread (detection runs in a pool) arrive too.
        def publish() -> None:
            feed.publish_detection(_detection())
            feed.publish_marker(displayed={"config_id": 3, "spec": {"kind": "blank"}})
            feed.publish_state({"mode": "descend", "height_m": 1.5})
            feed.publish_change({"config_id": 4, "kind": "aruco_board", "d_mu_s": 0.05})
            feed.publish_frame(_jpeg(200), 2.0, 64, 48)

        thread = threading.Thread(target=publish)
        thread.start()
        thread.join()
        got: dict[str, dict] = {}
        frame_bytes = None
        while len(got) < 5 or frame_bytes is None:
            msg = await ws.receive(timeout=5)
            if msg.type == aiohttp.WSMsgType.BINARY:
                frame_bytes = msg.data
            else:
                m = msg.json()
                got[m["type"]] = m
        assert got["detection"]["found"] is True and got["detection"]["config_id"] == 4
        assert got["marker"]["commanded"]["config_id"] == 3  # kept
        assert got["marker"]["displayed"]["spec"] == {"kind": "blank"}
        assert got["state"]["state"] == {"mode": "descend", "height_m": 1.5}
        assert got["change"]["config_id"] == 4
        assert got["frame"]["t_capture_s"] == 2.0
        assert frame_bytes == _jpeg(200)


async def test_mjpeg_stream_state_json_and_plot(served) -> None:
    feed, base, token = served
    async with aiohttp.ClientSession() as http:
        async with http.get(f"{base}/operator/plot.png?token={token}") as resp:
            assert resp.status == 404
        feed.publish_frame(_jpeg(50), 3.0)
        async with http.get(f"{base}/camera.mjpg?token={token}") as resp:
            assert resp.headers["Content-Type"].startswith("multipart/x-mixed-replace")
            head = await resp.content.readuntil(b"\r\n\r\n")
            assert b"Content-Type: image/jpeg" in head
            n = int(head.split(b"Content-Length: ")[1].split(b"\r\n")[0])
            assert await resp.content.readexactly(n) == _jpeg(50)
            await asyncio.sleep(0)
            feed.publish_frame(_jpeg(150), 3.5)  # the stream carries the next frame too
            await resp.content.readuntil(b"\r\n")
            head = await resp.content.readuntil(b"\r\n\r\n")
            n = int(head.split(b"Content-Length: ")[1].split(b"\r\n")[0])
            assert await resp.content.readexactly(n) == _jpeg(150)
        feed.publish_run_end(_png(), {"landed": True, "error_m": 0.04})
        async with http.get(f"{base}/operator/plot.png?token={token}") as resp:
            assert resp.status == 200 and await resp.read() == _png()
        async with http.get(f"{base}/operator/state.json?token={token}") as resp:
            state = await resp.json()
        assert state["run_end"]["summary"] == {"landed": True, "error_m": 0.04}
        assert state["has_plot"] is True and state["frame"]["t_capture_s"] == 3.5
