"""HTTP routes for the browser pages: the display at /display, the operator page at /.

``add_web_routes(app)`` is called by the station's ``make_app``. It serves
``display_web/`` (plain ES modules, no build step) under ``/web/``, the QR
code of the display URL at ``/qr.svg``, the ArUco dictionaries the page
draws with at ``/aruco/<DICT>.json`` (generated from cv2.aruco at run time,
never committed), a tiny silent looping video for the wake-lock fallback,
and the operator feed's routes (see ``dynmarker.transports.operator``).

The pages and their assets are static and carry no secret, so they are
served to anyone who names the station in the Host header. Whatever carries
a token or shows the camera (``/qr.svg`` with its ``X-Display-URL`` header,
the operator feed) needs the operator token.
"""

from __future__ import annotations

import asyncio
import functools
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path

from aiohttp import web

from dynmarker.markers.render import aruco_bits
from dynmarker.markers.specs import ARUCO_DICTIONARIES
from dynmarker.resources import data_path
from dynmarker.transports.access import AccessPolicy, make_token
from dynmarker.transports.http_auth import ACCESS_KEY, host_check_middleware, require_operator
from dynmarker.transports.operator import OPERATOR_FEED_KEY, OperatorFeed, add_operator_routes
from dynmarker.transports.qr import qr_svg

#: The browser pages' files: the wheel's copy, else the source tree's display_web/.
WEB_ROOT = data_path("display_web")

_CONTENT_TYPES = {
    ".html": "text/html",
    ".js": "text/javascript",
    ".css": "text/css",
    ".svg": "image/svg+xml",
    ".webmanifest": "application/manifest+json",
    ".json": "application/json",
}
# The pages change with the code; a stale cached module would speak an old protocol.
_NO_CACHE = {"Cache-Control": "no-cache"}


@dataclass
class WebConfig:
    """What the pages need to know about the station, set by whoever runs it."""

    #: The URL a tablet should open (shown as /qr.svg); None: derived from each request.
    display_url: str | None = None


WEB_CONFIG_KEY = web.AppKey("dynmarker_web_config", WebConfig)


def add_web_routes(app: web.Application, feed: OperatorFeed | None = None) -> None:
    """Register the pages, their assets, /qr.svg, /aruco/*.json and the operator feed."""
    if not WEB_ROOT.is_dir():
        raise FileNotFoundError(f"the browser pages are missing: {WEB_ROOT} is not a directory")
    if ACCESS_KEY not in app:
        # Not built by make_app: never open by default. Read the token with access_policy().
        app[ACCESS_KEY] = AccessPolicy(display_token=make_token())
        app.middlewares.append(host_check_middleware)
    app[WEB_CONFIG_KEY] = WebConfig()
    add_operator_routes(app, feed if feed is not None else OperatorFeed())
    app.router.add_get("/display", _display_page)
    app.router.add_get("/", _operator_page)
    app.router.add_get("/qr.svg", _qr)
    app.router.add_get("/favicon.ico", _favicon)
    app.router.add_get("/aruco/{name}.json", _aruco_table)
    app.router.add_get("/web/keepawake.{ext:webm|mp4}", _keepawake_video)
    app.router.add_get("/web/{name}", _asset)


def set_display_url(app: web.Application, url: str) -> None:
    """Tell the pages (and /qr.svg) the display URL the station printed."""
    app[WEB_CONFIG_KEY].display_url = url


def access_policy(app: web.Application) -> AccessPolicy:
    """The app's access rules (tokens, allowed hosts and origins)."""
    return app[ACCESS_KEY]


def operator_url(app: web.Application, base_url: str) -> str:
    """The operator page's URL under ``base_url`` (scheme://host:port), with its token."""
    secret = app[ACCESS_KEY].operator_secret
    return base_url.rstrip("/") + "/" + (f"?token={secret}" if secret else "")


def operator_feed(app: web.Application) -> OperatorFeed:
    """The OperatorFeed the operator page shows; publish camera frames and state to it."""
    return app[OPERATOR_FEED_KEY]


def display_url_for(request: web.Request) -> str:
    """The configured display URL, else this request's origin + /display."""
    configured = request.app[WEB_CONFIG_KEY].display_url
    if configured:
        return configured
    return str(request.url.origin().with_path("/display"))


def _file_response(name: str) -> web.FileResponse:
    path = WEB_ROOT / name
    return web.FileResponse(
        path, headers={"Content-Type": _CONTENT_TYPES[path.suffix], **_NO_CACHE}
    )


async def _display_page(request: web.Request) -> web.StreamResponse:
    return _file_response("index.html")


async def _operator_page(request: web.Request) -> web.StreamResponse:
    return _file_response("operator.html")


async def _favicon(request: web.Request) -> web.StreamResponse:
    return _file_response("icon.svg")


async def _asset(request: web.Request) -> web.StreamResponse:
    name = request.match_info["name"]
    # Only plain files of known types directly in display_web/: no paths, no dotfiles.
    path = WEB_ROOT / name
    if "/" in name or "\\" in name or name.startswith(".") or path.suffix not in _CONTENT_TYPES:
        raise web.HTTPNotFound(text=f"no asset {name!r}")
    if not path.is_file():
        raise web.HTTPNotFound(text=f"no asset {name!r}")
    return _file_response(name)


async def _qr(request: web.Request) -> web.Response:
    # The QR code is the display URL with its token: only for the operator.
    require_operator(request)
    url = display_url_for(request)
    return web.Response(
        text=qr_svg(url), content_type="image/svg+xml", headers={"X-Display-URL": url, **_NO_CACHE}
    )


@functools.lru_cache(maxsize=len(ARUCO_DICTIONARIES))
def aruco_table_json(dictionary: str) -> bytes:
    """Every marker of an OpenCV dictionary as served to the page.

    ``{"dictionary", "bits", "cells", "markers": ["0110...", ...]}``: one
    string per id, ``cells * cells`` characters row-major including the black
    border, "1" = white, exactly ``aruco_bits(dictionary, id)``.
    """
    bits, n_ids = ARUCO_DICTIONARIES[dictionary]
    markers = [
        "".join("1" if b else "0" for b in aruco_bits(dictionary, i).ravel()) for i in range(n_ids)
    ]
    doc = {"dictionary": dictionary, "bits": bits, "cells": bits + 2, "markers": markers}
    return json.dumps(doc, separators=(",", ":")).encode("ascii")


async def _aruco_table(request: web.Request) -> web.Response:
    name = request.match_info["name"]
    if name not in ARUCO_DICTIONARIES:
        known = ", ".join(sorted(ARUCO_DICTIONARIES))
        raise web.HTTPNotFound(text=f"unknown ArUco dictionary {name!r}; known: {known}")
    # Tens of ms the first time (cv2 draws every marker): off the event loop, so the
    # display sockets never wait on it; cached after that.
    body = await asyncio.get_running_loop().run_in_executor(None, aruco_table_json, name)
    return web.Response(body=body, content_type="application/json")


@functools.lru_cache(maxsize=2)
def keepawake_video(ext: str) -> Path:
    """A 16x16 white, silent, 2-frame video (WebM/VP8 or MP4/MPEG-4) made with OpenCV.

    Playing it muted and looped keeps browsers without the Wake Lock API from
    dimming the screen. Written once per process to a temporary file (served
    with byte ranges, which Safari needs for video). Raises RuntimeError if
    this OpenCV cannot encode it.
    """
    import cv2  # only for encoding this clip; the page works without it
    import numpy as np

    fourcc = {"webm": "VP80", "mp4": "mp4v"}[ext]
    path = Path(tempfile.mkdtemp(prefix="dynmarker-keepawake-")) / f"keepawake.{ext}"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 1.0, (16, 16))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV cannot write {ext} video ({fourcc})")
    for _ in range(2):
        writer.write(np.full((16, 16, 3), 255, dtype=np.uint8))
    writer.release()
    if not path.is_file() or path.stat().st_size == 0:
        raise RuntimeError(f"OpenCV wrote no {ext} video")
    return path


async def _keepawake_video(request: web.Request) -> web.StreamResponse:
    ext = request.match_info["ext"]
    try:
        path = await asyncio.get_running_loop().run_in_executor(None, keepawake_video, ext)
    except RuntimeError as exc:
        raise web.HTTPNotFound(text=str(exc)) from None
    return web.FileResponse(
        path, headers={"Content-Type": f"video/{ext}", "Cache-Control": "max-age=86400"}
    )
