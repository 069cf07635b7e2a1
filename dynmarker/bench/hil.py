"""``dynmarker-bench hil``: landings through the hardware path (``sim --vehicle-link
mavlink``), one after the other (each is three real-time processes), per autopilot.

    dynmarker-bench hil --autopilots ardupilot,px4 --runs 3 --json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SUCCESS_RADIUS_CM = 5.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--autopilots", default="ardupilot,px4")
    p.add_argument("--runs", type=int, default=3, help="seeds per autopilot")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--scenario", default="default")
    p.add_argument("--max-time-s", type=float, default=90.0)
    p.add_argument("--json", action="store_true")


def aggregate(runs: list[dict]) -> dict:
    err = [r["final_error_cm"] for r in runs if r["landed"] and r["final_error_cm"] is not None]
    ok = [e for e in err if e < SUCCESS_RADIUS_CM]
    lt = [r["mavlink"]["station_landing_targets_sent"] or 0 for r in runs]
    return {
        "runs": len(runs),
        "landed": sum(bool(r["landed"]) for r in runs),
        f"within_{SUCCESS_RADIUS_CM:g}_cm": len(ok),
        "final_error_cm_mean": round(float(np.mean(err)), 2) if err else None,
        "final_error_cm_max": round(float(np.max(err)), 2) if err else None,
        "landing_targets_sent_mean": round(float(np.mean(lt)), 1) if lt else None,
        "wall_s_mean": round(float(np.mean([r["wall_s"] for r in runs])), 1),
    }


def run(args: argparse.Namespace) -> int:
    from dynmarker.sim.scenarios import SCENARIOS
    from dynmarker.station.sim_hil import run_hil

    autopilots = [a for a in args.autopilots.split(",") if a]
    bad = [a for a in autopilots if a not in ("ardupilot", "px4")]
    if bad or not autopilots:
        print(f"--autopilots: ardupilot and/or px4, got {args.autopilots!r}", file=sys.stderr)
        return 2
    if args.runs < 1:
        print(f"--runs must be >= 1, got {args.runs}", file=sys.stderr)
        return 2
    if args.scenario not in SCENARIOS:
        print(f"--scenario: one of {', '.join(SCENARIOS)}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    out: dict = {"scenario": args.scenario, "runs_per_autopilot": args.runs, "autopilots": {}}
    with tempfile.TemporaryDirectory(prefix="dynmarker-hil-") as tmp:
        for ap in autopilots:
            runs = []
            for seed in range(args.first_seed, args.first_seed + args.runs):
                sc = SCENARIOS[args.scenario].sample(seed)
                r = run_hil(
                    sc,
                    ap,
                    Path(tmp) / f"{ap}-{seed}",
                    scenario_name=args.scenario,
                    seed=seed,
                    max_time_s=args.max_time_s,
                )
                runs.append(r)
                if not args.json:
                    print(f"{ap} seed {seed}: landed={r['landed']} {r['final_error_cm']} cm")
            out["autopilots"][ap] = aggregate(runs)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0
