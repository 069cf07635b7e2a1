"""One WebSocket peer as the conformance kit sees it: every frame timed, parsed, kept.

Both kits (against a display, against a station) talk raw JSON so they can send
what a conforming implementation never would; what the peer sends is parsed
with the reference parser (``dynmarker.protocol.messages.parse_message``) and
every frame that fails it is remembered for the "all messages valid" check.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from dynmarker.protocol.messages import ProtocolError, parse_message


@dataclass
class Frame:
    """One frame from the peer. ``msg`` is the parsed message, None if it did not parse."""

    t_s: float  # kit clock (time.monotonic) at arrival
    kind: str  # "text", "binary" or "close"
    text: str = ""
    msg: Any = None
    error: str | None = None
    close_code: int | None = None
    close_reason: str = ""

    @property
    def obj(self) -> dict | None:
        """The frame as JSON (even when it is not a valid message), or None."""
        try:
            value = json.loads(self.text)
        except ValueError:
            return None
        return value if isinstance(value, dict) else None


def now() -> float:
    return time.monotonic()


class Peer:
    """A connected peer. The transport calls ``deliver``; checks await ``next``/``expect``."""

    def __init__(self, send_text, send_bytes, close) -> None:
        self._send_text = send_text
        self._send_bytes = send_bytes
        self._close = close
        self.frames: list[Frame] = []  # everything, in order
        self.invalid: list[Frame] = []  # text frames the reference parser refused
        self._queue: asyncio.Queue[Frame] = asyncio.Queue()
        self.closed: Frame | None = None
        self.n_send_failed = 0
        self.last_send_error = ""

    # --- transport side -------------------------------------------------------

    def deliver_text(self, text: str) -> None:
        f = Frame(now(), "text", text)
        try:
            f.msg = parse_message(text)
        except ProtocolError as exc:
            f.error = f"{exc.code}: {exc.message}"
            self.invalid.append(f)
        self._put(f)

    def deliver_binary(self) -> None:
        self._put(Frame(now(), "binary"))

    def deliver_close(self, code: int | None, reason: str = "") -> None:
        if self.closed is None:
            self.closed = Frame(now(), "close", close_code=code, close_reason=reason)
            self._put(self.closed)

    def _put(self, f: Frame) -> None:
        self.frames.append(f)
        self._queue.put_nowait(f)

    # --- check side -------------------------------------------------------------

    async def send(self, obj: dict | str) -> float:
        """Send a message (dict as compact JSON, or raw text); returns the send instant."""
        text = obj if isinstance(obj, str) else json.dumps(obj, separators=(",", ":"))
        t = now()
        try:
            await self._send_text(text)
        except Exception as exc:  # the peer closed: the checks see the close frame
            self.n_send_failed += 1
            self.last_send_error = f"{type(exc).__name__}: {exc}"
        return t

    async def send_binary(self, data: bytes) -> float:
        t = now()
        try:
            await self._send_bytes(data)
        except Exception as exc:
            self.n_send_failed += 1
            self.last_send_error = f"{type(exc).__name__}: {exc}"
        return t

    async def close(self, code: int, reason: str = "") -> None:
        await self._close(code, reason)

    async def next(self, timeout_s: float) -> Frame | None:
        """The next frame, or None after ``timeout_s``."""
        try:
            return await asyncio.wait_for(self._queue.get(), timeout_s)
        except TimeoutError:
            return None

    async def expect(self, pred: Callable[[Frame], bool], timeout_s: float) -> Frame | None:
        """The first frame matching ``pred`` within ``timeout_s``; others are skipped (kept)."""
        deadline = now() + timeout_s
        while True:
            left = deadline - now()
            if left <= 0:
                return None
            f = await self.next(left)
            if f is None:
                return None
            if pred(f):
                return f
            if f.kind == "close":
                return None

    async def collect(self, timeout_s: float) -> list[Frame]:
        """Every frame arriving within ``timeout_s`` (stops early on a close)."""
        out: list[Frame] = []
        deadline = now() + timeout_s
        while (left := deadline - now()) > 0:
            f = await self.next(left)
            if f is None:
                break
            out.append(f)
            if f.kind == "close":
                break
        return out

    def drain(self) -> list[Frame]:
        out = []
        while not self._queue.empty():
            out.append(self._queue.get_nowait())
        return out


def of_type(type_: str, **fields: Any) -> Callable[[Frame], bool]:
    """A predicate: a valid message of ``type_`` whose attributes equal ``fields``."""

    def pred(f: Frame) -> bool:
        m = f.msg
        if m is None or m.type != type_:
            return False
        return all(getattr(m, k, None) == v for k, v in fields.items())

    return pred


def error_frame(code: str | None = None) -> Callable[[Frame], bool]:
    def pred(f: Frame) -> bool:
        return f.msg is not None and f.msg.type == "error" and (code is None or f.msg.code == code)

    return pred


def describe(frames: list[Frame | None], limit: int = 4) -> list[str]:
    """Short text of some frames, for a check's detail."""
    out = []
    for f in frames[:limit]:
        if f is None:
            out.append("(nothing)")
        elif f.kind == "text":
            out.append(f.text[:160])
        elif f.kind == "close":
            out.append(f"close {f.close_code} {f.close_reason}")
        else:
            out.append(f.kind)
    return out
