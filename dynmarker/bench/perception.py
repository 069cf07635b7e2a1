"""``dynmarker-bench perception``: detector speed, range and accuracy on synthetic frames.

Every frame comes from :class:`~dynmarker.sim.synthetic_camera.SyntheticCamera`
with its defaults (optical blur, noise, gamma 2.2, the preset's lens
distortion, textured ground) and a known ``T_cam_marker``; the detectors are
the real ones (:mod:`dynmarker.vision.whycon`, :mod:`dynmarker.vision.aruco`).

* time per frame (detection + pose only; the frames are rendered first):
  WhyCon tracking (``track=True`` on a smooth sequence), WhyCon cold (state
  reset, whole frame), ArUco board (``aruco_board``: as the station runs it,
  tracking: the last board decoded where the last pose puts it, then the
  tracking window) and ArUco board cold (state reset, whole frame), on
  the 640×480 and 1280×720 presets; a 3×2 board of 5 cm markers from
  1.6 m down to 0.8 m; and the synthetic camera's own time per frame
  (``synthetic_camera_ms_*``, framebuffer pyramid already built);
* detection rate against apparent size: WhyCon outer diameter and 4×4 ArUco
  side in pixels, nominal = fx · size / distance (at a tilt the foreshortened
  axis is shorter by cos(tilt)); each frame is detected cold with a random
  yaw, tilt direction and offset; the smallest size from which every larger
  size tested reaches 95 % is the minimum;
* position error of a 15 cm marker at 1 m and 3 m (640×480), the WhyCon
  error at 20 px diameter relative to the distance, and at 40° tilt and
  50 px the WhyCon normal and perspective-corrected centre errors;
* ``--plot PNG``: detection rate and position error against distance for
  both families, 15 cm markers, 640×480 preset.

The screen is a 17" full-HD panel (384 × 216 mm): a 15 cm marker with its
quiet zone fits.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from collections.abc import Callable

import numpy as np

from dynmarker.bench.perception_eval import (
    DEGRADATIONS,
    MIN_SIZE_DEGRADATIONS,
    REL_TOL,
    MarkerBench,
    Stats,
    judge,
    min_size,
    sample_view,
)
from dynmarker.geometry.camera import CameraModel, preset
from dynmarker.geometry.pose import normal_angle_rad, viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard, WhyCon
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.vision.aruco import ArucoBoardDetector

SCREEN = ScreenGeometry(width_px=1920, height_px=1080, px_per_mm=5.0)
MARKER_M = 0.150
WHYCON_15 = WhyCon(outer_diameter_mm=150.0, inner_diameter_mm=75.0)
ARUCO_15 = ArucoBoard(ids=(0,), marker_length_mm=150.0)
# Distractors: another config of the family, searched for too ("the right config").
WHYCON_15_OTHER = WhyCon(outer_diameter_mm=150.0, inner_diameter_mm=105.0)
ARUCO_15_OTHER = ArucoBoard(ids=(7,), marker_length_mm=150.0)
CLEAN = DEGRADATIONS["clean"]
#: The degradation table's sizes, px, and its tilt (the viewing-angle loss at 45 deg).
TABLE_SIZES_PX = (20, 40)
TABLE_TILT_DEG = {"viewing_angle": 45.0}
BOARD_TIMING = ArucoBoard(
    ids=(0, 1, 2, 3, 4, 5), cols=3, rows=2, marker_length_mm=50.0, separation_mm=12.0
)
WHYCON_SIZES_PX = (6, 7, 8, 9, 10, 11, 12, 13, 14, 16, 18, 20, 24, 30)
ARUCO_SIZES_PX = (10, 11, 12, 13, 14, 15, 16, 17, 18, 20, 22, 26, 30)
PLOT_DISTANCES_M = tuple(float(d) for d in np.round(np.geomspace(0.5, 12.0, 20), 3))
MIN_RATE = 0.95


def _whycon_detector_cls():
    """The WhyCon detector if dynmarker.vision.whycon exists (it is written separately)."""
    try:
        from dynmarker.vision.whycon import WhyConDetector
    except ImportError:
        return None
    return WhyConDetector


def _whycon_detect(det, img, models, t_s: float, *, track: bool):
    return det.detect(img, models, t_s, track=track)


def _pcts(values_ms: list[float]) -> tuple[float, float]:
    v = sorted(values_ms)
    p50 = statistics.median(v)
    p95 = v[min(len(v) - 1, int(math.ceil(0.95 * len(v))) - 1)]
    return round(p50, 3), round(p95, 3)


def _time_calls(fn: Callable[[int], object], n: int) -> tuple[list[float], int, list[float]]:
    """Wall-clock ms per call, detections, and CPU ms per call (all threads of the process:
    the work done, whatever else the machine is busy with)."""
    times, cpu, hits = [], [], 0
    for k in range(n):
        c0 = time.process_time()
        t0 = time.perf_counter()
        out = fn(k)
        times.append(1000.0 * (time.perf_counter() - t0))
        cpu.append(1000.0 * (time.process_time() - c0))
        hits += out is not None
    return times, hits, cpu


def _trajectory(n: int, d0: float, d1: float, seed: int) -> list[np.ndarray]:
    """A smooth descent with slow tilt and yaw changes (as the vehicle sees the screen)."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * math.pi)
    out = []
    for k in range(n):
        s = k / max(1, n - 1)
        a = phase + 2 * math.pi * s
        out.append(
            viewing_T_cam_marker(
                d0 + (d1 - d0) * s,
                tilt_rad=math.radians(15 + 10 * math.sin(a)),
                tilt_azimuth_rad=a,
                yaw_rad=0.5 * math.sin(0.7 * a),
                target_marker_m=np.array([0.05 * math.cos(a), 0.04 * math.sin(a), 0.0]),
            )
        )
    return out


def timing(camera: CameraModel, frames: int, seed: int = 0) -> dict:
    """Per-frame detection time (ms, p50/p95) and detection counts on one camera."""
    sc = SyntheticCamera(camera, SCREEN)
    rng = np.random.default_rng(seed)
    out: dict = {}
    wc = _whycon_detector_cls()
    if wc is not None:
        fb = render(WHYCON_15, SCREEN)
        models = {1: WHYCON_15.model_3d()}
        imgs = [sc.capture(fb, T, rng=rng) for T in _trajectory(frames, 3.0, 1.5, seed)]
        det = wc(camera)
        _whycon_detect(det, imgs[0], models, 0.0, track=True)  # warm-up
        det.reset()
        t, hits, cpu = _time_calls(
            lambda k: _whycon_detect(det, imgs[k], models, 0.033 * k, track=True), frames
        )
        out["whycon_track_ms"] = (*_pcts(t), hits, _pcts(cpu)[0])
        cold = wc(camera)

        def cold_detect(k: int):
            cold.reset()
            return _whycon_detect(cold, imgs[k], models, 0.033 * k, track=False)

        t, hits, cpu = _time_calls(cold_detect, frames)
        out["whycon_cold_ms"] = (*_pcts(t), hits, _pcts(cpu)[0])
    fb = render(BOARD_TIMING, SCREEN)
    models_b = {1: BOARD_TIMING.model_3d()}
    poses = _trajectory(frames, 1.6, 0.8, seed + 1)
    sc.capture(fb, poses[0], rng=rng)  # builds the framebuffer's pyramid once
    imgs: list[np.ndarray] = []
    t, _, cpu = _time_calls(lambda k: imgs.append(sc.capture(fb, poses[k], rng=rng)), frames)
    out["synthetic_camera_ms"] = (*_pcts(t), None, _pcts(cpu)[0])
    det_a = ArucoBoardDetector(camera)
    det_a.detect(imgs[0], models_b, 0.0)  # warm-up
    det_a.reset()
    t, hits, cpu = _time_calls(lambda k: det_a.detect(imgs[k], models_b, 0.033 * k), frames)
    out["aruco_board_ms"] = (*_pcts(t), hits, _pcts(cpu)[0])

    def aruco_cold(k: int):
        det_a.reset()
        return det_a.detect(imgs[k], models_b, 0.033 * k)

    t, hits, cpu = _time_calls(aruco_cold, frames)
    out["aruco_board_cold_ms"] = (*_pcts(t), hits, _pcts(cpu)[0])
    return out


def _bench(family: str, camera: CameraModel) -> MarkerBench:
    """The harness for one family, 15 cm markers, with a distractor config of its family."""
    if family == "whycon":
        if _whycon_detector_cls() is None:
            raise RuntimeError("dynmarker.vision.whycon is not available")
        return MarkerBench(
            "whycon", camera, SCREEN, WHYCON_15, WHYCON_15_OTHER, marker_size_m=MARKER_M
        )
    return MarkerBench(
        "aruco_board", camera, SCREEN, ARUCO_15, ARUCO_15_OTHER, marker_size_m=MARKER_M
    )


def errors_at(
    bench: MarkerBench, distance_m: float, frames: int, seed: int, tilt_deg: float = 5.0
) -> Stats:
    """The harness's stats at a distance (converted to the apparent size)."""
    size_px = bench.camera.fx * MARKER_M / distance_m
    return bench.at_size(size_px, CLEAN, frames, seed, tilt_deg)


def whycon_tilt40(bench: MarkerBench, frames: int, seed: int, diameter_px: float = 50.0) -> dict:
    """Normal and perspective-corrected centre errors at 40 degrees tilt and 50 px."""
    rng = np.random.default_rng(seed)
    n_err, n_err_best, c_err, c_err_ellipse, hits = [], [], [], [], 0
    cam = bench.camera
    for _ in range(frames):
        T = sample_view(rng, cam, MARKER_M, diameter_px, 40.0)
        d = bench.detect_cold(bench.render(bench.framebuffer, T, rng, CLEAN))
        if not judge(d, T, bench.TRUE_ID).correct:
            continue
        hits += 1
        n_err.append(math.degrees(normal_angle_rad(T[:3, :3], d.T_cam_marker[:3, :3])))
        alt = d.T_cam_marker_alt
        best = n_err[-1]
        if alt is not None:
            best = min(best, math.degrees(normal_angle_rad(T[:3, :3], alt[:3, :3])))
        n_err_best.append(best)
        truth_px = cam.project_points(T[:3, 3][None])[0]
        centre = d.extra.get("center_px")
        if centre is None:
            centre = cam.project_points(d.T_cam_marker[:3, 3][None])[0]
        c_err.append(float(np.linalg.norm(np.asarray(centre, float) - truth_px)))
        if d.extra.get("ellipse_center_px") is not None:
            e = np.asarray(d.extra["ellipse_center_px"], float)
            c_err_ellipse.append(float(np.linalg.norm(e - truth_px)))

    def med(v):
        return round(float(np.median(v)), 4) if v else None

    return {
        "whycon_normal_err_deg_tilt40": med(n_err),
        "whycon_normal_err_deg_tilt40_best_of_two": med(n_err_best),
        "whycon_center_err_px_tilt40": med(c_err),
        "whycon_ellipse_center_err_px_tilt40": med(c_err_ellipse),
        "whycon_rate_tilt40_50px": hits / frames,
    }


def sizes_by_degradation(cam: CameraModel, frames: int, seed: int, families: list[str]) -> dict:
    """Issue 12's honest minimum sizes: correct detections only, per degradation."""
    out: dict = {}
    for i, name in enumerate(MIN_SIZE_DEGRADATIONS):
        deg = DEGRADATIONS[name]
        row: dict = {"description": deg.description}
        for fam in families:
            bench = _bench(fam, cam)
            sizes = WHYCON_SIZES_PX if fam == "whycon" else ARUCO_SIZES_PX
            stats, best = bench.rates_by_size(sizes, deg, frames, seed + 1000 * i)
            key = "whycon_min_diameter_px" if fam == "whycon" else "aruco_min_side_px"
            row[key] = best
            row[f"{key}_rates"] = {k: round(v.rate, 3) for k, v in sorted(stats.items())}
        out[name] = row
    return out


def degradation_table(cam: CameraModel, frames: int, seed: int, families: list[str]) -> dict:
    """Rates and errors of both families at 20 and 40 px under every named degradation."""
    out: dict = {}
    for i, (name, deg) in enumerate(DEGRADATIONS.items()):
        tilt = TABLE_TILT_DEG.get(name, 15.0)
        row: dict = {"description": deg.description, "tilt_deg": tilt}
        for fam in families:
            bench = _bench(fam, cam)
            for size in TABLE_SIZES_PX:
                st = bench.at_size(size, deg, frames, seed + 100 * i + size, tilt)
                row[f"{fam}_{size}px"] = st.as_dict()
        out[name] = row
    return out


def range_curves(camera: CameraModel, frames: int, seed: int) -> dict:
    """Detection rate and median position error against distance, both families."""
    out: dict = {"distances_m": list(PLOT_DISTANCES_M), "fx_px": camera.fx}
    families = ["aruco_board"] + (["whycon"] if _whycon_detector_cls() else [])
    for name in families:
        bench = _bench(name, camera)
        rates, errs = [], []
        for i, dist in enumerate(PLOT_DISTANCES_M):
            st = errors_at(bench, dist, frames, seed + 100 * i)
            rates.append(st.rate)
            errs.append(None if st.rel_err_median is None else st.rel_err_median * dist)
        out[name] = {"rate": rates, "median_err_m": errs}
    return out


def plot_range(curves: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = curves["distances_m"]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True)
    styles = {
        "whycon": ("WhyCon (15 cm outer)", "tab:orange", "o"),
        "aruco_board": ("ArUco 4x4 (15 cm side)", "tab:green", "s"),
    }
    for name, (label, colour, mk) in styles.items():
        if name not in curves:
            continue
        c = curves[name]
        ax1.plot(d, [100 * r for r in c["rate"]], marker=mk, color=colour, label=label)
        pts = [(x, 100 * e / x) for x, e in zip(d, c["median_err_m"], strict=True) if e]
        if pts:
            ax2.plot(*zip(*pts, strict=True), marker=mk, color=colour, label=label)
    ax1.axhline(95, color="gray", lw=0.8, ls="--")
    ax1.set_ylabel("detection rate (%)")
    ax1.set_ylim(-3, 103)
    ax1.legend(loc="lower left")
    ax1.set_title(
        "15 cm markers, 640x480 preset (fx 457 px), tilt 0-10 deg, synthetic camera", fontsize=10
    )
    fx = float(curves.get("fx_px", 457.0))

    ax2.set_yscale("log")
    ax2.set_ylabel("median position error (% of distance)")
    ax2.set_xlabel("distance camera - marker (m)")
    ax2.set_xscale("log")
    ax2.set_xticks([0.5, 1, 2, 3, 5, 8, 12])
    ax2.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax2.grid(True, which="both", alpha=0.3)
    ax1.grid(True, alpha=0.3)
    ax2.set_xlim(0.45, 13.5)
    ticks_px = [100, 50, 30, 20, 14, 10, 7]
    top = ax1.twiny()  # the same log distance axis, labelled with the apparent size
    top.set_xscale("log")
    top.set_xlim(ax2.get_xlim())
    top.set_xticks([fx * MARKER_M / p for p in ticks_px], labels=[str(p) for p in ticks_px])
    top.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    top.set_xlabel("apparent size (px): WhyCon outer diameter, ArUco side", fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_all(
    frames: int = 40,
    timing_frames: int = 200,
    seed: int = 0,
    plot: str | None = None,
    only: str = "all",
):
    result: dict = {
        "frames_per_point": frames,
        "timing_frames": timing_frames,
        "seed": seed,
        "loadavg_1min_start": round(os.getloadavg()[0], 2),
        "notes": [],
    }
    whycon_ok = _whycon_detector_cls() is not None
    if not whycon_ok:
        result["notes"].append("dynmarker.vision.whycon not importable: WhyCon keys are null")
    if only in ("all", "whycon") and whycon_ok:
        from dynmarker.bench import whycon_limits

        result.update(whycon_limits.run(frames, seed))
    if only == "whycon":
        result["loadavg_1min_end"] = round(os.getloadavg()[0], 2)
        return result
    if only in ("all", "timing"):
        for res, cam_name in (("640", "640x480"), ("1280", "1280x720")):
            t = timing(preset(cam_name), timing_frames, seed)
            for key in (
                "whycon_track_ms",
                "whycon_cold_ms",
                "aruco_board_ms",
                "aruco_board_cold_ms",
                "synthetic_camera_ms",
            ):
                base = key[: -len("_ms")]
                p50, p95, hits, cpu50 = t.get(key, (None, None, None, None))
                result[f"{base}_ms_p50_{res}"] = p50
                result[f"{base}_ms_p95_{res}"] = p95
                result[f"{base}_cpu_ms_p50_{res}"] = cpu50
                result[f"{base}_detected_{res}"] = (
                    None if hits is None else f"{hits}/{timing_frames}"
                )
        for key in ("whycon_track", "whycon_cold", "aruco_board", "aruco_board_cold"):
            result[f"{key}_ms_p50"] = result[f"{key}_ms_p50_640"]
            result[f"{key}_ms_p95"] = result[f"{key}_ms_p95_640"]
    if only == "timing":
        result["loadavg_1min_end"] = round(os.getloadavg()[0], 2)
        return result

    cam = preset("640x480")
    families = ["aruco_board"] + (["whycon"] if whycon_ok else [])
    aruco = _bench("aruco_board", cam)
    for tilt, suffix in ((0.0, ""), (40.0, "_tilt40")):
        stats, best = aruco.rates_by_size(ARUCO_SIZES_PX, CLEAN, frames, seed + 1 + int(tilt))
        result[f"aruco_rate_by_side_px{suffix}"] = {k: v.rate for k, v in sorted(stats.items())}
        result[f"aruco_min_side_px{suffix}"] = best
        # The old rule (any detection, right or wrong), beside it for comparison.
        result[f"aruco_min_side_px{suffix}_any_detection"] = min_size(
            {k: v.any_rate for k, v in stats.items()}, MIN_RATE
        )
    for dist in (1.0, 3.0):
        st = errors_at(aruco, dist, frames, seed + 3 + int(dist))
        med, p95 = st.rel_err_median, st.rel_err_p95
        result[f"aruco_err_m_at_{dist:g}m"] = None if med is None else round(med * dist, 5)
        result[f"aruco_err_m_p95_at_{dist:g}m"] = None if p95 is None else round(p95 * dist, 5)
        result[f"aruco_rate_at_{dist:g}m"] = st.rate

    keys = (
        "whycon_min_diameter_px",
        "whycon_min_diameter_px_tilt40",
        "whycon_err_m_at_1m",
        "whycon_err_m_at_3m",
        "whycon_rel_err_at_20px",
    )
    for k in keys:
        result[k] = None
    if whycon_ok:
        wc = _bench("whycon", cam)
        for tilt, suffix in ((0.0, ""), (40.0, "_tilt40")):
            stats, best = wc.rates_by_size(WHYCON_SIZES_PX, CLEAN, frames, seed + 11 + int(tilt))
            result[f"whycon_rate_by_diameter_px{suffix}"] = {
                k: v.rate for k, v in sorted(stats.items())
            }
            result[f"whycon_min_diameter_px{suffix}"] = best
            result[f"whycon_min_diameter_px{suffix}_any_detection"] = min_size(
                {k: v.any_rate for k, v in stats.items()}, MIN_RATE
            )
        for dist in (1.0, 3.0):
            st = errors_at(wc, dist, frames, seed + 13 + int(dist))
            med, p95 = st.rel_err_median, st.rel_err_p95
            result[f"whycon_err_m_at_{dist:g}m"] = None if med is None else round(med * dist, 5)
            result[f"whycon_err_m_p95_at_{dist:g}m"] = None if p95 is None else round(p95 * dist, 5)
            result[f"whycon_rate_at_{dist:g}m"] = st.rate
        st = wc.at_size(20.0, CLEAN, frames, seed + 17, 5.0)
        result["whycon_rel_err_at_20px"] = (
            None if st.rel_err_median is None else round(st.rel_err_median, 5)
        )
        result.update(whycon_tilt40(wc, frames, seed + 18))
    if only in ("all", "degradations"):
        result["success_rule"] = (
            f"right config (a distractor config of the family is searched too) and position "
            f"within {100 * REL_TOL:g} % of the distance; cold detection"
        )
        result["min_sizes_by_degradation"] = sizes_by_degradation(cam, frames, seed + 20, families)
        result["degradations"] = degradation_table(cam, max(10, frames // 2), seed + 40, families)
    if plot:
        curves = range_curves(cam, max(10, frames * 3 // 4), seed + 50)
        plot_range(curves, plot)
        result["range_curves"] = curves
        result["plot"] = plot
    result["loadavg_1min_end"] = round(os.getloadavg()[0], 2)
    return result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the JSON result")
    parser.add_argument("--frames", type=int, default=40, help="frames per size / distance point")
    parser.add_argument("--timing-frames", type=int, default=200, help="frames per timing run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--only",
        choices=("all", "timing", "accuracy", "whycon", "acquisition"),
        default="all",
        help="'timing': only the per-frame times (quick, for re-measuring); "
        "'accuracy': no timing, no degradation tables; "
        "'whycon': only WhyCon at its limit (occlusion, 70 deg, tiny rings, false fixes, cost); "
        "'acquisition': only "
        "acquisition_range_m and false_fixes (dynmarker.bench.acquisition)",
    )
    parser.add_argument(
        "--acq-trials",
        type=int,
        default=20,
        help="trials per distance for acquisition_range_m (>= 95 %% must give a correct fix)",
    )
    parser.add_argument(
        "--false-fix-frames",
        type=int,
        default=1000,
        help="marker-free moving-ground frames per family for false_fixes",
    )
    parser.add_argument(
        "--rigs",
        default="default,paper,1280x720",
        help="comma-separated rigs for acquisition_range_m (default, paper, 1280x720)",
    )
    parser.add_argument(
        "--plot",
        metavar="PNG",
        help="write the range plot (detection rate and "
        "position error against distance) to this PNG",
    )


def run(args: argparse.Namespace) -> int:
    if args.frames < 5 or args.timing_frames < 10:
        print("--frames must be >= 5 and --timing-frames >= 10")
        return 2
    from dynmarker.bench import acquisition

    rigs = [r for r in args.rigs.split(",") if r]
    bad = [r for r in rigs if r not in acquisition.RIGS]
    if bad or args.acq_trials < 1 or args.false_fix_frames < 1:
        print(
            f"--rigs must name {', '.join(acquisition.RIGS)} (got {bad}); "
            "--acq-trials and --false-fix-frames must be >= 1"
        )
        return 2
    if args.only == "acquisition":
        result = {}
    else:
        result = run_all(args.frames, args.timing_frames, args.seed, args.plot, args.only)
    if args.only in ("all", "acquisition"):
        result.update(acquisition.run_keys(rigs, args.acq_trials, args.false_fix_frames, args.seed))
    if args.json:
        print(json.dumps(result, indent=2, default=_json_default))
        return 0
    for k, v in result.items():
        if not isinstance(v, dict | list):
            print(f"{k:<44} {v}")
    return 0


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
