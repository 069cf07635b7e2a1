"""Ground truth bookkeeping of one simulated landing and its summary.

The simulator knows, for every camera frame, which config was really on
screen at the capture instant; a pose the station paired with any other
config's model is a **wrong-model pose** (the paper's race). The station's
own claims (invalidated frames, delays) are logged next to the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class FrameTruth:
    t_capture_s: float  # true capture instant, station time
    t_capture_est_s: float  # what the station stamped (arrival - its latency and backlog beliefs)
    t_ready_s: float  # pose ready (the paper's td for the first frame of a config)
    config_on_screen: int | None
    family_on_screen: str | None
    paired_config: int | None
    detected: bool
    invalidated: bool
    wrong_model: bool
    p_world_m: tuple[float, float, float]  # body origin, ground truth
    yaw_error_deg: float  # ground truth: camera yaw relative to the marker
    est_p_world_m: tuple[float, float, float] | None
    est_yaw_error_deg: float | None
    phase: str
    family_paired: str | None
    descending: bool = False
    #: A descent commanded on this frame's step although the newest fix it rests on
    #: (the predictor carries the pose between fixes) was missing, of the wrong model
    #: or older than the bound at this height (issue 8's "unsafe"; ground truth).
    unsafe_descent: bool = False
    #: The video link's true base latency and the station's belief for this frame, s.
    latency_true_s: float | None = None
    latency_est_s: float | None = None


@dataclass
class ChangeRecord:
    config_id: int
    family: str
    t0_s: float
    tb_s: float | None = None
    tc_s: float | None = None
    td_s: float | None = None  # first pose from a frame showing it
    tb_true_s: float | None = None
    invalidated_frames: int = 0


@dataclass
class Metrics:
    frames: list[FrameTruth] = field(default_factory=list)
    changes: dict[int, ChangeRecord] = field(default_factory=dict)
    marker_changes_displayed: int = 0

    def add_frame(self, f: FrameTruth) -> None:
        self.frames.append(f)
        if f.paired_config is not None and not f.wrong_model:
            ch = self.changes.get(f.paired_config)
            if ch is not None and ch.td_s is None:
                ch.td_s = f.t_ready_s
        if f.invalidated:
            # Charged to the newest change sent before the frame was captured.
            cands = [c for c in self.changes.values() if c.t0_s <= f.t_capture_s]
            if cands:
                max(cands, key=lambda c: c.t0_s).invalidated_frames += 1

    @property
    def wrong_model_poses(self) -> int:
        return sum(1 for f in self.frames if f.wrong_model)

    @property
    def unsafe_descents(self) -> int:
        return sum(1 for f in self.frames if f.unsafe_descent)

    @property
    def invalidated_frames(self) -> int:
        return sum(1 for f in self.frames if f.invalidated)

    def delay_stats_ms(self) -> dict[str, float | None]:
        """Mean, median and max of each measured delay over the changes (the paper's d_*), ms.

        d_cp runs from tb to the first pose paired with the new config, so a config
        that is not detectable at once (a board still too small to read from where
        the vehicle is) has a long d_cp; the median is the pipeline's own delay.
        """
        d: dict[str, list[float]] = {"d_ms": [], "d_mu": [], "d_cp": [], "d_cl": [], "d_diff": []}
        for c in self.changes.values():
            if c.tb_s is None or c.tc_s is None:
                continue
            d["d_ms"].append(c.tb_s - c.t0_s)
            d["d_mu"].append(c.tc_s - c.t0_s)
            if c.td_s is not None:
                d_cp = c.td_s - c.tb_s
                d["d_cp"].append(d_cp)
                d["d_cl"].append(c.tb_s - c.t0_s + d_cp)
                d["d_diff"].append(c.tb_s - c.t0_s + d_cp - (c.tc_s - c.t0_s))
        out: dict[str, float | None] = {}
        for k, v in d.items():
            out[f"{k}_mean"] = round(1000 * float(np.mean(v)), 2) if v else None
            out[f"{k}_p50"] = round(1000 * float(np.median(v)), 2) if v else None
            out[f"{k}_max"] = round(1000 * float(np.max(v)), 2) if v else None
        return out


def yaw_of_R_cam_marker_deg(R_cam_marker: np.ndarray) -> float:
    """Rotation of the marker about the camera's optical axis, degrees in (-180, 180].

    Zero when image x and y are along the marker's x and y: the heading the
    PBVS aligns to. Tilt of the camera hardly changes it at landing attitudes.
    """
    return math.degrees(math.atan2(R_cam_marker[1, 0], R_cam_marker[0, 0]))


def _p95_ms(xs: list[float]) -> float | None:
    return round(1000 * float(np.percentile(xs, 95)), 2) if xs else None


def belief_errors_ms(frames: list[FrameTruth]) -> dict[str, float | None]:
    """How far the station's timing beliefs were from the truth, ms (the scorer's view).

    ``latency_est_error_ms_p95``: |latency belief − the link's true base latency|;
    ``capture_time_error_ms_p95``/``_max``: |stamped − true capture time| per frame
    (latency error, jitter, spikes and stalls the station did not see through).
    """
    lat = [
        abs(f.latency_est_s - f.latency_true_s)
        for f in frames
        if f.latency_est_s is not None and f.latency_true_s is not None
    ]
    cap = [abs(f.t_capture_est_s - f.t_capture_s) for f in frames]
    return {
        "latency_est_error_ms_p95": _p95_ms(lat),
        "capture_time_error_ms_p95": _p95_ms(cap),
        "capture_time_error_ms_max": round(1000 * max(cap), 2) if cap else None,
    }


def summarize(
    metrics: Metrics,
    *,
    landed: bool,
    touchdown_t_s: float | None,
    duration_s: float,
    final_p_world_m: np.ndarray,
    final_yaw_error_deg: float,
    extra: dict | None = None,
) -> dict:
    final_error_m = float(math.hypot(final_p_world_m[0], final_p_world_m[1]))
    frames = metrics.frames
    summary = {
        "landed": bool(landed),
        "final_error_m": round(final_error_m, 4),
        "final_error_cm": round(100 * final_error_m, 2),
        "yaw_error_deg": round(abs(final_yaw_error_deg), 3),
        "duration_s": round(duration_s, 3),
        "touchdown_t_s": None if touchdown_t_s is None else round(touchdown_t_s, 3),
        "marker_changes": metrics.marker_changes_displayed,
        "configs_sent": len(metrics.changes),
        "wrong_model_poses": metrics.wrong_model_poses,
        "unsafe_descents": metrics.unsafe_descents,
        "invalidated_frames": metrics.invalidated_frames,
        "frames": len(frames),
        "frames_with_pose": sum(1 for f in frames if f.paired_config is not None),
        "first_aruco_pose_t_s": next(
            (round(f.t_capture_s, 3) for f in frames if f.family_paired == "aruco_board"), None
        ),
        "first_aruco_pose_height_m": next(
            (round(f.p_world_m[2], 3) for f in frames if f.family_paired == "aruco_board"), None
        ),
        "delays_ms": metrics.delay_stats_ms(),
        **belief_errors_ms(frames),
    }
    if extra:
        summary.update(extra)
    return summary
