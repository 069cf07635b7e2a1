"""WhyCon at its limit (issue 14 item 2): occlusion, 70 deg views, tiny rings, false fixes, cost.

The keys of ``dynmarker-bench perception --only whycon --json`` (and of the
full run). Scenes, degradations and the success rule are the perception
harness's (:mod:`dynmarker.bench.perception_eval`): a frame counts only when
the pose is within 5 % of the distance *and* names the right config, with a
distractor config (another inner/outer ratio) searched for too.

* ``whycon_occluded_rate``: {"10": r, "25": r}: the fraction of occluded
  frames kept, over the three occluders of :mod:`dynmarker.bench.occlusion`
  (bright glare disc, dark landing leg, shadow) in equal shares, 40 px rings,
  tilt 0-30 deg, the default rig's ``realistic`` degradation. As in flight,
  the detector tracks: each trial is a short sequence (one clean frame, then
  occluded frames with the marker drifting); only the occluded frames count.
  ``whycon_occluded_rate_cold`` is the same with a reset detector per frame.
* ``whycon_tilt70_rate``: 60 px rings viewed 70 deg off the normal
  (``realistic``), detected cold.
* ``whycon_min_diameter_px_by_degradation``: per degradation, the smallest
  outer diameter from which every larger one tested gives >= 95 % correct
  frames; ``cold`` (a reset detector per frame: whole-frame search) and
  ``tracked`` (sequences of drifting frames, tracking on, every frame of the
  sequence counted, the first one's cold acquisition included).
* ``whycon_false_fixes``: detections on marker-free frames of moving textured
  ground (5 textures, a blank screen in view in half the frames, dark bars
  painted on half the frames: legs over the ground), tracking on; each
  texture's run starts by tracking the marker for 5 frames (not counted),
  then the screen goes blank.
* ``whycon_ms``: detect time per frame on a synthetic descent (tracking,
  cold, small rings).
"""

from __future__ import annotations

import math
import time

import numpy as np

from dynmarker.bench.occlusion import KINDS, paint_occluder
from dynmarker.bench.perception_eval import (
    DEGRADATIONS,
    capture_kwargs,
    judge,
    min_size,
    sample_view,
)
from dynmarker.geometry.camera import preset
from dynmarker.geometry.pose import viewing_T_cam_marker
from dynmarker.markers.render import render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Blank, WhyCon
from dynmarker.sim.synthetic_camera import SyntheticCamera
from dynmarker.vision.whycon import WhyConDetector

SCREEN = ScreenGeometry(width_px=1920, height_px=1080, px_per_mm=5.0)
MARKER_M = 0.150
SPEC = WhyCon(outer_diameter_mm=150.0, inner_diameter_mm=75.0)
OTHER = WhyCon(outer_diameter_mm=150.0, inner_diameter_mm=105.0)
TRUE_ID, WRONG_ID = 1, 2
MIN_SIZE_DEGS = ("clean", "paper_link", "motion_2px", "dim", "rolling_shutter", "realistic")
SIZES_PX = (6, 7, 8, 9, 10, 11, 12, 14, 16, 20)
SEQ_LEN = 6


class _Rig:
    def __init__(
        self, camera_name: str = "640x480", ground_seed: int = 0, options: dict | None = None
    ) -> None:
        self.camera = preset(camera_name)
        self.sc = SyntheticCamera(self.camera, SCREEN, ground_texture_seed=ground_seed)
        # As the station builds them: the ring's model carries the screen around it.
        self.models = {
            TRUE_ID: SPEC.model_3d(SCREEN.size_mm),
            WRONG_ID: OTHER.model_3d(SCREEN.size_mm),
        }
        self.fb = render(SPEC, SCREEN)
        # ``options``: WhyCon detector keyword options, to measure a variant.
        self.det = WhyConDetector(self.camera, **(options or {}))

    def capture(self, T, rng, deg, fb=None) -> np.ndarray:
        kw = capture_kwargs(deg, self.camera, T, MARKER_M, rng)
        return self.sc.capture(self.fb if fb is None else fb, T, rng=rng, **kw)

    def detect(self, img, t_s: float, track: bool):
        if not track:
            self.det.reset()
        return self.det.detect(img, self.models, t_s, track=track)


def _drift(T: np.ndarray, k: int, step_m: float) -> np.ndarray:
    """The scene moved k steps sideways (the vehicle drifting)."""
    out = T.copy()
    out[0, 3] += k * step_m
    out[1, 3] += 0.5 * k * step_m
    return out


def occluded_rates(
    fractions=(0.10, 0.25), frames: int = 60, seed: int = 0, diameter_px: float = 40.0
) -> dict:
    rig = _Rig()
    deg = DEGRADATIONS["realistic"]
    model = rig.models[TRUE_ID]
    out: dict = {"tracked": {}, "cold": {}, "by_kind": {}}
    for fi, frac in enumerate(fractions):
        key = f"{round(100 * frac)}"
        hits = {"tracked": 0, "cold": 0}
        kinds = {k: 0 for k in KINDS}
        kind_n = {k: 0 for k in KINDS}
        n = 0
        rng = np.random.default_rng(seed + 7 * fi)
        per_seq = SEQ_LEN - 1
        n_seq = max(1, int(math.ceil(frames / per_seq)))
        for s in range(n_seq):
            kind = KINDS[s % len(KINDS)]
            T0 = sample_view(rng, rig.camera, MARKER_M, diameter_px, float(rng.uniform(0, 30)))
            step = 0.004 * T0[2, 3] * float(rng.choice([-1, 1]))
            ang = float(rng.uniform(0, 2 * math.pi))
            rig.det.reset()
            rig.detect(rig.capture(T0, rng, deg), 0.0, track=True)
            for k in range(1, SEQ_LEN):
                T = _drift(T0, k, step)
                img = rig.capture(T, rng, deg)
                img = paint_occluder(
                    img,
                    rig.camera,
                    T,
                    model.center_marker_m,
                    model.outer_diameter_m / 2,
                    kind,
                    frac,
                    ang + 0.05 * k,
                )
                ok = judge(rig.detect(img, 0.033 * k, track=True), T, TRUE_ID).correct
                hits["tracked"] += ok
                kinds[kind] += ok
                kind_n[kind] += 1
                cold = WhyConDetector(rig.camera)
                hits["cold"] += judge(cold.detect(img, rig.models, 0.0), T, TRUE_ID).correct
                n += 1
        out["tracked"][key] = round(hits["tracked"] / n, 4)
        out["cold"][key] = round(hits["cold"] / n, 4)
        out["by_kind"][key] = {k: round(v / max(kind_n[k], 1), 4) for k, v in kinds.items()}
        out["frames"] = n
    return out


def tilt70_rate(frames: int = 60, seed: int = 1, diameter_px: float = 60.0) -> dict:
    rig = _Rig()
    res = {}
    for name in ("clean", "realistic"):
        deg = DEGRADATIONS[name]
        rng = np.random.default_rng(seed)
        ok = 0
        for _ in range(frames):
            T = sample_view(rng, rig.camera, MARKER_M, diameter_px, 70.0)
            ok += judge(rig.detect(rig.capture(T, rng, deg), 0.0, track=False), T, TRUE_ID).correct
        res[name] = round(ok / frames, 4)
    return res


def _rate_at(rig: _Rig, size: float, deg, frames: int, seed: int, tracked: bool) -> float:
    rng = np.random.default_rng(seed)
    ok = n = 0
    if not tracked:
        for _ in range(frames):
            T = sample_view(rng, rig.camera, MARKER_M, size, float(rng.uniform(0, 20)))
            ok += judge(rig.detect(rig.capture(T, rng, deg), 0.0, False), T, TRUE_ID).correct
            n += 1
        return ok / n
    n_seq = max(1, int(math.ceil(frames / SEQ_LEN)))
    for _ in range(n_seq):
        T0 = sample_view(rng, rig.camera, MARKER_M, size, float(rng.uniform(0, 20)))
        step = 0.003 * T0[2, 3]
        rig.det.reset()
        for k in range(SEQ_LEN):
            T = _drift(T0, k, step)
            img = rig.capture(T, rng, deg)
            ok += judge(rig.detect(img, 0.033 * k, True), T, TRUE_ID).correct
            n += 1
    return ok / n


def _rate_kept(rig: _Rig, size: float, deg, frames: int, seed: int) -> float:
    """Tracking keeps the ring at ``size``: acquired at twice the size (a cold fix where
    those work), the camera backs away over 4 frames, then holds: only the frames at
    ``size`` count, the first of them included."""
    rng = np.random.default_rng(seed)
    ok = n = 0
    n_seq = max(1, int(math.ceil(frames / SEQ_LEN)))
    for _ in range(n_seq):
        T0 = sample_view(rng, rig.camera, MARKER_M, size, float(rng.uniform(0, 20)))
        step = 0.003 * T0[2, 3]
        rig.det.reset()
        for k in range(4):
            T = T0.copy()
            T[:3, 3] *= size / (2.0 * size * (0.5 ** (k / 4.0)))  # 2x size -> size
            rig.detect(rig.capture(T, rng, deg), 0.033 * k, True)
        for k in range(SEQ_LEN):
            T = _drift(T0, k, step)
            img = rig.capture(T, rng, deg)
            ok += judge(rig.detect(img, 0.033 * (k + 4), True), T, TRUE_ID).correct
            n += 1
    return ok / n


def min_diameters(
    frames: int = 40, seed: int = 2, degs=MIN_SIZE_DEGS, options: dict | None = None
) -> dict:
    rig = _Rig(options=options)
    out: dict = {}
    for di, name in enumerate(degs):
        deg = DEGRADATIONS[name]
        row: dict = {"description": deg.description}
        for mode in ("cold", "tracked", "kept"):
            rates: dict[float, float] = {}
            misses = 0
            for i, size in enumerate(sorted(SIZES_PX, reverse=True)):
                sd = seed + 1000 * di + 31 * i
                if mode == "kept":
                    r = _rate_kept(rig, size, deg, frames, sd)
                else:
                    r = _rate_at(rig, size, deg, frames, sd, mode == "tracked")
                rates[size] = round(r, 4)
                misses += r < 0.95
                if misses >= 2:
                    break
            row[mode] = min_size(rates, 0.95)
            row[f"{mode}_rates"] = dict(sorted(rates.items()))
        out[name] = row
    return out


def false_fixes(
    n_frames: int = 1000,
    seed: int = 2024,
    n_textures: int = 5,
    detail: list | None = None,
    options: dict | None = None,
) -> dict:
    """Detections on marker-free frames of moving textured ground (see the module doc)."""
    blank = render(Blank(), SCREEN)
    deg = DEGRADATIONS["realistic"]
    per = int(math.ceil(n_frames / n_textures))
    count = done = 0
    rng = np.random.default_rng(seed)
    for t in range(n_textures):
        rig = _Rig(ground_seed=100 + t, options=options)
        model = rig.models[TRUE_ID]
        rig.det.reset()
        h = float(rng.uniform(0.6, 6.0))
        T = viewing_T_cam_marker(h, tilt_rad=math.radians(rng.uniform(0, 35)))
        # First the marker is tracked (5 frames, not counted), then the screen goes
        # blank: the tracking window and its occlusion-tolerant fit run on
        # marker-free frames too.
        for k in range(5):
            rig.det.detect(rig.capture(T, rng, deg), rig.models, -0.033 * (5 - k), track=True)
        for k in range(per):
            if done == n_frames:
                break
            # Moving: sideways over the ground, the screen in view in alternate stretches.
            Tk = T.copy()
            Tk[0, 3] += 0.01 * h * k * (1 if (k // 50) % 2 == 0 else -1) + (
                0.0 if (k // 25) % 2 == 0 else 0.8 * h
            )
            img = rig.capture(Tk, rng, deg, fb=blank)
            if k % 2 == 1:
                img = paint_occluder(
                    img,
                    rig.camera,
                    Tk,
                    model.center_marker_m + np.array([rng.uniform(-0.3, 0.3), 0, 0]),
                    model.outer_diameter_m / 2,
                    "leg",
                    0.2,
                    float(rng.uniform(0, 2 * math.pi)),
                )
            d = rig.det.detect(img, rig.models, 0.033 * k, track=True)
            if d is not None:
                count += 1
                if detail is not None:
                    detail.append((t, k, d, img))
            done += 1
    return {"frames": done, "false_fixes": count}


def cost_ms(frames: int = 120, seed: int = 3) -> dict:
    """Detect time per frame on a synthetic descent, 640x480: CPU ms (p50, p95; OpenCV on
    one thread, so a busy machine does not inflate it) and the wall-clock minimum."""
    import cv2

    n_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return _cost_ms(frames, seed)
    finally:
        cv2.setNumThreads(n_threads)


def _cost_ms(frames: int, seed: int) -> dict:
    rig = _Rig()
    deg = DEGRADATIONS["realistic"]
    rng = np.random.default_rng(seed)
    out: dict = {}
    for label, d0, d1 in (("descent_3m_to_1m", 3.0, 1.0), ("small_12m_to_8m", 12.0, 8.0)):
        imgs = []
        for k in range(frames):
            s = k / max(1, frames - 1)
            T = viewing_T_cam_marker(
                d0 + (d1 - d0) * s,
                tilt_rad=math.radians(15 + 10 * math.sin(6 * s)),
                tilt_azimuth_rad=6 * s,
                target_marker_m=np.array([0.05 * math.cos(6 * s), 0.04 * math.sin(6 * s), 0]),
            )
            imgs.append(rig.capture(T, rng, deg))
        for mode in ("track", "cold"):
            det = WhyConDetector(rig.camera)
            det.detect(imgs[0], rig.models, 0.0)
            ts, cpu, hits = [], [], 0
            for k, img in enumerate(imgs):
                if mode == "cold":
                    det.reset()
                c0 = time.process_time()
                t0 = time.perf_counter()
                d = det.detect(img, rig.models, 0.033 * k, track=mode == "track")
                ts.append(1000 * (time.perf_counter() - t0))
                cpu.append(1000 * (time.process_time() - c0))
                hits += d is not None
            out[f"{label}_{mode}_cpu_ms_p50"] = round(float(np.median(cpu)), 3)
            out[f"{label}_{mode}_cpu_ms_p95"] = round(float(np.percentile(cpu, 95)), 3)
            out[f"{label}_{mode}_wall_ms_min"] = round(float(np.min(ts)), 3)
            out[f"{label}_{mode}_detected"] = f"{hits}/{frames}"
    return out


def run(frames: int = 40, seed: int = 0, false_fix_frames: int = 1000) -> dict:
    """Every key of this module (see the module doc)."""
    occ = occluded_rates(frames=max(30, frames * 3 // 2), seed=seed)
    tilt = tilt70_rate(frames, seed + 1)
    return {
        "whycon_occluded_rate": occ["tracked"],
        "whycon_occluded_rate_cold": occ["cold"],
        "whycon_occluded_rate_by_kind": occ["by_kind"],
        "whycon_occluded_frames": occ["frames"],
        "whycon_tilt70_rate": tilt["realistic"],
        "whycon_tilt70_rate_clean": tilt["clean"],
        "whycon_min_diameter_px_by_degradation": min_diameters(frames, seed + 2),
        "whycon_false_fixes": false_fixes(false_fix_frames, seed + 2024),
        "whycon_ms": cost_ms(seed=seed + 3),
    }


if __name__ == "__main__":
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m dynmarker.bench.whycon_limits")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--false-fix-frames", type=int, default=1000)
    ap.add_argument("--part", choices=("all", "occ", "tilt", "size", "ff", "cost"), default="all")
    ap.add_argument(
        "--whycon-options",
        type=json.loads,
        default=None,
        help="detector options as JSON for --part size / ff, e.g. '{\"fit_glare\": true}'",
    )
    a = ap.parse_args()
    if a.whycon_options is not None:
        import inspect

        if not isinstance(a.whycon_options, dict):
            ap.error("--whycon-options must be a JSON object")
        known = set(inspect.signature(WhyConDetector).parameters) - {"camera"}
        unknown = sorted(set(a.whycon_options) - known)
        if unknown:
            ap.error(f"unknown WhyCon option(s) {unknown}; known: {', '.join(sorted(known))}")
    fn = {
        "all": lambda: run(a.frames, 0, a.false_fix_frames),
        "occ": lambda: occluded_rates(frames=a.frames),
        "tilt": lambda: tilt70_rate(a.frames),
        "size": lambda: min_diameters(a.frames, options=a.whycon_options),
        "ff": lambda: false_fixes(a.false_fix_frames, options=a.whycon_options),
        "cost": lambda: cost_ms(),
    }[a.part]
    print(json.dumps(fn(), indent=1))
