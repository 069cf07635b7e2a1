"""Write what Python's parse_message says about many frames, for protocol.js to match.

Run as ``python tests/js/make_protocol_fixtures.py OUT_DIR``. The frames are
every file under protocol/examples/ plus a deterministic corpus of mutations
of valid messages (each field deleted or replaced by values that probe
pydantic's lax coercions). For each frame the verdict is either the parsed
message (model_dump in JSON mode) or the ProtocolError code and seq.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dynmarker.protocol.messages import ProtocolError, parse_message

ROOT = Path(__file__).resolve().parents[2]

_BASES: list[dict] = [
    {
        "version": 1,
        "type": "hello",
        "display_id": "tab-1.a:b_c",
        "agent": "browser",
        "screen": {"width_px": 800, "height_px": 600, "px_per_mm": 4.5},
        "refresh_hz": 60,
        "token": "t0k",
    },
    {"version": 1, "type": "welcome", "session_id": "s1", "display_id": "d", "read_only": False},
    {
        "version": 1,
        "type": "show",
        "seq": 5,
        "config_id": 2,
        "t_sent_station_s": 12.5,
        "spec": {"kind": "whycon", "outer_diameter_mm": 40, "inner_diameter_mm": 20},
    },
    {
        "version": 1,
        "type": "show",
        "seq": 6,
        "config_id": 3,
        "t_sent_station_s": 13.0,
        "spec": {
            "kind": "aruco_board",
            "dictionary": "DICT_5X5_100",
            "ids": [1, 2, 3, 4],
            "cols": 2,
            "rows": 2,
            "marker_length_mm": 20,
            "separation_mm": 2,
            "rotation_deg": 45,
            "center_offset_mm": [1.5, -2],
        },
    },
    {
        "version": 1,
        "type": "show",
        "seq": 7,
        "config_id": 0,
        "t_sent_station_s": 1,
        "spec": {"kind": "blank"},
    },
    {
        "version": 1,
        "type": "ack",
        "seq": 3,
        "config_id": 4,
        "stage": "displayed",
        "t_display_s": 1.25,
    },
    {"version": 1, "type": "ping", "ping_id": 9, "t1_station_s": 100.125},
    {
        "version": 1,
        "type": "pong",
        "ping_id": 9,
        "t1_station_s": 100.125,
        "t2_display_s": 5.5,
        "t3_display_s": 5.75,
    },
    {"version": 1, "type": "error", "code": "bad_json", "message": "x", "seq": 4},
]

#: Replacement values, written as JSON text so floats like 3.0 and 1e400 survive.
_PALETTE = [
    "null",
    "true",
    "false",
    "0",
    "1",
    "-1",
    "2",
    "3.0",
    "1.5",
    "-0",
    "1e2",
    "1e400",
    "9007199254740992",
    "9007199254740993",
    "9007199254740993.0",
    "16",
    "16384",
    "16385",
    "0.5",
    "0.50001",
    "100",
    "100.0000001",
    "360",
    "-360.5",
    "1000",
    "10000",
    "10000.01",
    '""',
    '"x"',
    '"1"',
    '" 2 "',
    '"1_0"',
    '"3.0"',
    '"1.5"',
    '"inf"',
    '"nan"',
    '"1e3"',
    '"true"',
    '"Yes"',
    '"off"',
    '"2"',
    '"hello"',
    '"browser"',
    '"headless"',
    '"received"',
    '"displayed"',
    '"DICT_4X4_50"',
    '"DICT_9X9_50"',
    '"blank"',
    '"whycon"',
    '"aruco_board"',
    '"internal"',
    '"a b"',
    '"tab\\n"',
    '"\\u00e9"',
    '"' + "a" * 64 + '"',
    '"' + "a" * 65 + '"',
    "[]",
    "[1]",
    "[1, 2]",
    "[1.5, 2]",
    '["1", "2"]',
    "[1, 2, 3]",
    "[1, 1]",
    "[0, 49]",
    "[0, 50]",
    "{}",
    '{"kind": "blank"}',
    '{"width_px": 16, "height_px": 16, "px_per_mm": 1}',
]


def _mutations(root: dict, node: dict, prefix: tuple = ()) -> list[str]:
    """Every field of ``node`` (inside ``root`` at ``prefix``) deleted or replaced."""
    out = []
    for key, value in node.items():
        path = prefix + (key,)
        for repl in [None, *_PALETTE]:
            out.append(_replace(root, path, repl))
        if isinstance(value, dict):
            out.extend(_mutations(root, value, path))
    out.append(_replace(root, prefix + ("extra_field",), "1"))
    return out


def _replace(base: dict, path: tuple, repl: str | None) -> str:
    """JSON text of ``base`` with the value at ``path`` replaced (None: deleted)."""
    marker = "\u0000REPL\u0000"
    obj = json.loads(json.dumps(base))
    node = obj
    for key in path[:-1]:
        node = node[key]
    if repl is None:
        node.pop(path[-1], None)
        return json.dumps(obj)
    node[path[-1]] = marker
    return json.dumps(obj).replace(json.dumps(marker), repl)


def corpus() -> list[str]:
    texts: list[str] = []
    for path in sorted((ROOT / "protocol" / "examples").rglob("*")):
        if path.is_file():
            texts.append(path.read_text(encoding="utf-8"))
    for base in _BASES:
        texts.append(json.dumps(base))
        texts.extend(_mutations(base, base))
    texts += [
        "",
        " ",
        "{",
        "[]",
        "1",
        '"x"',
        "null",
        "NaN",
        '{"version": NaN}',
        "{} x",
        '{"version": 1, "type": "ack", "seq": 1, "seq": 2}',
        "\ufeff{}",
        '{"a": "\u0001"}',
        '{"version": 1.0, "type": "ping", "ping_id": 1, "t1_station_s": 0}',
        '{"version": true, "type": "ping"}',
        '{"type": "zzz", "version": 1, "seq": true}',
        '{"version": 1, "type": "zzz", "seq": 5.0}',
        '{"version": 1, "type": 7}',
        # Python's exact recursion limit depends on its stack depth: probe well either side.
        "[" * 500 + "]" * 500,
        "[" * 5000 + "]" * 5000,
        '{"a":' * 5000 + "1" + "}" * 5000,
        '{"version": 1, "seq": ' + "1" * 4301 + "}",
        '{"version": 1, "seq": ' + "1" * 4300 + "}",
        '{"version": 1, "type": "error", "code": "internal", "message": "' + "x" * 300000 + '"}',
        '{"version": 1, "type": "error", "code": "internal", "message": "\\ud800"}',
        '{"version": 1, "type": "hello", "display_id": "x", "agent": "browser", "screen": '
        '{"width_px": 800, "height_px": 600, "px_per_mm": 4}, "token": "'
        + "\U0001f600" * 256
        + '"}',
        '{"version": 1, "type": "hello", "display_id": "x", "agent": "browser", "screen": '
        '{"width_px": 800, "height_px": 600, "px_per_mm": 4}, "token": "'
        + "\U0001f600" * 257
        + '"}',
    ]
    return texts


def verdict(text: str) -> dict:
    try:
        msg = parse_message(text)
    except ProtocolError as exc:
        return {"code": exc.code, "seq": exc.seq}
    return {"message": msg.model_dump(mode="json")}


def build(out_dir: Path) -> Path:
    cases = [{"text": t, **verdict(t)} for t in corpus()]
    path = out_dir / "protocol_cases.json"
    path.write_text(json.dumps({"cases": cases}))
    return path


if __name__ == "__main__":
    print(build(Path(sys.argv[1])))
