"""``dynmarker-bench faults``: landings in fast mode under injected faults.

Each fault class of ``dynmarker.sim.faults.FAULT_CLASSES`` (display
disconnect mid-landing, a display that never acks, lost / duplicated /
reordered / delayed messages, a video freeze, dropped frames, a display
clock jump) is flown over ``--runs`` seeds with the dynamic marker. An
*unsafe descent* is a descent commanded on a step whose newest fix (the
predictor carries the pose between fixes) was missing, of the wrong model or
older than 0.5 s (0.1 s per metre of height above 5 m; ground truth decides).

A display that never acks is not recoverable by design: no marker change is
ever confirmed, so no frame can be paired without id banks and the vehicle
must hold — the figure to look at there is ``unsafe_descents`` (0), not the
success rate.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from dynmarker.sim.faults import FAULT_CLASSES
    from dynmarker.sim.scenarios import SCENARIOS

    parser.add_argument("--runs", type=int, default=10, help="seeds per fault class")
    parser.add_argument("--scenario", choices=tuple(SCENARIOS), default="default")
    parser.add_argument(
        "--faults", default=",".join(FAULT_CLASSES), help="comma-separated fault classes"
    )
    parser.add_argument("--camera", choices=("640x480", "1280x720", "320x240"), default=None)
    parser.add_argument("--no-id-banks", dest="id_banks", action="store_false", default=True)
    parser.add_argument("--jobs", type=int, default=None)
    parser.add_argument("--success-radius-m", type=float, default=0.10)
    parser.add_argument("--json", action="store_true")


def one_faulty_landing(
    scenario_name: str, seed: int, fault: str, id_banks: bool, camera: str | None
) -> dict:
    from dynmarker.sim.faults import FAULT_CLASSES
    from dynmarker.sim.scenarios import scenario
    from dynmarker.station.pipeline import PipelineConfig
    from dynmarker.station.sim_fast import SimOptions, run_fast

    sc = scenario(scenario_name).sample(seed)
    if camera is not None:
        sc = sc.with_overrides(camera=camera)
    opt = SimOptions(
        pipeline=PipelineConfig(id_banks=id_banks),
        faults=FAULT_CLASSES[fault],
        log_frames=False,
        acquire_timeout_s=None,
    )
    t0 = time.perf_counter()
    s = run_fast(sc, opt).summary
    return {
        "fault": fault,
        "seed": seed,
        "landed": s["landed"],
        "final_error_m": s["final_error_m"],
        "yaw_error_deg": s["yaw_error_deg"],
        "duration_s": s["duration_s"],
        "unsafe_descents": s["unsafe_descents"],
        "wrong_model_poses": s["wrong_model_poses"],
        "retransmits": s["retransmits"],
        "wall_s": time.perf_counter() - t0,
    }


def run(args: argparse.Namespace) -> int:
    from dynmarker.sim.faults import FAULT_CLASSES

    faults = [f.strip() for f in args.faults.split(",") if f.strip()]
    bad = [f for f in faults if f not in FAULT_CLASSES]
    if bad or not faults:
        print(f"unknown fault classes {bad}; known: {', '.join(FAULT_CLASSES)}", file=sys.stderr)
        return 2
    if args.runs < 1:
        print(f"--runs must be >= 1, got {args.runs}", file=sys.stderr)
        return 2
    if args.jobs is not None and args.jobs < 1:
        print(f"--jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.success_radius_m) and args.success_radius_m > 0):
        print(
            f"--success-radius-m must be a finite number > 0, got {args.success_radius_m}",
            file=sys.stderr,
        )
        return 2
    jobs = args.jobs or os.cpu_count() or 1
    tasks = [
        (args.scenario, seed, f, args.id_banks, args.camera)
        for f in faults
        for seed in range(args.runs)
    ]
    results: dict[str, list[dict]] = {f: [] for f in faults}
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        futures = [pool.submit(one_faulty_landing, *t) for t in tasks]
        for i, fut in enumerate(as_completed(futures), 1):
            r = fut.result()
            results[r["fault"]].append(r)
            print(
                f"[{i}/{len(tasks)}] {r['fault']:20s} seed {r['seed']:3d}: "
                f"{'landed' if r['landed'] else 'NOT landed'} "
                f"err {100 * r['final_error_m']:.1f} cm unsafe {r['unsafe_descents']} "
                f"({r['wall_s']:.1f} s)",
                file=sys.stderr,
                flush=True,
            )
    out = {"faults": {}, "runs": args.runs, "scenario": args.scenario}
    for f, rs in results.items():
        ok = [r for r in rs if r["landed"] and r["final_error_m"] <= args.success_radius_m]
        landed = [r["final_error_m"] for r in rs if r["landed"]]
        out["faults"][f] = {
            "success_rate": round(len(ok) / len(rs), 4),
            "final_error_m_mean": round(float(np.mean(landed)), 4) if landed else None,
            "unsafe_descents": int(sum(r["unsafe_descents"] for r in rs)),
            "wrong_model_poses": int(sum(r["wrong_model_poses"] for r in rs)),
            "time_to_land_s_mean": round(
                float(np.mean([r["duration_s"] for r in rs if r["landed"]])), 2
            )
            if landed
            else None,
        }
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps(out))
    else:
        for f, a in out["faults"].items():
            print(
                f"{f:20s} success {a['success_rate']:.0%}  unsafe descents {a['unsafe_descents']}"
                f"  wrong-model poses {a['wrong_model_poses']}"
            )
    return 0
