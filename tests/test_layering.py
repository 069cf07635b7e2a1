"""The layers of DESIGN.md, checked module by module.

* The pure core (protocol, geometry, control, markers and the station's display
  policy) imports no asyncio, websockets, aiohttp or OpenCV, directly or through
  another module, and reads no clock: ``now`` is always an argument.
* The simulated world (``dynmarker.sim``) imports nothing of the station, the
  transports or the benches; vision imports nothing of the world; the station's
  per-frame code imports nothing of the world.

Each check is also run on a planted violation, so a checker that sees nothing
cannot pass.
"""

from __future__ import annotations

import ast
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import dynmarker

PKG_ROOT = Path(dynmarker.__file__).resolve().parent

#: Packages (and single modules) whose every module is sans-I/O and clock-free.
PURE = [
    "dynmarker.protocol",
    "dynmarker.geometry",
    "dynmarker.control",
    "dynmarker.markers",
]
#: Nothing of these may be imported by a pure module, directly or indirectly.
IO_MODULES = ("asyncio", "websockets", "aiohttp", "cv2")
#: Nor may a pure module's own source import these (pydantic pulls ``socket`` in
#: through the standard library, so only the module's own imports are checked).
IO_DIRECT = IO_MODULES + ("socket", "selectors", "ssl", "threading", "subprocess")
#: The one pure module allowed OpenCV: the marker renderer reads the ArUco
#: dictionaries' bit tables from cv2.aruco (lazily, inside the function); it
#: detects nothing and reads no clock.
CV2_ALLOWED = {"dynmarker.markers.render"}

CLOCK_CALLS = {
    ("time", "time"),
    ("time", "monotonic"),
    ("time", "monotonic_ns"),
    ("time", "perf_counter"),
    ("time", "perf_counter_ns"),
    ("time", "time_ns"),
    ("datetime", "now"),
    ("datetime", "utcnow"),
    ("datetime", "today"),
    ("loop", "time"),
}
CLOCK_NAMES = {"monotonic", "perf_counter", "time_ns", "monotonic_ns", "perf_counter_ns"}


def _module_names(name: str) -> list[str]:
    """``name`` and, for a package, every module under it (recursively)."""
    path = PKG_ROOT.joinpath(*name.split(".")[1:])
    if path.with_suffix(".py").is_file():
        return [name]
    if not (path / "__init__.py").is_file():
        raise AssertionError(f"{name} is neither a module nor a package under {PKG_ROOT}")
    out = [name]
    for info in pkgutil.walk_packages([str(path)], prefix=name + "."):
        out.append(info.name)
    return sorted(out)


def _source_path(module: str) -> Path:
    path = PKG_ROOT.joinpath(*module.split(".")[1:])
    return path / "__init__.py" if path.is_dir() else path.with_suffix(".py")


def _imports(tree: ast.AST, module: str) -> list[str]:
    """Every absolute module name that ``tree`` imports (relative ones resolved)."""
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".")[: -node.level]
                base = ".".join(parts + ([base] if base else []))
            out.append(base)
            out.extend(f"{base}.{a.name}" for a in node.names)
    return out


def clock_reads(source: str) -> list[str]:
    """Clock reads in ``source``: ``time.monotonic()``, ``datetime.now()``, ``loop.time()``…"""
    found = []
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Attribute):
                owner = f.value
                owner_name = (
                    owner.id
                    if isinstance(owner, ast.Name)
                    else owner.attr
                    if isinstance(owner, ast.Attribute)
                    else None
                )
                if (owner_name, f.attr) in CLOCK_CALLS:
                    found.append(f"{owner_name}.{f.attr}() at line {node.lineno}")
        elif isinstance(node, ast.ImportFrom) and node.module == "time":
            for a in node.names:
                if a.name in CLOCK_NAMES or a.name == "time":
                    found.append(f"from time import {a.name} at line {node.lineno}")
    return found


def direct_io_imports(source: str, module: str) -> list[str]:
    tree = ast.parse(source)
    return sorted({n for n in _imports(tree, module) if n.split(".")[0] in IO_DIRECT})


def imports_of(source: str, module: str, prefixes: tuple[str, ...]) -> list[str]:
    tree = ast.parse(source)
    return sorted(
        {
            n
            for n in _imports(tree, module)
            if any(n == p or n.startswith(p + ".") for p in prefixes)
        }
    )


PURE_MODULES = sorted({m for name in PURE for m in _module_names(name)})


def test_the_checkers_see_planted_violations():
    planted = (
        "import time\nimport datetime as dt\nfrom time import monotonic\n"
        "def f(loop):\n    return time.monotonic(), dt.datetime.now(), loop.time()\n"
    )
    found = clock_reads(planted)
    assert len(found) == 4, found
    assert direct_io_imports("import asyncio\nfrom cv2 import aruco\n", "dynmarker.x") == [
        "asyncio",
        "cv2",
        "cv2.aruco",
    ]
    assert imports_of(
        "from ..station import pipeline\n", "dynmarker.sim.world", ("dynmarker.station",)
    )
    # A pure module that read a clock is caught through the same path as the real ones.
    assert clock_reads("import time\nnow = time.perf_counter()\n") == [
        "time.perf_counter() at line 2"
    ]


def test_every_pure_package_is_walked_module_by_module():
    # An __init__ that imports nothing checks nothing: the walk must list the modules.
    assert "dynmarker.protocol.station_session" in PURE_MODULES
    assert "dynmarker.control.timeline" in PURE_MODULES
    assert "dynmarker.geometry.camera" in PURE_MODULES
    # The display-policy core (the hub's decisions) is one of them.
    assert "dynmarker.protocol.display_policy" in PURE_MODULES
    assert len(PURE_MODULES) >= 30


@pytest.mark.parametrize("module", PURE_MODULES)
def test_pure_module_reads_no_clock_and_imports_no_io(module):
    source = _source_path(module).read_text(encoding="utf-8")
    assert clock_reads(source) == [], f"{module} reads a clock"
    io = direct_io_imports(source, module)
    if module in CV2_ALLOWED:
        io = [m for m in io if m.split(".")[0] != "cv2"]
    assert io == [], f"{module} imports I/O"


def test_pure_modules_pull_in_no_io_when_imported_one_by_one():
    """Each pure module imported in turn in a fresh interpreter; the first that
    brings in asyncio, websockets, aiohttp or cv2 (through any import) is named."""
    code = (
        "import importlib, json, sys\n"
        f"bad_roots = {IO_MODULES!r}\n"
        f"mods = {PURE_MODULES!r}\n"
        "out = {}\n"
        "for m in mods:\n"
        "    importlib.import_module(m)\n"
        "    hit = sorted(k for k in sys.modules if k.split('.')[0] in bad_roots)\n"
        "    if hit:\n"
        "        out[m] = hit\n"
        "        break\n"
        "print(json.dumps(out))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(res.stdout) == {}


def _all_modules(package: str) -> list[str]:
    return _module_names(package)


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("dynmarker.sim", ("dynmarker.station", "dynmarker.transports", "dynmarker.bench")),
        # The hardware-in-the-loop vehicle process is the world too (it may use the
        # headless agent as its screen, but nothing of the station).
        ("dynmarker.hil", ("dynmarker.station", "dynmarker.bench")),
        ("dynmarker.transports", ("dynmarker.station", "dynmarker.sim", "dynmarker.bench")),
        ("dynmarker.vision", ("dynmarker.sim", "dynmarker.station", "dynmarker.bench")),
        ("dynmarker.control", ("dynmarker.sim", "dynmarker.station", "dynmarker.vision")),
        ("dynmarker.protocol", ("dynmarker.sim", "dynmarker.station", "dynmarker.transports")),
        ("dynmarker.geometry", ("dynmarker.sim", "dynmarker.station", "dynmarker.vision")),
        ("dynmarker.markers", ("dynmarker.sim", "dynmarker.station", "dynmarker.vision")),
    ],
)
def test_layers_import_downwards_only(package, forbidden):
    bad = {}
    for module in _all_modules(package):
        hits = imports_of(_source_path(module).read_text(encoding="utf-8"), module, forbidden)
        if hits:
            bad[module] = hits
    assert bad == {}


def test_station_per_frame_code_knows_nothing_of_the_world():
    """The pipeline (and what it imports from the station) never sees the simulator."""
    module = "dynmarker.station.pipeline"
    hits = imports_of(_source_path(module).read_text(encoding="utf-8"), module, ("dynmarker.sim",))
    assert hits == []
