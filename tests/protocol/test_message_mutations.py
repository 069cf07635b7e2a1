"""Every field of every message: missing, wrong type, NaN/Infinity, huge, negative."""

import json
import math
from pathlib import Path

import pytest

from dynmarker.protocol.messages import ProtocolError, parse_message

VALID = Path(__file__).resolve().parents[2] / "protocol" / "examples" / "valid"
#: Fields with a default: absent is fine.
OPTIONAL = {("hello", "refresh_hz"), ("hello", "token"), ("welcome", "read_only"), ("error", "seq")}
BASES = {p.stem: json.loads(p.read_text()) for p in sorted(VALID.glob("*.json"))}


def mutations():
    for name, base in BASES.items():
        for field in base:
            if field in ("version", "type"):
                continue
            yield name, field, "missing", ...
            yield name, field, "list", [1, 2]
            yield name, field, "object", {"x": 1}
            if isinstance(base[field], bool):
                yield name, field, "string", "true"
            elif isinstance(base[field], int | float):
                yield name, field, "string", str(base[field])
                yield name, field, "huge", 10**400
                if field not in ("t_sent_station_s", "t_display_s", "t1_station_s",
                                 "t2_display_s", "t3_display_s"):  # fmt: skip
                    yield name, field, "negative", -5


def dumps(obj):
    return json.dumps(obj)


@pytest.mark.parametrize(("name", "field", "kind", "value"), list(mutations()))
def test_mutated_field_is_refused_with_a_reason_naming_it(name, field, kind, value):
    msg = dict(BASES[name])
    if value is ...:
        if (msg["type"], field) in OPTIONAL:
            parse_message(dumps({k: v for k, v in msg.items() if k != field}))  # default applies
            return
        del msg[field]
    else:
        msg[field] = value
    with pytest.raises(ProtocolError) as info:
        parse_message(dumps(msg))
    assert info.value.code in ("bad_message", "bad_json")
    if info.value.code == "bad_message":
        assert field in info.value.message


@pytest.mark.parametrize("constant", ["NaN", "Infinity", "-Infinity"])
@pytest.mark.parametrize("name", ["show_whycon", "ack_displayed", "pong", "hello_headless"])
def test_non_finite_numbers_are_refused_everywhere(name, constant):
    base = BASES[name]
    for field, value in base.items():
        if isinstance(value, float) and math.isfinite(value):
            text = dumps({**base, field: "__X__"}).replace('"__X__"', constant)
            with pytest.raises(ProtocolError) as info:
                parse_message(text)
            assert info.value.code == "bad_json"
