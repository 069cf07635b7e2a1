"""Measure each family's accuracy curve against apparent size: the marker controller's table.

    python -m dynmarker.bench.accuracy_table --frames 20 --out dynmarker/control/accuracy_table.json

WhyCon (outer diameter) and the ArUco board (4x4 marker side): the perception
bench's harness (``perception_eval.MarkerBench``, 15 cm markers, the 640x480
preset, its clean degradation, 5 deg tilt): per apparent size, the correct-fix
rate and the median position error relative to the distance. The beacon is a
bearing: its pixel error (median over acquisition trials of the default rig at
10 and 20 m, ``bench.acquisition``), turned into a position error by the
controller with the distance and the camera's focal length.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

SIZES_PX = (8, 10, 12, 14, 18, 24, 32, 48, 72, 110)


def measure(frames: int, beacon_trials: int, seed: int = 0) -> dict:
    from dynmarker.bench import acquisition as acq
    from dynmarker.bench.perception import CLEAN, _bench
    from dynmarker.geometry.camera import preset

    cam = preset("640x480")
    table: dict = {"camera": "640x480", "sizes_px": list(SIZES_PX), "families": {}}
    for fam in ("whycon", "aruco_board"):
        bench = _bench(fam, cam)
        rows = []
        for size in SIZES_PX:
            st = bench.at_size(float(size), CLEAN, frames, seed, 5.0)
            rows.append(
                {"size_px": size, "rate": round(st.rate, 4), "rel_err_median": st.rel_err_median}
            )
        table["families"][fam] = rows
    sc, camera, screen, fut = acq._setup("default", "beacon")
    errs = []
    for d in (10.0, 20.0):
        for k in range(beacon_trials):
            r = acq.trial(sc, camera, screen, fut, d, seed * 100 + k)
            if r["ok"]:
                errs.append(r["err_px"])
    table["families"]["beacon"] = {
        "bearing_err_px_median": float(np.median(errs)) if errs else None,
        "trials": 2 * beacon_trials,
        "correct": len(errs),
    }
    return table


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--beacon-trials", type=int, default=5)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if args.frames < 1 or args.beacon_trials < 1:
        print("--frames and --beacon-trials must be >= 1", file=sys.stderr)
        return 2
    table = measure(args.frames, args.beacon_trials)
    table["command"] = (
        f"python -m dynmarker.bench.accuracy_table --frames {args.frames} "
        f"--beacon-trials {args.beacon_trials} --out {args.out}"
    )
    args.out.write_text(json.dumps(table, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
