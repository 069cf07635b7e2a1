"""The language-neutral examples and schema in protocol/ (the JS display runs the same files)."""

import json
from pathlib import Path

import pytest

from dynmarker.protocol.messages import ProtocolError, encode_message, parse_message
from dynmarker.protocol.schema import SCHEMA_PATH, main, render_schema

EXAMPLES = Path(__file__).resolve().parents[2] / "protocol" / "examples"
VALID = sorted((EXAMPLES / "valid").glob("*.json"))
EXPECTED = json.loads((EXAMPLES / "invalid" / "EXPECTED.json").read_text())


def test_committed_schema_is_current():
    assert SCHEMA_PATH.read_text(encoding="utf-8") == render_schema(), (
        "protocol/schema/messages.schema.json is stale: run python -m dynmarker.protocol.schema"
    )
    assert main(["--check"]) == 0


def test_schema_check_fails_on_a_stale_file(tmp_path):
    stale = tmp_path / "s.json"
    stale.write_text("{}\n")
    assert main(["--check", "--path", str(stale)]) == 1


def test_schema_requires_version_and_type_on_every_message():
    schema = json.loads(render_schema())
    for name in ("Hello", "Welcome", "Show", "Ack", "Ping", "Pong", "Error"):
        assert {"version", "type"} <= set(schema["$defs"][name]["required"]), name


def test_there_are_examples_of_every_message_type():
    kinds = {json.loads(p.read_text())["type"] for p in VALID}
    assert kinds == {"hello", "welcome", "show", "ack", "ping", "pong", "error"}


@pytest.mark.parametrize("path", VALID, ids=lambda p: p.name)
def test_valid_example_parses_and_round_trips(path):
    text = path.read_text()
    msg = parse_message(text)
    assert json.loads(encode_message(msg)) == json.loads(text)


def test_every_invalid_example_has_an_expected_code_and_vice_versa():
    files = {p.name for p in (EXAMPLES / "invalid").glob("*.json")} - {"EXPECTED.json"}
    assert files == set(EXPECTED)


@pytest.mark.parametrize(("name", "code"), sorted(EXPECTED.items()))
def test_invalid_example_is_refused_with_its_code(name, code):
    with pytest.raises(ProtocolError) as info:
        parse_message((EXAMPLES / "invalid" / name).read_text())
    assert info.value.code == code
    assert info.value.message  # a reason a person can read


def test_a_spec_kind_is_required_and_has_no_default_in_the_schema():
    """Issue 19: with a default ``kind``, a schema validator read ``{}`` as a Blank."""
    schema = json.loads(render_schema())
    for name in ("WhyCon", "ArucoBoard", "Blank"):
        d = schema["$defs"][name]
        assert "kind" in d["required"], name
        assert "default" not in d["properties"]["kind"], name
    with pytest.raises(ProtocolError) as info:
        parse_message((EXAMPLES / "invalid" / "show_spec_without_kind.json").read_text())
    assert "kind" in info.value.message


def test_px_per_mm_bounds_are_inclusive_in_schema_and_parser():
    screen = json.loads(render_schema())["$defs"]["ScreenGeometry"]["properties"]["px_per_mm"]
    assert screen["minimum"] == 0.5 and screen["maximum"] == 100.0
    assert "exclusiveMinimum" not in screen
    assert parse_message((EXAMPLES / "valid" / "hello_smallest_px_per_mm.json").read_text())


@pytest.mark.parametrize(("name", "code"), sorted(EXPECTED.items()))
def test_error_messages_show_json_values_not_python_reprs(name, code):
    with pytest.raises(ProtocolError) as info:
        parse_message((EXAMPLES / "invalid" / name).read_text())
    for python_only in ("True", "False", "None", "<class"):
        assert python_only not in info.value.message, info.value.message


def test_a_bool_version_is_named_as_json():
    with pytest.raises(ProtocolError) as info:
        parse_message('{"version": true, "type": "ping", "ping_id": 1, "t1_station_s": 0}')
    assert "version true is not supported" in info.value.message
    with pytest.raises(ProtocolError) as info:
        parse_message('{"type": "ping"}')
    assert "version (missing)" in info.value.message


def test_protocol_md_names_every_error_code_close_code_and_dictionary():
    """The prose and the implementation agree on the lists (issue 19: DICT_4X4_100 was missing)."""
    from dynmarker.markers.dictionaries import PREDEFINED
    from dynmarker.protocol import close_codes

    text = (EXAMPLES.parent / "PROTOCOL.md").read_text(encoding="utf-8")
    schema = json.loads(render_schema())
    for code in schema["$defs"]["Error"]["properties"]["code"]["enum"]:
        assert f"| `{code}` |" in text, code
    for name in dir(close_codes):
        value = getattr(close_codes, name)
        if isinstance(value, int) and name.isupper():
            assert f"| {value} |" in text, name
    for code in (1003, 1007, 1009, 1011):
        assert f"| {code} |" in text
    for dictionary in PREDEFINED:
        assert f"| {dictionary} |" in text, dictionary
    for word in ("MUST", "SHOULD", "RFC 2119"):
        assert word in text
