"""``dynmarker-bench frame-cost``: where a fast-mode landing's time goes, per frame, and its floor.

One landing (``--seed``) of ``--scenario`` with the dynamic marker, on one
OpenCV thread, timed in CPU seconds (``time.process_time``: the machine may
be shared, wall time would measure the neighbours). Reported per camera
frame, ms:

* ``stages``: the simulated camera's capture, the station's ``process_frame``
  (and its WhyCon and ArUco detectors), and everything else (physics,
  display, network, the run's setup);
* ``camera_ops``: the OpenCV calls inside the capture, by function;
* ``floor``: the operations an honest simulated frame cannot skip, each
  re-timed on the landing's own arguments (every ``--every``-th frame) as the
  minimum over ``--repeats`` runs (the closest to an idle core): one warp of
  the ground and one of the screen into the undistorted canvas, one remap of
  the canvas to the sensor (lens distortion, rolling shutter, motion), the
  optical blur, the JPEG encode and decode of the video link. Their sum plus
  the station's detection bounds the speed of a faithful simulation:
  ``max_speedup_at_floor`` = frame period / (camera floor + station).

Instrumentation only: the camera module's ``cv2`` is wrapped for the run and
restored after; the images and results are those of a plain run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import types
from collections import defaultdict

#: OpenCV calls of the capture that the floor re-times: (function, which call of
#: the frame). The first warp of a frame is the ground, the second the screen.
_FLOOR_OPS = (
    ("warpPerspective", 0, "ground_warp"),
    ("warpPerspective", 1, "screen_warp"),
    ("remap", 0, "canvas_to_sensor_remap"),
    ("GaussianBlur", 0, "optical_blur"),
    ("imencode", 0, "jpeg_encode"),
    ("imdecode", 0, "jpeg_decode"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from dynmarker.sim.scenarios import SCENARIOS

    parser.add_argument("--scenario", choices=tuple(SCENARIOS), default="default")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--every", type=int, default=10, help="re-time every N-th frame's ops")
    parser.add_argument("--repeats", type=int, default=15, help="repeats per re-timed op")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


class _Timer:
    """CPU time and call counts by name."""

    def __init__(self) -> None:
        self.cpu_s: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    def wrap(self, name: str, f):
        def timed(*args, **kwargs):
            t0 = time.process_time()
            try:
                return f(*args, **kwargs)
            finally:
                self.cpu_s[name] += time.process_time() - t0
                self.calls[name] += 1

        return timed


class _Cv2Recorder(types.ModuleType):
    """Stands in for ``cv2`` in the camera module: times every call and keeps the
    arguments of the floor's calls on every ``every``-th frame."""

    def __init__(self, cv2, timer: _Timer, every: int) -> None:
        super().__init__("cv2_recorder")
        self._cv2, self._timer, self._every = cv2, timer, every
        self.frame = 0
        self._nth: dict[str, int] = defaultdict(int)
        self.kept: dict[str, list] = defaultdict(list)

    def new_frame(self) -> None:
        self.frame += 1
        self._nth.clear()

    def __getattr__(self, name: str):
        value = getattr(self._cv2, name)
        if not callable(value) or isinstance(value, type):
            return value  # constants and classes pass through
        timed = self._timer.wrap(name, value)

        def call(*args, **kwargs):
            k = self._nth[name]
            self._nth[name] += 1
            if self.frame % self._every == 0:
                for fn, nth, label in _FLOOR_OPS:
                    if fn == name and nth == k:
                        self.kept[label].append((value, _copy(args), _copy(kwargs)))
            return timed(*args, **kwargs)

        return call


def _copy(x):
    import numpy as np

    if isinstance(x, np.ndarray):
        return x.copy()
    if isinstance(x, (tuple, list)):
        return type(x)(_copy(v) for v in x)
    if isinstance(x, dict):
        return {k: _copy(v) for k, v in x.items()}
    return x


def _min_cpu_ms(f, args, kwargs, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        a, kw = _copy(args), _copy(kwargs)  # dst arrays are written into: fresh ones
        t0 = time.process_time()
        f(*a, **kw)
        best = min(best, time.process_time() - t0)
    return 1000.0 * best


def measure(scenario_name: str, seed: int, every: int, repeats: int) -> dict:
    import cv2

    import dynmarker.sim.synthetic_camera as cam_mod
    from dynmarker.bench.landing import one_landing
    from dynmarker.station.pipeline import StationPipeline
    from dynmarker.vision.aruco import ArucoBoardDetector
    from dynmarker.vision.whycon import WhyConDetector

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    timer = _Timer()
    rec = _Cv2Recorder(cv2, timer, every)
    patched = [
        (cam_mod.SyntheticCamera, "capture"),
        (StationPipeline, "process_frame"),
        (WhyConDetector, "detect"),
        (ArucoBoardDetector, "detect"),
    ]
    saved = [(cls, name, cls.__dict__[name]) for cls, name in patched]
    capture = cam_mod.SyntheticCamera.capture

    def counted_capture(self, *args, **kwargs):
        rec.new_frame()
        return capture(self, *args, **kwargs)

    try:
        cam_mod.cv2 = rec
        cam_mod.SyntheticCamera.capture = timer.wrap("capture", counted_capture)
        StationPipeline.process_frame = timer.wrap("process_frame", StationPipeline.process_frame)
        WhyConDetector.detect = timer.wrap("whycon_detect", WhyConDetector.detect)
        ArucoBoardDetector.detect = timer.wrap("aruco_detect", ArucoBoardDetector.detect)
        t0 = time.process_time()
        r = one_landing(scenario_name, seed, "dynamic")
        total_s = time.process_time() - t0
    finally:
        cam_mod.cv2 = cv2
        for cls, name, f in saved:
            setattr(cls, name, f)
    frames = max(1, int(r["frames"]))
    floor = {
        label: round(sum(_min_cpu_ms(f, a, kw, repeats) for f, a, kw in calls) / len(calls), 3)
        for label, calls in rec.kept.items()
    }
    cv2.setNumThreads(threads)

    def per_frame(s: float) -> float:
        return round(1000.0 * s / frames, 3)

    cpu = timer.cpu_s
    station = cpu["process_frame"]
    camera_floor = sum(floor.values())
    station_ms = per_frame(station)
    period_ms = 1000.0 * r["sim_s"] / frames
    return {
        "scenario": scenario_name,
        "seed": seed,
        "frames": frames,
        "sim_s": r["sim_s"],
        "cpu_s": round(total_s, 2),
        "speedup_cpu": round(r["sim_s"] / total_s, 2),
        "frame_period_ms": round(period_ms, 2),
        "stages_ms_per_frame": {
            "camera_capture": per_frame(cpu["capture"]),
            "station_process_frame": station_ms,
            "whycon_detect": per_frame(cpu["whycon_detect"]),
            "aruco_detect": per_frame(cpu["aruco_detect"]),
            "other": per_frame(total_s - cpu["capture"] - station),
            "total": per_frame(total_s),
        },
        "camera_ops_ms_per_frame": {
            k: per_frame(cpu[k])
            for k in sorted(cpu, key=lambda k: -cpu[k])
            if k not in ("capture", "process_frame", "whycon_detect", "aruco_detect")
            and cpu[k] * 1000.0 / frames >= 0.05
        },
        "floor_ms_per_call": floor,
        "camera_floor_ms": round(camera_floor, 3),
        "max_speedup_at_floor": round(period_ms / (camera_floor + station_ms), 2),
    }


def run(args: argparse.Namespace) -> int:
    if args.every < 1 or args.repeats < 1:
        print("--every and --repeats must be >= 1", file=sys.stderr)
        return 2
    out = measure(args.scenario, args.seed, args.every, args.repeats)
    if args.json:
        print(json.dumps(out))
    else:
        s = out["stages_ms_per_frame"]
        print(
            f"{out['frames']} frames, CPU per frame {s['total']} ms (camera {s['camera_capture']},"
            f" station {s['station_process_frame']}, other {s['other']}); camera floor"
            f" {out['camera_floor_ms']} ms: at most {out['max_speedup_at_floor']}x real time"
        )
    return 0
