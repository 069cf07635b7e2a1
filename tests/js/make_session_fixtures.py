"""Script Python's DisplaySession and record what it sends, for display_session.js to match.

Run as ``python tests/js/make_session_fixtures.py OUT_DIR``. Each scenario is a
list of steps (``recv`` a text at ``now``, ``presented`` a seq at ``now``,
``timer`` at ``now``) and, after each step, the messages the session queued
(as JSON objects) and the shows it asked to draw.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ShowRequested

SCREEN = {"width_px": 400, "height_px": 300, "px_per_mm": 4.0}


def _show(seq: int, config_id: int, spec: dict | None = None, t: float = 10.0) -> str:
    spec = spec or {"kind": "whycon", "outer_diameter_mm": 40, "inner_diameter_mm": 20}
    return json.dumps(
        {"version": 1, "type": "show", "seq": seq, "config_id": config_id, "spec": spec,
         "t_sent_station_s": t}
    )  # fmt: skip


WELCOME = json.dumps(
    {"version": 1, "type": "welcome", "session_id": "s1", "display_id": "tab", "read_only": False}
)


def _ping(ping_id: int, t1: float) -> str:
    return json.dumps({"version": 1, "type": "ping", "ping_id": ping_id, "t1_station_s": t1})


SCENARIOS: dict[str, list[tuple]] = {
    "welcome_show_present": [
        ("recv", WELCOME, 1.0),
        ("recv", _show(0, 5), 1.1),
        ("presented", 0, 1.15),
        ("presented", 0, 1.2),  # twice: a no-op
        ("recv", _show(1, 6), 1.3),
        ("presented", 1, 1.33),
    ],
    "retransmission_reacks_with_original_times": [
        ("recv", WELCOME, 1.0),
        ("recv", _show(3, 7), 2.0),
        ("recv", _show(3, 7), 2.5),  # not yet presented: received only
        ("presented", 3, 2.6),
        ("recv", _show(3, 7), 3.0),  # both acks, original times
    ],
    "stale_show_ignored": [
        ("recv", WELCOME, 1.0),
        ("recv", _show(5, 1), 1.1),
        ("recv", _show(4, 2), 1.2),
        ("recv", _show(6, 3), 1.3),
    ],
    "spec_does_not_fit": [
        ("recv", WELCOME, 1.0),
        ("recv", _show(0, 1, {"kind": "whycon", "outer_diameter_mm": 200,
                              "inner_diameter_mm": 20}), 1.1),
        ("recv", _show(1, 2), 1.2),
    ],
    "show_and_ping_before_welcome": [
        ("recv", _ping(0, 100.5), 0.2),
        ("recv", _show(0, 1), 0.3),
        ("recv", WELCOME, 0.4),
        ("recv", WELCOME, 0.5),  # repeated welcome: nothing
    ],
    "hello_resent_until_heard": [
        ("timer", 0.5),
        ("timer", 1.0),
        ("timer", 1.5),
        ("timer", 2.0),
        ("recv", _ping(1, 50.0), 2.1),
        ("timer", 3.5),
    ],
    "bad_input_is_refused": [
        ("recv", "not json", 0.1),
        ("recv", '{"version": 2, "type": "show", "seq": 4}', 0.2),
        ("recv", '{"version": 1, "type": "zap"}', 0.3),
        ("recv", '{"version": 1, "type": "ack", "seq": 1, "config_id": 1, "stage": "received", '
                 '"t_display_s": 1}', 0.4),  # an ack is not for a display: protocol_violation
        ("recv", json.dumps({"version": 1, "type": "hello", "display_id": "x", "agent": "browser",
                             "screen": SCREEN}), 0.5),
        ("recv", '{"version": 1, "type": "error", "code": "internal", "message": "m", '
                 '"seq": 3}', 0.6),
    ],
    "error_replies_are_rate_limited": [("recv", "{", 1.0 + k * 0.001) for k in range(30)]
    + [("recv", "{", 2.0)],
}  # fmt: skip


def run(steps: list[tuple]) -> dict:
    session = DisplaySession(
        "tab", ScreenGeometry(**SCREEN), 0.0, agent="browser", refresh_hz=60.0, token="tk"
    )
    out = [{"sent": [json.loads(t) for t in session.texts_to_send()], "shows": []}]
    for step in steps:
        kind = step[0]
        if kind == "recv":
            session.receive_text(step[1], step[2])
        elif kind == "presented":
            session.presented(step[1], step[2])
        elif kind == "timer":
            t = session.get_timer()
            if t is not None and step[1] >= t:
                session.handle_timer(step[1])
        shows = [
            {"seq": e.seq, "config_id": e.config_id}
            for e in session.events_received()
            if isinstance(e, ShowRequested)
        ]
        out.append({"sent": [json.loads(t) for t in session.texts_to_send()], "shows": shows})
    return {"steps": [list(s) for s in steps], "expected": out}


def build(out_dir: Path) -> Path:
    path = out_dir / "session_cases.json"
    cases = {name: run(steps) for name, steps in SCENARIOS.items()}
    path.write_text(json.dumps({"screen": SCREEN, "cases": cases}))
    return path


if __name__ == "__main__":
    print(build(Path(sys.argv[1])))
