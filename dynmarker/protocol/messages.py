"""Wire messages between the station and a display: versioned JSON text frames.

Every message is one JSON object with ``version`` and ``type``. Times are
seconds (float) on the *sender's* monotonic clock unless the field says
otherwise: ``*_station_s`` on the station's, ``*_display_s`` on the
display's. The spec is in ``protocol/PROTOCOL.md``; the JSON Schema in
``protocol/schema/`` is generated from these models.
"""

from __future__ import annotations

import json
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import MarkerSpec

PROTOCOL_VERSION = 1
SUPPORTED_VERSIONS: tuple[int, ...] = (1,)

#: Largest text frame either side accepts, bytes. A 64×64 board of ids is
#: well under this; anything bigger is an attack or a bug.
MAX_MESSAGE_BYTES = 256 * 1024


class _Message(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    version: Literal[1] = PROTOCOL_VERSION


class Hello(_Message):
    """Display → station, first message: who the display is and what its screen is."""

    type: Literal["hello"] = "hello"
    display_id: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$")
    agent: Literal["headless", "browser"]
    screen: ScreenGeometry
    refresh_hz: float = Field(default=60.0, ge=0.0, le=1000.0)
    token: str | None = Field(default=None, max_length=256)


class Welcome(_Message):
    """Station → display, answer to hello: the session is open."""

    type: Literal["welcome"] = "welcome"
    session_id: str = Field(min_length=1, max_length=64)
    display_id: str = Field(min_length=1, max_length=64)
    read_only: bool = False


class Show(_Message):
    """Station → display: put config ``config_id`` on screen. Idempotent by ``seq``."""

    type: Literal["show"] = "show"
    seq: int = Field(ge=0, le=2**53)
    config_id: int = Field(ge=0, le=2**53)
    spec: MarkerSpec
    t_sent_station_s: float


class Ack(_Message):
    """Display → station: show ``seq`` was received, or is now on screen.

    ``t_display_s`` is the display's clock: for ``received`` the arrival of
    the show, for ``displayed`` the instant the frame showing it was
    presented (tb in the display's clock).
    """

    type: Literal["ack"] = "ack"
    seq: int = Field(ge=0, le=2**53)
    config_id: int = Field(ge=0, le=2**53)
    stage: Literal["received", "displayed"]
    t_display_s: float


class Ping(_Message):
    """Station → display: clock-sync probe; t1 is the station's send time."""

    type: Literal["ping"] = "ping"
    ping_id: int = Field(ge=0, le=2**53)
    t1_station_s: float


class Pong(_Message):
    """Display → station: t1 echoed, t2 the display's receive time, t3 its send time."""

    type: Literal["pong"] = "pong"
    ping_id: int = Field(ge=0, le=2**53)
    t1_station_s: float
    t2_display_s: float
    t3_display_s: float


class Error(_Message):
    """Either direction: something the peer sent was refused. ``seq`` if it was a show/ack."""

    type: Literal["error"] = "error"
    code: Literal[
        "bad_json",
        "bad_message",
        "unknown_type",
        "unsupported_version",
        "too_large",
        "spec_does_not_fit",
        "unauthorized",
        "duplicate_display",
        "rate_limited",
        "protocol_violation",
        "internal",
    ]
    message: str = Field(max_length=2000)
    seq: int | None = Field(default=None, ge=0, le=2**53)


Message = Annotated[Hello | Welcome | Show | Ack | Ping | Pong | Error, Field(discriminator="type")]
_MESSAGE_ADAPTER: TypeAdapter[Message] = TypeAdapter(Message)
MESSAGE_TYPES = ("hello", "welcome", "show", "ack", "ping", "pong", "error")


class ProtocolError(Exception):
    """Base of every protocol failure; ``code`` is an ``Error.code``."""

    def __init__(self, code: str, message: str, seq: int | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.seq = seq

    def to_error(self) -> Error:
        return Error(code=self.code, message=self.message[:2000], seq=self.seq)


def parse_message(text: str | bytes) -> Message:
    """Parse one text frame into a message, or raise ProtocolError saying why."""
    if isinstance(text, bytes):
        if len(text) > MAX_MESSAGE_BYTES:
            raise ProtocolError("too_large", f"frame of {len(text)} bytes > {MAX_MESSAGE_BYTES}")
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ProtocolError("bad_json", f"frame is not UTF-8: {exc}") from None
    n_bytes = len(text.encode("utf-8", errors="surrogatepass"))
    if n_bytes > MAX_MESSAGE_BYTES:
        raise ProtocolError("too_large", f"frame of {n_bytes} bytes > {MAX_MESSAGE_BYTES}")
    try:
        # Python's json accepts NaN/Infinity; JSON does not, and neither do we.
        obj = json.loads(text, parse_constant=_refuse_constant)
    except (ValueError, RecursionError) as exc:
        raise ProtocolError("bad_json", f"not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ProtocolError("bad_message", f"expected a JSON object, got {type(obj).__name__}")
    seq = obj.get("seq")
    # Only a seq the error message can carry back (an Error's seq is 0..2**53).
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= 2**53:
        seq = None
    version = obj.get("version", _MISSING)
    if version not in SUPPORTED_VERSIONS or isinstance(version, bool):
        raise ProtocolError(
            "unsupported_version",
            f"protocol version {_json_text(version)} is not supported; supported: "
            f"{', '.join(map(str, SUPPORTED_VERSIONS))}",
            seq,
        )
    msg_type = obj.get("type", _MISSING)
    if not isinstance(msg_type, str) or msg_type not in MESSAGE_TYPES:
        raise ProtocolError(
            "unknown_type",
            f"unknown message type {_json_text(msg_type)}; known: {', '.join(MESSAGE_TYPES)}",
            seq,
        )
    try:
        # Strict JSON mode: "2" is not a seq and 1.5 is not an id, as in the JS display.
        return _MESSAGE_ADAPTER.validate_json(text, strict=True)
    except ValidationError as exc:
        raise ProtocolError("bad_message", _describe(msg_type, exc), seq) from None


_MISSING = object()


def _json_text(value: object) -> str:
    """A received value as JSON text (``true``, ``"2"``, ``null``), never a Python repr.

    Error messages are read by implementers of other languages: "version True" would
    send them looking for a Python bug in their display.
    """
    if value is _MISSING:
        return "(missing)"
    try:
        text = json.dumps(value, ensure_ascii=False)
    except (TypeError, ValueError):  # not reachable from parsed JSON; be safe anyway
        text = str(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


def _describe(msg_type: str, exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:5]:
        loc = ".".join(str(p) for p in err["loc"] if p != msg_type)
        parts.append(f"{loc or '(message)'}: {err['msg']}")
    more = "" if exc.error_count() <= 5 else f" (+{exc.error_count() - 5} more)"
    return f"invalid {msg_type}: " + "; ".join(parts) + more


def encode_message(msg: BaseModel) -> str:
    """One message as a compact JSON text frame."""
    return msg.model_dump_json()


def message_json_schema() -> dict:
    """JSON Schema of every message (the union), as committed in protocol/schema/."""
    return _MESSAGE_ADAPTER.json_schema()
