"""The web routes over real HTTP on 127.0.0.1: pages, assets, /aruco, /qr.svg, the video."""

from __future__ import annotations

import io
import json
from collections.abc import AsyncIterator

import aiohttp
import cv2
import numpy as np
import pytest
from aiohttp import web

from dynmarker.markers.render import aruco_bits
from dynmarker.markers.specs import ARUCO_DICTIONARIES
from dynmarker.transports.qr import print_display_url, qr_svg, qr_text
from dynmarker.transports.web_routes import (
    WEB_ROOT,
    access_policy,
    add_web_routes,
    set_display_url,
)


@pytest.fixture
async def served() -> AsyncIterator[tuple[web.Application, str]]:
    app = web.Application()
    add_web_routes(app)
    runner = web.AppRunner(app, shutdown_timeout=1.0)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    port = site._server.sockets[0].getsockname()[1]
    yield app, f"http://127.0.0.1:{port}"
    await runner.cleanup()


async def _get(url: str) -> tuple[int, dict, bytes]:
    async with aiohttp.ClientSession() as http, http.get(url) as resp:
        return resp.status, dict(resp.headers), await resp.read()


async def test_pages_and_assets_are_served_with_their_types(served) -> None:
    _, base = served
    status, headers, body = await _get(f"{base}/display")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert b'<script type="module" src="web/main.js">' in body
    status, headers, body = await _get(f"{base}/")
    assert status == 200 and b"web/operator.js" in body
    for name, ctype in [
        ("main.js", "text/javascript"),
        ("protocol.js", "text/javascript"),
        ("render.js", "text/javascript"),
        ("display.css", "text/css"),
        ("manifest.webmanifest", "application/manifest+json"),
    ]:
        status, headers, body = await _get(f"{base}/web/{name}")
        assert status == 200, name
        assert headers["Content-Type"].startswith(ctype), (name, headers["Content-Type"])
        assert body == (WEB_ROOT / name).read_bytes()
    manifest = json.loads((WEB_ROOT / "manifest.webmanifest").read_text())
    assert manifest["display"] == "fullscreen"


async def test_every_module_the_pages_import_is_served(served) -> None:
    _, base = served
    for js in WEB_ROOT.glob("*.js"):
        for line in js.read_text().splitlines():
            if line.startswith("import ") and " from " in line:
                target = line.split(" from ")[1].strip(' ";')
                assert target.startswith("./"), (js.name, target)
                status, _, _ = await _get(f"{base}/web/{target[2:]}")
                assert status == 200, (js.name, target)


@pytest.mark.parametrize(
    "path", ["/web/..%2Fpyproject.toml", "/web/.hidden.js", "/web/nothing.js", "/web/x.py"]
)
async def test_assets_outside_the_page_files_are_not_served(served, path: str) -> None:
    _, base = served
    status, _, _ = await _get(base + path)
    assert status == 404


async def test_aruco_tables_are_opencvs_bits(served) -> None:
    _, base = served
    for name in ("DICT_4X4_50", "DICT_7X7_1000"):
        status, headers, body = await _get(f"{base}/aruco/{name}.json")
        assert status == 200 and headers["Content-Type"].startswith("application/json")
        table = json.loads(body)
        bits, n_ids = ARUCO_DICTIONARIES[name]
        assert (table["bits"], table["cells"], len(table["markers"])) == (bits, bits + 2, n_ids)
        for marker_id in (0, 1, n_ids // 2, n_ids - 1):
            cells = np.array([int(c) for c in table["markers"][marker_id]]).reshape(bits + 2, -1)
            assert (cells == aruco_bits(name, marker_id)).all()
    status, _, body = await _get(f"{base}/aruco/DICT_9X9_1.json")
    assert status == 404 and b"DICT_4X4_50" in body  # says what is known


def _decode_terminal_qr(text: str) -> str:
    """Turn the half-block QR back into pixels and let OpenCV read it."""
    top = {"\u2588": 0, "\u2580": 0, "\u2584": 1, " ": 1}  # 1 = dark module
    bottom = {"\u2588": 0, "\u2580": 1, "\u2584": 0, " ": 1}
    rows = []
    for line in text.splitlines():
        rows.append([top[c] for c in line])
        rows.append([bottom[c] for c in line])
    modules = np.array(rows, dtype=np.uint8)
    img = np.where(modules == 1, 0, 255).astype(np.uint8)
    img = cv2.copyMakeBorder(img, 4, 4, 4, 4, cv2.BORDER_CONSTANT, value=255)
    img = cv2.resize(img, None, fx=8, fy=8, interpolation=cv2.INTER_NEAREST)
    decoded, _, _ = cv2.QRCodeDetector().detectAndDecode(img)
    return decoded


def test_terminal_qr_code_scans_to_the_url() -> None:
    url = "https://192.168.1.20:8443/display?ppmm=7.5"
    assert _decode_terminal_qr(qr_text(url)) == url
    out = io.StringIO()
    print_display_url(url, file=out)
    printed = out.getvalue()
    assert printed.splitlines()[0].endswith(
        f"open {url} on the tablet or laptop that shows the marker"
    )
    assert _decode_terminal_qr("\n".join(printed.splitlines()[1:])) == url
    with pytest.raises(ValueError, match="empty URL"):
        qr_svg("")


async def test_qr_svg_encodes_the_display_url_for_the_operator_only(served) -> None:
    app, base = served
    # Without the operator token: neither the code nor the header (the URL carries the token).
    for url in (f"{base}/qr.svg", f"{base}/qr.svg?token=guess"):
        status, headers, body = await _get(url)
        assert status == 401 and "X-Display-URL" not in headers and b"<svg" not in body
    token = access_policy(app).operator_secret
    status, headers, body = await _get(f"{base}/qr.svg?token={token}")
    assert status == 200 and headers["Content-Type"].startswith("image/svg+xml")
    assert headers["X-Display-URL"] == f"{base}/display"  # derived from the request
    assert body.decode() == qr_svg(f"{base}/display")
    set_display_url(app, "https://10.0.0.5:8443/display")
    status, headers, body = await _get(f"{base}/qr.svg?token={token}")
    assert headers["X-Display-URL"] == "https://10.0.0.5:8443/display"
    assert body.decode() == qr_svg("https://10.0.0.5:8443/display")


async def test_keepawake_videos_are_real_containers(served) -> None:
    _, base = served
    status, headers, body = await _get(f"{base}/web/keepawake.webm")
    assert status == 200 and headers["Content-Type"] == "video/webm"
    assert body[:4] == b"\x1a\x45\xdf\xa3"  # EBML: a WebM/Matroska file
    status, headers, body = await _get(f"{base}/web/keepawake.mp4")
    assert status == 200 and body[4:8] == b"ftyp"
    status, headers, _ = await _get(f"{base}/favicon.ico")
    assert status == 200 and headers["Content-Type"].startswith("image/svg+xml")
