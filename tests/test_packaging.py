"""The wheel built from this tree, installed in a fresh virtual environment, serves the
display page: display_web/ and protocol/ ship inside the package.

The build needs no network (--no-build-isolation: setuptools and wheel come from the test
environment, see pyproject's test extra), the install none either (--no-deps --no-index);
the fresh venv reaches the already installed dependencies through a path line to this
environment's site-packages, whose own .pth files (this checkout's editable install) are
not processed, so ``dynmarker`` can only come from the wheel."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import time
import urllib.request
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md")
TREES = ("dynmarker", "display_web", "protocol")


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PIP_"))}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _sh(cmd, cwd, timeout=240) -> str:
    proc = subprocess.run(
        [str(c) for c in cmd],
        cwd=cwd,
        env=_clean_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("pkg")
    src = work / "src"
    src.mkdir()
    for name in SOURCES:
        shutil.copy2(ROOT / name, src / name)
    for name in TREES:
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    out = work / "dist"
    _sh(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-w",
            out,
            src,
        ],
        cwd=work,
    )
    (whl,) = out.glob("dynmarker-*.whl")
    return whl


@pytest.mark.slow
def test_the_wheel_carries_the_pages_and_the_protocol_files(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for tree in ("display_web", "protocol"):
            for path in (ROOT / tree).rglob("*"):
                if path.is_file() and "__pycache__" not in path.parts:
                    rel = path.relative_to(ROOT).as_posix()
                    inside = f"dynmarker/_shipped/{rel}"
                    assert inside in names, f"{rel} is not in the wheel"
                    assert z.read(inside) == path.read_bytes()
        # Only the copy: the top-level directories are not installed as packages.
        assert not [n for n in names if n.startswith(("display_web/", "protocol/"))]


@pytest.mark.slow
def test_a_fresh_venv_with_the_wheel_serves_the_display_page(wheel, tmp_path):
    venv = tmp_path / "venv"
    _sh([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp_path)
    py = venv / "bin" / "python"
    _sh(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            py,
            "install",
            "--no-deps",
            "--no-index",
            "--quiet",
            wheel,
        ],
        cwd=tmp_path,
    )
    purelib = _sh(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp_path
    ).strip()
    deps = sysconfig.get_paths()["purelib"]
    (Path(purelib) / "zz_test_dependencies.pth").write_text(deps + "\n")
    where = _sh(
        [py, "-c", "import dynmarker.resources as r; print(r.data_path('display_web'))"],
        cwd=tmp_path,
    ).strip()
    assert where == str(Path(purelib) / "dynmarker" / "_shipped" / "display_web")

    server = subprocess.Popen(
        [venv / "bin" / "dynmarker-station", "serve", "--port", "0", "--no-qr"],
        cwd=tmp_path,
        env=_clean_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        base = None
        deadline = time.monotonic() + 60
        lines = []
        while base is None and time.monotonic() < deadline:
            line = server.stdout.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r"serving on (http://127\.0\.0\.1:\d+)", line)
            if m:
                base = m.group(1)
        assert base is not None, "".join(lines)
        with urllib.request.urlopen(base + "/display", timeout=10) as r:
            assert r.status == 200 and r.headers["Content-Type"].startswith("text/html")
            assert r.read() == (ROOT / "display_web" / "index.html").read_bytes()
        with urllib.request.urlopen(base + "/web/main.js", timeout=10) as r:
            assert r.status == 200 and r.headers["Content-Type"].startswith("text/javascript")
            assert r.read() == (ROOT / "display_web" / "main.js").read_bytes()
    finally:
        server.terminate()
        server.wait(timeout=10)
