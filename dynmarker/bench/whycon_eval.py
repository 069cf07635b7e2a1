"""Measure the WhyCon detector against ground truth: timing, range, accuracy, false positives.

For ``dynmarker-bench perception`` and for docs/BENCHMARKS.md. The functions
take any ``capture(framebuffer, T_cam_marker, rng) -> uint8 image`` callable
(normally ``SyntheticCamera.capture``), so this module does not depend on the
simulator; ``main`` wires up the synthetic camera:

    python -m dynmarker.bench.whycon_eval --json

Conventions: a marker "of d px" is one whose outer diameter spans d pixels
seen head-on at that distance (distance = fx * D / d); tilts turn the marker
about an axis in its plane. Scenes and the success rule are the perception
harness's (``dynmarker.bench.perception_eval``): a frame counts as detected
when the pose is within 5 % of the distance of the truth (a wrong detection
is not a detection), and ``config_correct`` also needs the right config.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dynmarker.bench.perception_eval import REL_TOL, distance_for_size, judge, view_for_size
from dynmarker.geometry.camera import CameraModel
from dynmarker.geometry.transforms import make_T, rot_x, rot_y, rot_z
from dynmarker.markers.specs import WhyConModel
from dynmarker.vision.whycon import WhyConDetector

Capture = Callable[[np.ndarray, np.ndarray, np.random.Generator], np.ndarray]


def pose_for_diameter(
    camera: CameraModel,
    outer_diameter_m: float,
    diameter_px: float,
    *,
    tilt_deg: float = 0.0,
    tilt_axis: str = "x",
    off: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """T_cam_marker at the distance where the outer diameter spans ``diameter_px``
    head-on, tilted about the marker's x or y axis, the marker moved ``off`` times
    the distance in its plane: the perception harness's scene (``view_for_size``)."""
    if tilt_axis not in ("x", "y"):
        raise ValueError(f"tilt_axis must be 'x' or 'y', got {tilt_axis!r}")
    dist_m = distance_for_size(camera, outer_diameter_m, diameter_px)
    return view_for_size(
        camera,
        outer_diameter_m,
        diameter_px,
        tilt_deg=tilt_deg,
        tilt_azimuth_rad=0.0 if tilt_axis == "x" else math.pi / 2,
        offset_marker_m=(off[0] * dist_m, off[1] * dist_m),
    )


def _circle_centre_cam(T: np.ndarray, model: WhyConModel) -> np.ndarray:
    return T[:3, :3] @ model.center_marker_m + T[:3, 3]


@dataclass(frozen=True)
class FrameStats:
    """Per-pose results over n frames (errors over the detected frames only)."""

    n_frames: int
    detected: int
    config_correct: int
    pos_err_rel_mean: float | None  # |centre error| / distance
    pos_err_rel_max: float | None
    normal_err_deg_max: float | None  # primary normal vs truth
    center_err_px_max: float | None  # perspective-corrected centre vs projected truth
    ellipse_center_err_px_max: float | None  # raw ellipse centre vs projected truth

    @property
    def rate(self) -> float:
        return self.detected / self.n_frames


def evaluate_pose(
    capture: Capture,
    camera: CameraModel,
    framebuffer: np.ndarray,
    models: Mapping[int, WhyConModel],
    config_id: int,
    T_cam_marker: np.ndarray,
    *,
    n_frames: int = 20,
    seed: int = 0,
    track: bool = False,
    detector: WhyConDetector | None = None,
) -> FrameStats:
    """Detect ``n_frames`` noisy captures of one pose; compare with the truth."""
    det = detector or WhyConDetector(camera)
    model = models[config_id]
    truth = _circle_centre_cam(T_cam_marker, model)
    dist = float(np.linalg.norm(truth))
    truth_px = _project(camera, truth)
    rng = np.random.default_rng(seed)
    pos, nrm, cen, ell = [], [], [], []
    detected = correct = 0
    for k in range(n_frames):
        img = capture(framebuffer, T_cam_marker, rng)
        d = det.detect(img, models, t_capture_s=0.05 * k, track=track)
        if d is None:
            continue
        # The harness's rule: position within 5 % of the distance (and, for
        # ``config_correct``, the right config too).
        verdict = judge(d, T_cam_marker, config_id)
        if verdict.rel_error > REL_TOL:
            continue
        err = float(np.linalg.norm(d.extra["center_cam_m"] - truth)) / dist
        detected += 1
        correct += verdict.correct
        pos.append(err)
        n = d.extra["normal_cam"]
        nrm.append(math.degrees(math.acos(min(1.0, float(n @ T_cam_marker[:3, 2])))))
        cen.append(float(np.linalg.norm(d.extra["center_px"] - truth_px)))
        ell.append(float(np.linalg.norm(d.extra["ellipse_center_px"] - truth_px)))

    def mx(v: list[float]) -> float | None:
        return max(v) if v else None

    return FrameStats(
        n_frames=n_frames,
        detected=detected,
        config_correct=correct,
        pos_err_rel_mean=float(np.mean(pos)) if pos else None,
        pos_err_rel_max=mx(pos),
        normal_err_deg_max=mx(nrm),
        center_err_px_max=mx(cen),
        ellipse_center_err_px_max=mx(ell),
    )


def _project(camera: CameraModel, p_cam: np.ndarray) -> np.ndarray:
    import cv2

    px, _ = cv2.projectPoints(p_cam.reshape(1, 3), np.zeros(3), np.zeros(3), camera.K, camera.dist)
    return px.reshape(2)


def min_diameter_px(
    capture: Capture,
    camera: CameraModel,
    framebuffer: np.ndarray,
    models: Mapping[int, WhyConModel],
    config_id: int,
    *,
    tilt_deg: float = 0.0,
    diameters_px: Sequence[float] = tuple(np.arange(20.0, 5.5, -0.5)),
    rate: float = 0.95,
    n_frames: int = 40,
    seed: int = 0,
) -> float | None:
    """Smallest diameter of the (descending) grid down to which every size detects at ``rate``.

    Cold detection (a fresh detector per size, whole-frame search per frame).
    """
    outer = models[config_id].outer_diameter_m
    best = None
    for i, d_px in enumerate(diameters_px):
        T = pose_for_diameter(camera, outer, d_px, tilt_deg=tilt_deg)
        st = evaluate_pose(
            capture, camera, framebuffer, models, config_id, T, n_frames=n_frames, seed=seed + i
        )
        if st.rate < rate:
            break
        best = float(d_px)
    return best


def time_detector(
    capture: Capture,
    camera: CameraModel,
    framebuffer: np.ndarray,
    models: Mapping[int, WhyConModel],
    config_id: int,
    *,
    diameter_px: float = 40.0,
    n_frames: int = 60,
    repeats: int = 5,
    seed: int = 0,
) -> dict[str, float]:
    """Per-frame detect time, ms (p50, p95, min), tracking and cold, on a slowly moving marker.

    Frames are rendered first and timed afterwards (only ``detect`` is
    timed). "cold": whole-frame search (``track=False``) with the threshold
    learned from previous frames; "fresh": a reset detector every frame.
    """
    outer = models[config_id].outer_diameter_m
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(n_frames):
        T = pose_for_diameter(
            camera, outer, diameter_px, tilt_deg=20 + 0.2 * k, off=(0.05 + 0.002 * k, 0.02)
        )
        T[:3, :3] = T[:3, :3] @ rot_z(0.01 * k)
        frames.append(capture(framebuffer, T, rng))
    out: dict[str, float] = {}
    for mode in ("track", "cold", "fresh"):
        det = WhyConDetector(camera)
        det.detect(frames[0], models, 0.0)
        ts = []
        found = 0
        for _ in range(repeats):
            for k, img in enumerate(frames):
                if mode == "fresh":
                    det.reset()
                t0 = time.perf_counter()
                d = det.detect(img, models, 0.05 * k, track=mode == "track")
                ts.append(time.perf_counter() - t0)
                found += d is not None
        ms = np.array(ts) * 1e3
        out[f"{mode}_ms_p50"] = float(np.median(ms))
        out[f"{mode}_ms_p95"] = float(np.percentile(ms, 95))
        out[f"{mode}_ms_min"] = float(ms.min())  # the uncontended cost, on a busy machine
        out[f"{mode}_detected_frac"] = found / len(ts)
    return out


def count_false_positives(
    capture_factory: Callable[[int], Capture],
    camera: CameraModel,
    blank_framebuffer: np.ndarray,
    models: Mapping[int, WhyConModel],
    *,
    n_images: int = 500,
    n_textures: int = 5,
    seed: int = 2024,
) -> int:
    """Detections in marker-free frames: textured ground, half with a blank screen in view.

    ``capture_factory(texture_seed)`` gives a capture function on that ground.
    """
    rng = np.random.default_rng(seed)
    per = int(math.ceil(n_images / n_textures))
    count = done = 0
    for t in range(n_textures):
        capture = capture_factory(t)
        det = WhyConDetector(camera)
        for k in range(per):
            if done == n_images:
                break
            T = _random_ground_pose(rng, see_screen=k % 2 == 0)
            img = capture(blank_framebuffer, T, rng)
            count += det.detect(img, models, 0.05 * k) is not None
            done += 1
    return count


def _random_ground_pose(rng: np.random.Generator, see_screen: bool) -> np.ndarray:
    h = rng.uniform(0.4, 8.0)
    R = rot_x(math.radians(rng.uniform(-40, 40))) @ rot_y(math.radians(rng.uniform(-40, 40)))
    R = R @ rot_z(rng.uniform(-math.pi, math.pi))
    look = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), 1.0])
    c_view = look / np.linalg.norm(look) * h
    if see_screen:
        p_m = np.zeros(3)
    else:
        a = rng.uniform(-math.pi, math.pi)
        p_m = rng.uniform(3.0, 6.0) * np.array([math.cos(a), math.sin(a), 0.0])
    return make_T(R, c_view - R @ p_m)


def main(argv: Sequence[str] | None = None) -> int:
    """Measure the figures of docs/BENCHMARKS.md (## WhyCon detector) and print them."""
    from dynmarker.geometry.camera import preset
    from dynmarker.markers.render import render
    from dynmarker.markers.screen import ScreenGeometry
    from dynmarker.markers.specs import Blank, WhyCon
    from dynmarker.sim.synthetic_camera import SyntheticCamera

    ap = argparse.ArgumentParser(prog="python -m dynmarker.bench.whycon_eval")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    args = ap.parse_args(argv)
    q = args.quick

    # A 15.6" full-HD panel (344 x 194 mm): a 15 cm WhyCon fits with its quiet zone.
    screen = ScreenGeometry(
        width_px=1920, height_px=1080, px_per_mm=math.hypot(1920, 1080) / (15.6 * 25.4)
    )
    spec = WhyCon(outer_diameter_mm=150, inner_diameter_mm=75)
    other = WhyCon(outer_diameter_mm=150, inner_diameter_mm=105)
    models = {1: spec.model_3d(), 2: other.model_3d()}
    fb = render(spec, screen)
    res: dict[str, object] = {}
    for name in ("640x480", "1280x720"):
        cam = preset(name)
        sc = SyntheticCamera(cam, screen)

        def cap(fb_, T, rng, sc=sc):
            return sc.capture(fb_, T, rng=rng)

        suffix = "_640" if name == "640x480" else "_1280"
        t = time_detector(cap, cam, fb, models, 1, n_frames=20 if q else 60, repeats=2 if q else 5)
        for k, v in t.items():
            res[f"whycon_{k}{suffix}"] = round(v, 4)
    cam = preset("640x480")
    sc = SyntheticCamera(cam, screen)

    def cap640(fb_, T, rng):
        return sc.capture(fb_, T, rng=rng)

    n = 10 if q else 40
    res["whycon_min_diameter_px"] = min_diameter_px(cap640, cam, fb, models, 1, n_frames=n)
    res["whycon_min_diameter_px_tilt40"] = min_diameter_px(
        cap640, cam, fb, models, 1, tilt_deg=40.0, n_frames=n
    )
    # 60 px at 70 deg: issue 14's steep view (the thin, low-contrast band).
    for d_px, tilt in ((20, 0.0), (20, 40.0), (50, 40.0), (80, 40.0), (60, 70.0)):
        T = pose_for_diameter(cam, 0.15, d_px, tilt_deg=tilt, off=(0.1, 0.05))
        st = evaluate_pose(cap640, cam, fb, models, 1, T, n_frames=10 if q else 30)
        key = f"whycon_{d_px}px_tilt{int(tilt)}"
        res[f"{key}_rate"] = st.rate
        res[f"{key}_config_correct_frac"] = st.config_correct / st.n_frames
        res[f"{key}_pos_err_pct_mean"] = _pct(st.pos_err_rel_mean)
        res[f"{key}_pos_err_pct_max"] = _pct(st.pos_err_rel_max)
        if tilt:
            res[f"{key}_normal_err_deg_max"] = _r(st.normal_err_deg_max)
            res[f"{key}_center_err_px_max"] = _r(st.center_err_px_max)
            res[f"{key}_ellipse_center_err_px_max"] = _r(st.ellipse_center_err_px_max)
    for dist_m in (1.0, 3.0):
        T = make_T(np.eye(3), np.array([0.0, 0.0, dist_m]))
        st = evaluate_pose(cap640, cam, fb, models, 1, T, n_frames=10 if q else 30)
        err_m = None if st.pos_err_rel_max is None else st.pos_err_rel_max * dist_m
        res[f"whycon_err_m_at_{int(dist_m)}m"] = _r(err_m, 5)
        res[f"whycon_rate_at_{int(dist_m)}m"] = st.rate
    blank = render(Blank(), screen)

    def factory(seed: int) -> Capture:
        s = SyntheticCamera(cam, screen, ground_texture_seed=seed, seed=seed)

        def c(fb_, T, rng):
            return s.capture(
                fb_,
                T,
                rng=rng,
                exposure=float(rng.uniform(0.5, 2.0)),
                blur_sigma_px=float(rng.uniform(0.3, 1.5)),
            )

        return c

    res["whycon_false_positives_500"] = count_false_positives(
        factory, cam, blank, models, n_images=100 if q else 500
    )
    if args.json:
        print(json.dumps(res, indent=1, sort_keys=True))
    else:
        for k, v in sorted(res.items()):
            print(f"{k}: {v}")
    return 0


def _pct(v: float | None) -> float | None:
    return None if v is None else round(100.0 * v, 4)


def _r(v: float | None, nd: int = 4) -> float | None:
    return None if v is None else round(v, nd)


if __name__ == "__main__":
    raise SystemExit(main())
