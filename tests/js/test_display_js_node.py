"""Run the display's pure modules (protocol.js, render.js, display_session.js) under node.

The fixtures are written here from the Python side (parse_message verdicts,
render() images, DisplaySession transcripts), so both languages are checked
against the same inputs.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

sys.path.insert(0, str(HERE))
import make_protocol_fixtures  # noqa: E402
import make_render_fixtures  # noqa: E402
import make_session_fixtures  # noqa: E402


def _node() -> str:
    node = shutil.which("node")
    if node is None:
        msg = "node is not installed (apt-get install nodejs); the JS tests need node >= 18"
        if os.environ.get("DYNMARKER_REQUIRE_BROWSER") == "1":
            pytest.fail(msg)  # CI installs node: a missing one is a broken set-up, not a skip
        pytest.skip(msg)
    version = subprocess.run([node, "--version"], capture_output=True, text=True).stdout
    if int(version.lstrip("v").split(".")[0]) < 18:
        pytest.skip(f"node {version.strip()} is too old for node --test (needs >= 18)")
    return node


def test_protocol_and_render_js_under_node(tmp_path: Path) -> None:
    node = _node()
    env = dict(os.environ)
    env["DYNMARKER_PROTOCOL_FIXTURES"] = str(make_protocol_fixtures.build(tmp_path))
    env["DYNMARKER_RENDER_FIXTURES"] = str(make_render_fixtures.build(tmp_path))
    env["DYNMARKER_SESSION_FIXTURES"] = str(make_session_fixtures.build(tmp_path))
    files = sorted(str(p) for p in HERE.glob("*.test.mjs"))
    assert len(files) >= 3, files
    proc = subprocess.run(
        [node, "--test", *files], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    tail = (proc.stdout + proc.stderr)[-3000:]
    # The failing tests' own reports, not just the summary at the end.
    failures = [block for block in proc.stdout.split("# Subtest:") if "\nnot ok " in block]
    assert proc.returncode == 0, "\n".join(f[:3000] for f in failures[:3]) + tail
    # node --test prints "# pass N" / "# fail 0": make sure tests really ran.
    passed = [line for line in proc.stdout.splitlines() if line.startswith("# pass ")]
    assert passed and int(passed[-1].split()[-1]) >= 80, tail
