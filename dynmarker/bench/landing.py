"""``dynmarker-bench landing``: Monte Carlo landings in fast mode, dynamic marker vs static ones.

For each seed the scenario draws a start offset and yaw, wind, latencies,
noise and the display's clock offset (``Scenario.sample``); the same seeds
are flown with each strategy:

* ``dynamic`` — the dynamic marker (WhyCon far, ArUco board near, rescaled);
* ``static_aruco`` — one ArUco board at the largest size that fits, always;
* ``static_whycon`` — one WhyCon at the largest size, always (no yaw).

A landing succeeds when the vehicle touched down within ``--success-radius-m``
of the screen centre. Runs go to a process pool (``--jobs``, default the
number of CPUs). Progress on stderr; ``--json`` prints one JSON object.

``--variants`` flies the dynamic marker again on the same seeds with the
station's pairing weakened, to show what the timing logic and the id banks
each prevent (the wrong-model count is against the simulator's truth):

* ``banks-off`` — ``--no-id-banks`` with the main timing mode: the timeline
  alone keeps frames from being measured with the wrong config;
* ``timing-none`` — ``--timing none``: every frame paired with the newest
  commanded config; only the id banks protect;
* ``naive`` — both: the paper's failure case.

Each reports ``wrong_model_per_1000_paired`` (wrong-model poses per 1000
paired poses). Static markers never change, so they have no variants.

Speed: ``speedup_per_process`` (simulated time over the summed wall time of
the runs, what one core does) is the headline; ``speedup_total`` (simulated
time over the bench's wall time, all workers together; also kept under its
old name ``speedup_vs_realtime``) is beside it.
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

STRATEGIES = ("dynamic", "static_aruco", "static_whycon")
#: variant -> how it changes (timing mode, id banks) of the main runs; None: keep.
VARIANTS: dict[str, tuple[str | None, bool | None]] = {
    "banks-off": (None, False),
    "timing-none": ("none", None),
    "naive": ("none", False),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from dynmarker.sim.scenarios import SCENARIOS

    parser.add_argument("--runs", type=int, default=20, help="seeds per strategy")
    parser.add_argument("--scenario", choices=tuple(SCENARIOS), default="default")
    parser.add_argument("--strategies", default=",".join(STRATEGIES), help="comma-separated subset")
    parser.add_argument(
        "--camera",
        choices=("640x480", "1280x720", "320x240"),
        default=None,
        help="camera preset (default: the scenario's)",
    )
    parser.add_argument(
        "--no-range",
        dest="range",
        action="store_false",
        default=True,
        help="skip the detection-range sweep",
    )
    parser.add_argument(
        "--start-height-m",
        type=float,
        default=None,
        help="start (and hover) height; each seed jitters it by -0.1..+0.2 m as usual",
    )
    parser.add_argument(
        "--start-offset-m",
        type=float,
        default=None,
        help="mean start offset; each seed draws 0.4..2 times it as usual",
    )
    parser.add_argument(
        "--search-policy",
        choices=("strict", "fallback", "abort", "off"),
        default="fallback",
        help="what the search does when it times out (see dynmarker-station sim)",
    )
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=None, help="worker processes (CPUs)")
    parser.add_argument("--success-radius-m", type=float, default=0.10)
    parser.add_argument(
        "--timing",
        choices=("paper-safe", "paper-optimised", "timeline", "none"),
        default="timeline",
    )
    parser.add_argument("--no-id-banks", dest="id_banks", action="store_false", default=True)
    parser.add_argument(
        "--variants",
        default="",
        help="comma-separated, dynamic marker only: banks-off (no id banks), timing-none "
        "(newest config for every frame), naive (both); e.g. banks-off,timing-none",
    )
    parser.add_argument(
        "--no-attitude",
        action="store_true",
        help="do not level poses with the autopilot's attitude (take the camera as level)",
    )
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--per-run", action="store_true", help="include every run in the JSON")
    parser.add_argument("--plot", default=None, help="write a PNG of every run's final errors")


def one_landing(
    scenario_name: str,
    seed: int,
    strategy: str,
    timing: str = "timeline",
    id_banks: bool = True,
    camera: str | None = None,
    variant: str = "main",
    attitude: str = "telemetry",
    start: tuple[float | None, float | None] = (None, None),
    search_policy: str = "fallback",
    *,
    overrides: dict | None = None,
) -> dict:
    """One fast-mode landing; the summary fields the bench needs. ``camera``: a camera
    preset in place of the scenario's; ``overrides``: scenario fields set on the seed's
    instance (``dynmarker-bench study`` conditions); ``start``: (start height, start
    offset) around which the seed draws its start (None: the scenario's)."""
    from dynmarker.sim.scenarios import scenario
    from dynmarker.station.pipeline import PipelineConfig
    from dynmarker.station.sim_cli import landing_options
    from dynmarker.station.sim_fast import SimOptions, run_fast

    sc = start_scenario(scenario(scenario_name), *start).sample(seed)
    if camera is not None:
        sc = sc.with_overrides(camera=camera)
    if overrides:
        sc = sc.with_overrides(**overrides)
    opt = SimOptions(
        pipeline=PipelineConfig(
            strategy=strategy,
            timing=timing,
            id_banks=id_banks,
            attitude=attitude,
            landing=landing_options(search_policy),
        ),
        log_frames=False,
    )
    t0 = time.perf_counter()
    s = run_fast(sc, opt).summary
    keys = (
        "landed",
        "final_error_m",
        "yaw_error_deg",
        "duration_s",
        "marker_changes",
        "wrong_model_poses",
        "invalidated_frames",
        "frames",
        "frames_with_pose",
        "never_acquired",
        "first_aruco_pose_height_m",
        "switch_distance_m",
        "camera",
        "timing",
        "id_banks",
        "max_tilt_deg",
        "attitude_fallback_frames",
        "unsafe_descents",
    )
    out = {k: s.get(k) for k in keys}
    out["searched"] = bool((s.get("search") or {}).get("started_s") is not None)
    out["beacon_fixes_flown"] = (s.get("beacon") or {}).get("fixes_flown", 0)
    out.update(seed=seed, strategy=strategy, variant=variant, wall_s=time.perf_counter() - t0)
    out["sim_s"] = s["duration_s"]
    return out


def start_scenario(sc, start_height_m: float | None, start_offset_m: float | None):
    """``sc`` starting around ``start_height_m`` (also its hover height) and
    ``start_offset_m``; ``Scenario.sample`` then jitters both per seed."""
    over: dict = {}
    if start_height_m is not None:
        if not (math.isfinite(start_height_m) and 0.3 <= start_height_m <= 40.0):
            raise ValueError(f"--start-height-m must be in [0.3, 40] m, got {start_height_m}")
        over.update(start_height_m=start_height_m, hover_height_m=start_height_m)
    if start_offset_m is not None:
        if not (math.isfinite(start_offset_m) and 0.0 < start_offset_m <= 20.0):
            raise ValueError(f"--start-offset-m must be in (0, 20] m, got {start_offset_m}")
        over.update(start_offset_m=start_offset_m)
    return sc.with_overrides(**over) if over else sc


def _init_worker() -> None:
    """One OpenCV thread per worker: the pool already keeps every core busy, and
    per-call thread hand-offs between processes sharing the cores only cost."""
    import cv2

    cv2.setNumThreads(1)


def _mean(xs: list[float]) -> float | None:
    return round(float(np.mean(xs)), 4) if xs else None


def aggregate(runs: list[dict], success_radius_m: float) -> dict:
    ok = [r for r in runs if r["landed"] and r["final_error_m"] <= success_radius_m]
    landed = [r for r in runs if r["landed"]]
    err = [r["final_error_m"] for r in landed]
    return {
        "runs": len(runs),
        "success_rate": round(len(ok) / len(runs), 4) if runs else None,
        "landed_rate": round(len(landed) / len(runs), 4) if runs else None,
        "never_acquired_rate": round(sum(bool(r["never_acquired"]) for r in runs) / len(runs), 4)
        if runs
        else None,
        "final_error_m_mean": _mean(err),
        "final_error_m_p95": round(float(np.percentile(err, 95)), 4) if err else None,
        "yaw_error_deg_mean": _mean([r["yaw_error_deg"] for r in landed]),
        "yaw_error_deg_p95": round(
            float(np.percentile([r["yaw_error_deg"] for r in landed], 95)), 3
        )
        if landed
        else None,
        "time_to_land_s_mean": _mean([r["duration_s"] for r in landed]),
        "marker_changes_mean": _mean([r["marker_changes"] for r in runs]),
        "wrong_model_poses": int(sum(r["wrong_model_poses"] for r in runs)),
        "poses_paired": int(sum(r.get("frames_with_pose") or 0 for r in runs)),
        "wrong_model_per_1000_paired": _per_1000(
            sum(r["wrong_model_poses"] for r in runs),
            sum(r.get("frames_with_pose") or 0 for r in runs),
        ),
        "invalidated_frames_mean": _mean([r["invalidated_frames"] for r in runs]),
        "max_tilt_deg_mean": _mean([r["max_tilt_deg"] for r in runs if r.get("max_tilt_deg")]),
        "unsafe_descents": int(sum(r.get("unsafe_descents") or 0 for r in runs)),
        "searched_rate": round(sum(bool(r.get("searched")) for r in runs) / len(runs), 4)
        if runs
        else None,
        "first_aruco_pose_height_m_mean": _mean(
            [r["first_aruco_pose_height_m"] for r in runs if r["first_aruco_pose_height_m"]]
        ),
        # Landings that flew on the beacon's fixes (acquired beyond WhyCon's range).
        "beacon_used_rate": round(
            sum(bool(r.get("beacon_fixes_flown")) for r in runs) / len(runs), 4
        )
        if runs
        else None,
    }


def _per_1000(n: int, of: int) -> float | None:
    return round(1000.0 * n / of, 3) if of else None


def make_tasks(args: argparse.Namespace, strategies: list[str], variants: list[str]) -> list:
    """The landings to fly: ``one_landing``'s positional arguments (scenario, seed,
    strategy, timing, id_banks, camera, variant, attitude, start, search_policy)."""
    seeds = range(args.first_seed, args.first_seed + args.runs)
    att = "none" if getattr(args, "no_attitude", False) else "telemetry"
    start = (getattr(args, "start_height_m", None), getattr(args, "start_offset_m", None))
    policy = getattr(args, "search_policy", "fallback")
    tasks = [
        (
            args.scenario,
            seed,
            st,
            args.timing,
            args.id_banks,
            args.camera,
            "main",
            att,
            start,
            policy,
        )
        for st in strategies
        for seed in seeds
    ]
    for v in variants:
        timing, banks = VARIANTS[v]
        timing = args.timing if timing is None else timing
        banks = args.id_banks if banks is None else banks
        tasks += [
            (args.scenario, seed, "dynamic", timing, banks, args.camera, v, att, start, policy)
            for seed in seeds
        ]
    return tasks


def run(args: argparse.Namespace) -> int:
    strategies = [s.strip() for s in args.strategies.split(",") if s.strip()]
    bad = [s for s in strategies if s not in STRATEGIES]
    if bad or not strategies:
        print(f"unknown strategies {bad}; known: {', '.join(STRATEGIES)}", file=sys.stderr)
        return 2
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        print(f"unknown variants {bad}; known: {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    if args.runs < 1:
        print(f"--runs must be >= 1, got {args.runs}", file=sys.stderr)
        return 2
    if args.jobs is not None and args.jobs < 1:
        print(f"--jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    try:
        start_scenario(scenario_of(args), args.start_height_m, args.start_offset_m)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    jobs = args.jobs or os.cpu_count() or 1
    tasks = make_tasks(args, strategies, variants)
    results: dict[str, list[dict]] = {st: [] for st in strategies}
    variant_results: dict[str, list[dict]] = {v: [] for v in variants}

    def keep(r: dict) -> None:
        if r["variant"] == "main":
            results[r["strategy"]].append(r)
        else:
            variant_results[r["variant"]].append(r)

    t0 = time.perf_counter()
    done = 0
    if jobs == 1:
        iterator = (one_landing(*t) for t in tasks)
        for r in iterator:
            done += 1
            keep(r)
            _progress(done, len(tasks), r, t0)
    else:
        ctx = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(
            max_workers=jobs, mp_context=ctx, initializer=_init_worker
        ) as pool:
            futures = [pool.submit(one_landing, *t) for t in tasks]
            for fut in as_completed(futures):
                r = fut.result()
                done += 1
                keep(r)
                _progress(done, len(tasks), r, t0)
    wall = time.perf_counter() - t0
    every = [r for rs in (*results.values(), *variant_results.values()) for r in rs]
    sim_total = sum(r["sim_s"] for r in every)
    run_wall = sum(r["wall_s"] for r in every)
    out: dict = {
        st: aggregate(sorted(rs, key=lambda r: r["seed"]), args.success_radius_m)
        for st, rs in results.items()
    }
    if variants:
        out["variants"] = {}
        for v, rs in variant_results.items():
            agg = aggregate(sorted(rs, key=lambda r: r["seed"]), args.success_radius_m)
            timing, banks = rs[0]["timing"], rs[0]["id_banks"]
            out["variants"][v] = {"strategy": "dynamic", "timing": timing, "id_banks": banks, **agg}
    sc = scenario_of(args)
    speedup_total = round(sim_total / wall, 2) if wall > 0 else None
    out.update(
        scenario=args.scenario,
        camera=sc.camera,
        screen=sc.screen,
        timing=args.timing,
        id_banks=args.id_banks,
        runs_per_strategy=args.runs,
        attitude="none" if args.no_attitude else "telemetry",
        start_height_m=args.start_height_m,
        start_offset_m=args.start_offset_m,
        search_policy=args.search_policy,
        success_radius_m=args.success_radius_m,
        jobs=jobs,
        wall_s=round(wall, 2),
        sim_s_total=round(sim_total, 1),
        # The headline: what one process does (the runs' own wall times summed).
        speedup_per_process=round(sim_total / run_wall, 2) if run_wall > 0 else None,
        speedup_total=speedup_total,
        speedup_vs_realtime=speedup_total,  # the old name of speedup_total
    )
    if args.range:
        out["detection_range"] = detection_range(sc)
    if args.plot:
        out["plot"] = str(plot_runs(args.plot, results, args.success_radius_m, args.scenario))
    if args.per_run:
        out["per_run"] = {st: sorted(rs, key=lambda r: r["seed"]) for st, rs in results.items()}
        for v, rs in variant_results.items():
            out["per_run"][f"dynamic/{v}"] = sorted(rs, key=lambda r: r["seed"])
    if args.json:
        print(json.dumps(out, default=_plain))
    else:
        rows = [(st, out[st]) for st in strategies]
        rows += [(f"dynamic/{v}", a) for v, a in out.get("variants", {}).items()]
        for name, a in rows:
            print(
                f"{name:20s} success {a['success_rate']:.0%}  error "
                f"{_cm(a['final_error_m_mean'])} (p95 {_cm(a['final_error_m_p95'])})  yaw "
                f"{_deg(a['yaw_error_deg_mean'])}  time {a['time_to_land_s_mean']} s  "
                f"wrong-model poses {a['wrong_model_poses']} "
                f"({a['wrong_model_per_1000_paired']} per 1000 paired)"
            )
        print(
            f"{out['speedup_per_process']}x real time per process "
            f"({out['speedup_total']}x in total with {jobs} jobs, wall {out['wall_s']} s)"
        )
    return 0


def plot_runs(path: str, results: dict[str, list[dict]], radius_m: float, name: str) -> str:
    """Final position error against final yaw error, one dot per landing and strategy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    colours = {"dynamic": "tab:green", "static_aruco": "tab:orange", "static_whycon": "tab:blue"}
    for st, rs in results.items():
        landed = [r for r in rs if r["landed"]]
        n_fail = len(rs) - len(landed)
        ax.scatter(
            [100 * r["final_error_m"] for r in landed],
            [r["yaw_error_deg"] for r in landed],
            s=12,
            color=colours.get(st),
            label=f"{st}: {len(landed)}/{len(rs)} landed"
            + (f", {n_fail} never landed" if n_fail else ""),
        )
    ax.axvline(100 * radius_m, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel("final position error [cm]")
    ax.set_ylabel("final yaw error [deg]")
    ax.set_title(f"Monte Carlo landings, fast mode, scenario {name}")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def scenario_of(args: argparse.Namespace):
    from dynmarker.sim.scenarios import scenario

    sc = scenario(args.scenario)
    return sc.with_overrides(camera=args.camera) if args.camera else sc


def detection_range(sc, frames: int = 20, rate: float = 0.9, seed: int = 7) -> dict:
    """Largest camera height (m, 0.1 m steps) at which the rig's largest WhyCon and
    largest ArUco board are *correctly* detected in >= ``rate`` of frames, plus the
    switch distance the marker controller derives. The paper's rig: ArUco range
    1.5 m, switch at 1.2 m.

    The scenes, the success rule (the right config among a distractor of the same
    family, position within 5 % of the distance) and the rendering are the perception
    harness's (:mod:`dynmarker.bench.perception_eval`); the frames are the rig's own
    (its camera, link and sensor: JPEG, rolling shutter, exposure), camera level
    with a small random offset and yaw, cold detection.
    """
    from dynmarker.bench.perception_eval import MarkerBench
    from dynmarker.control.marker_controller import MarkerController
    from dynmarker.geometry.camera import preset
    from dynmarker.geometry.transforms import inv_T, make_T, rot_z
    from dynmarker.markers.screen_presets import screen_preset
    from dynmarker.markers.specs import WhyCon
    from dynmarker.sim.vehicle import R_BODY_CAM_DOWN, screen_pose
    from dynmarker.sim.world import CameraRig

    cam = preset(sc.camera)
    scr = screen_preset(sc.screen).geometry()
    mc = MarkerController(cam, scr)
    whycon = mc.update(None, 0.0).model_spec
    board = mc.largest_board_specs()[0]
    # Distractors: the same family's next config (other ratio, other ids).
    whycon_other = WhyCon(
        outer_diameter_mm=whycon.outer_diameter_mm,
        inner_diameter_mm=min(0.8 * whycon.outer_diameter_mm, whycon.inner_diameter_mm * 1.35),
    )
    board_other = board.model_copy(update={"ids": tuple(i + 50 for i in board.ids)})
    T_world_marker = screen_pose()
    rig = CameraRig(cam, scr, T_world_marker, sc.image, seed=seed)

    def render(fb, T_cam_marker, rng, deg):
        # The rig takes the camera's pose in the world; the harness gives T_cam_marker.
        return rig.capture(T_world_marker @ inv_T(T_cam_marker), fb)

    benches = {
        "whycon": MarkerBench(
            "whycon",
            cam,
            scr,
            whycon,
            whycon_other,
            marker_size_m=whycon.outer_diameter_mm / 1000,
            render=render,
        ),
        "aruco_board": MarkerBench(
            "aruco_board",
            cam,
            scr,
            board,
            board_other,
            marker_size_m=board.marker_length_mm / 1000,
            render=render,
        ),
    }
    rng = np.random.default_rng(seed)
    rates: dict[str, dict[str, float]] = {"whycon": {}, "aruco_board": {}}
    best = {"whycon": None, "aruco_board": None}
    failed = {"whycon": False, "aruco_board": False}
    for h in np.arange(0.5, 6.01, 0.1):
        hits = {"whycon": 0, "aruco_board": 0}
        for _ in range(frames):
            xy = rng.uniform(-0.1, 0.1, 2)
            T_world_cam = make_T(
                rot_z(float(rng.uniform(-0.6, 0.6))) @ R_BODY_CAM_DOWN, np.array([xy[0], xy[1], h])
            )
            T_cam_marker = inv_T(T_world_cam) @ T_world_marker
            for fam, bench in benches.items():
                hits[fam] += bench.frame(T_cam_marker, rng, None).correct
        for fam in hits:
            r = hits[fam] / frames
            rates[fam][f"{h:.1f}"] = round(r, 2)
            # The range: up to the first height where the rate falls short.
            if r >= rate and not failed[fam]:
                best[fam] = round(float(h), 1)
            elif r < rate:
                failed[fam] = True
        if hits["whycon"] == 0 and hits["aruco_board"] == 0:
            break
    return {
        "whycon_outer_mm": round(whycon.outer_diameter_mm, 1),
        "aruco_marker_mm": round(board.marker_length_mm, 1),
        "whycon_range_m": best["whycon"],
        "aruco_range_m": best["aruco_board"],
        "switch_distance_m": round(mc.switch_distance_m, 3),
        "detection_rate_min": rate,
        "success_rule": "right config (distractor searched too), position within 5 % of distance",
        "rates": rates,
    }


def _cm(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} cm"


def _deg(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}°"


def _plain(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return str(v)


def _progress(done: int, total: int, r: dict, t0: float) -> None:
    el = time.perf_counter() - t0
    eta = el / done * (total - done)
    name = r["strategy"] if r.get("variant", "main") == "main" else f"dynamic/{r['variant']}"
    print(
        f"[{done}/{total}] {name:13s} seed {r['seed']:3d}: "
        f"{'landed' if r['landed'] else 'NOT landed'} err {100 * r['final_error_m']:.1f} cm "
        f"yaw {r['yaw_error_deg']:.1f}° in {r['sim_s']:.1f} s sim / {r['wall_s']:.1f} s wall "
        f"(elapsed {el:.0f} s, eta {eta:.0f} s)",
        file=sys.stderr,
        flush=True,
    )
