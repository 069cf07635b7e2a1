"""``dynmarker-bench``: each benchmark is a module here with add_arguments/run."""

from __future__ import annotations

import sys

from dynmarker.station.cli import _dispatch

BENCHES = {
    "protocol": ("dynmarker.bench.protocol", "show→displayed round trips and clock sync"),
    "perception": ("dynmarker.bench.perception", "detector speed, range and accuracy"),
    "timing": ("dynmarker.bench.timing", "invalidated frames and wrong-model poses per mode"),
    "landing": ("dynmarker.bench.landing", "Monte Carlo landings in fast mode"),
    "frame-cost": (
        "dynmarker.bench.frame_cost",
        "one landing's CPU per frame by stage, and the floor of a faithful frame",
    ),
    "study": ("dynmarker.bench.study", "a resumable grid of landings, local or on a Dask cluster"),
    "faults": ("dynmarker.bench.faults", "landings under injected faults"),
    "hil": ("dynmarker.bench.hil", "landings through run over MAVLink (separate vehicle process)"),
    "attacks": ("dynmarker.bench.attacks", "red-team attacks during real-time landings"),
    "conformance": (
        "dynmarker.bench.conformance",
        "check a display or a station against PROTOCOL.md",
    ),
}


def main(argv: list[str] | None = None) -> int:
    return _dispatch("dynmarker-bench", "dynmarker benchmarks", BENCHES, argv)


if __name__ == "__main__":
    sys.exit(main())
