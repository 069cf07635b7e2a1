"""Bad input inside messages, down to every nested field, fed to the real sessions.

tests/protocol/test_message_mutations.py mutates each top-level field (missing,
wrong type, huge, negative) and NaN/Infinity in four message types. This goes
further: every numeric leaf of every example message, however deep (a marker
spec's sizes, offsets and ids, a hello's screen), set to NaN, +-Infinity, huge,
negative, zero, a string; every nested field removed. The parser refuses it
with a ``ProtocolError`` or accepts a valid message, and the sessions at both
ends answer each text with a protocol ``error`` or a normal event, never an
exception.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.messages import ProtocolError, parse_message
from dynmarker.protocol.station_session import StationSession

VALID = Path(__file__).resolve().parents[1] / "protocol" / "examples" / "valid"
BASES = {p.stem: json.loads(p.read_text()) for p in sorted(VALID.glob("*.json"))}
SCREEN = ScreenGeometry(width_px=640, height_px=480, px_per_mm=4.0)


def leaves(obj, path=()):
    """Paths to every number (not bool) in a JSON value, nested dicts and lists."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if path == () and k in ("version", "type"):
                continue
            yield from leaves(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from leaves(v, (*path, i))
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield path


def nested_keys(obj, path=()):
    """Paths to every key of a dict below the top level."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if path:
                yield (*path, k)
            yield from nested_keys(v, (*path, k))


def set_at(obj, path, value):
    out = copy.deepcopy(obj)
    node = out
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return out


def del_at(obj, path):
    out = copy.deepcopy(obj)
    node = out
    for p in path[:-1]:
        node = node[p]
    del node[path[-1]]
    return out


def parse_or_refuse(text: str):
    """The parser's contract: a message, or a ProtocolError with a readable reason."""
    try:
        return parse_message(text)
    except ProtocolError as exc:
        assert exc.code in ("bad_json", "bad_message", "too_large", "bad_version")
        assert exc.message
        return None


def feed_sessions(text: str) -> None:
    """Both ends take the text in every state they may be in: no exception escapes."""
    station = StationSession("s", 0.0)
    station.receive_text(json.dumps(BASES["hello_headless"]), 0.0)
    station.events_received()
    station.receive_text(text, 0.1)
    station.events_received()
    station.texts_to_send()
    display = DisplaySession("d", SCREEN, 0.0)
    display.texts_to_send()
    display.receive_text(json.dumps(BASES["welcome"]), 0.0)
    display.events_received()
    display.receive_text(text, 0.1)
    display.events_received()
    display.texts_to_send()


CASES = [(name, path) for name, base in BASES.items() for path in leaves(base) if len(path) > 1]


@pytest.mark.parametrize("constant", ["NaN", "Infinity", "-Infinity"])
@pytest.mark.parametrize(("name", "path"), CASES, ids=lambda v: str(v))
def test_nested_non_finite_number_is_refused(name, path, constant):
    text = json.dumps(set_at(BASES[name], path, "__X__")).replace('"__X__"', constant)
    with pytest.raises(ProtocolError) as info:
        parse_message(text)
    assert info.value.code in ("bad_json", "bad_message")
    feed_sessions(text)


@pytest.mark.parametrize(("name", "path"), CASES, ids=lambda v: str(v))
def test_nested_number_huge_negative_zero_or_string(name, path):
    for value in (1e300, 10**400, -5, -1e300, 0, "12", [1], {"x": 1}):
        text = json.dumps(set_at(BASES[name], path, value))
        msg = parse_or_refuse(text)
        if isinstance(value, str | list | dict):
            assert msg is None, (path, value)
        if msg is not None:
            # Whatever was accepted is finite all the way down.
            dumped = msg.model_dump_json()
            assert "Infinity" not in dumped and "NaN" not in dumped
        feed_sessions(text)


@pytest.mark.parametrize(
    ("name", "path"),
    [(n, p) for n, b in BASES.items() for p in nested_keys(b)],
    ids=lambda v: str(v),
)
def test_nested_field_missing(name, path):
    text = json.dumps(del_at(BASES[name], path))
    parse_or_refuse(text)
    feed_sessions(text)


def test_huge_spec_sizes_are_refused_by_the_parser_or_the_display():
    base = BASES["show_whycon"]
    # 10^300 mm: over the schema's bound, refused by name.
    with pytest.raises(ProtocolError) as info:
        parse_message(json.dumps(set_at(base, ("spec", "outer_diameter_mm"), 1e300)))
    assert info.value.code == "bad_message" and "outer_diameter_mm" in info.value.message
    # 9 m: a valid message, but not on a 160 x 120 mm screen: the display says so.
    text = json.dumps(set_at(base, ("spec", "outer_diameter_mm"), 9000.0))
    assert parse_message(text).spec.outer_diameter_mm == 9000.0
    display = DisplaySession("d", SCREEN, 0.0)
    display.receive_text(json.dumps(BASES["welcome"]), 0.0)
    display.texts_to_send()
    display.receive_text(text, 0.1)
    replies = [json.loads(t) for t in display.texts_to_send()]
    assert [r["type"] for r in replies] == ["error"], replies
    assert replies[0]["seq"] == base["seq"] and replies[0]["code"]
