"""One perception evaluation harness: scene sampler, success rule, degradation axes.

Every perception figure of the project (``dynmarker-bench perception``, the
landing bench's range sweep, WhyCon's evaluation) is measured with these
three pieces, so "detected" means the same thing everywhere:

* **scenes** (:func:`view_for_size`, :func:`sample_view`): a camera looking at
  the marker from the distance at which it spans a given number of pixels
  head-on (``distance = fx · size / size_px``), with a tilt, tilt direction,
  yaw and an offset in the marker plane;
* **the success rule** (:func:`judge`): a detection counts only when it names
  the right config (the models searched include a distractor of the same
  family: other ArUco ids, another WhyCon ratio) *and* its position is within
  ``REL_TOL`` (5 %) of the distance. A wrong detection is not a detection; it
  is counted apart (``wrong``);
* **degradations** (:data:`DEGRADATIONS`): named camera conditions (the paper's
  link, motion blur, rolling shutter, dim and bright exposure, glare,
  viewing-angle loss), each a set of ``SyntheticCamera.capture`` arguments
  derived from the scene, so the name says exactly what was applied.

The harness renders with :class:`~dynmarker.sim.synthetic_camera.SyntheticCamera`
(or any ``render(framebuffer, T_cam_marker, rng, degradation)`` callable) and
detects with the real detectors; ``vision/`` never imports it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dynmarker.geometry.camera import CameraModel
from dynmarker.geometry.pose import viewing_T_cam_marker

#: A detection is correct when its position error is within this fraction of the distance.
REL_TOL = 0.05


# --- degradations -----------------------------------------------------------


@dataclass(frozen=True)
class Degradation:
    """A named camera condition (``SyntheticCamera.capture`` arguments, from the scene).

    ``motion_px``: the marker centre's image motion during the exposure (a
    lateral camera velocity in a random direction, every pixel blurred by
    its own motion); ``speed_mps`` / ``yaw_rate_radps``: the camera's own
    motion (for the rolling shutter); ``glare_fraction``: a specular spot
    whose 1-sigma disc covers this fraction of the marker's area, centred on
    the marker's pattern.
    """

    name: str
    description: str
    blur_sigma_px: float | None = None
    jpeg_quality: int | None = None
    exposure: float = 1.0
    exposure_time_s: float = 0.008
    motion_px: float = 0.0
    readout_s: float = 0.0
    speed_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    glare_fraction: float = 0.0
    glare_strength: float = 0.6
    illumination: float = 1.0
    screen_reflectance: float = 0.0
    viewing_angle_falloff: float = 0.0
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"name": self.name, "description": self.description}


DEGRADATIONS: dict[str, Degradation] = {
    d.name: d
    for d in (
        Degradation("clean", "optics 0.6 px blur, noise, no motion, exposure 1"),
        Degradation(
            "paper_link", "the paper's WiFi link: blur 0.9 px + JPEG 50", 0.9, jpeg_quality=50
        ),
        Degradation(
            "motion_2px", "motion blur: the marker moves 2 px during the exposure", motion_px=2.0
        ),
        Degradation(
            "dim", "dim exposure: radiance x 0.35 (AE at its limit in dusk)", exposure=0.35
        ),
        Degradation(
            "bright",
            "sunlight: ground x 3, glass reflects 0.15, AE exposure x 0.5",
            exposure=0.5,
            illumination=3.0,
            screen_reflectance=0.05,
        ),
        Degradation(
            "rolling_shutter",
            "rolling shutter 25 ms readout, camera at 0.6 m/s and 0.6 rad/s yaw, 2 ms exposure",
            readout_s=0.025,
            exposure_time_s=0.002,
            speed_mps=0.6,
            yaw_rate_radps=0.6,
        ),
        Degradation(
            "glare", "a glare spot (strength 0.6) covering 10 % of the marker", glare_fraction=0.10
        ),
        Degradation(
            "viewing_angle",
            "viewing-angle contrast loss cos^1.5 (at the scene's tilt)",
            viewing_angle_falloff=1.5,
        ),
        Degradation(
            "realistic",
            "all at once, as the default rig: JPEG 80, 18 ms readout at 0.3 m/s and 0.3 rad/s, "
            "1 px motion, glare 5 %, reflection 0.02, cos^1 angle loss",
            jpeg_quality=80,
            readout_s=0.018,
            speed_mps=0.3,
            yaw_rate_radps=0.3,
            motion_px=1.0,
            glare_fraction=0.05,
            screen_reflectance=0.02,
            viewing_angle_falloff=1.0,
        ),
    )
}

#: The degradations issue 12's honest minimum sizes are reported for.
MIN_SIZE_DEGRADATIONS = ("clean", "paper_link", "motion_2px", "dim")


def degradation(name: str) -> Degradation:
    try:
        return DEGRADATIONS[name]
    except KeyError:
        known = ", ".join(DEGRADATIONS)
        raise ValueError(f"unknown degradation {name!r}; known: {known}") from None


def capture_kwargs(
    deg: Degradation,
    camera: CameraModel,
    T_cam_marker: np.ndarray,
    marker_size_m: float,
    rng: np.random.Generator,
) -> dict:
    """The ``SyntheticCamera.capture`` keyword arguments of ``deg`` for this scene."""
    from dynmarker.sim.synthetic_camera import Glare

    kw: dict = {
        "exposure": deg.exposure,
        "exposure_time_s": deg.exposure_time_s,
        "jpeg_quality": deg.jpeg_quality,
        "readout_s": deg.readout_s,
        "illumination": deg.illumination,
        "screen_reflectance": deg.screen_reflectance,
        "viewing_angle_falloff": deg.viewing_angle_falloff,
    }
    if deg.blur_sigma_px is not None:
        kw["blur_sigma_px"] = deg.blur_sigma_px
    v = np.zeros(3)
    w = np.zeros(3)
    z_m = float(T_cam_marker[2, 3])
    a = rng.uniform(0.0, 2.0 * math.pi)
    direction = np.array([math.cos(a), math.sin(a), 0.0])
    if deg.motion_px > 0 and deg.exposure_time_s > 0:
        # Lateral speed whose image motion at the marker centre is motion_px.
        v += direction * deg.motion_px * z_m / (camera.fx * deg.exposure_time_s)
    if deg.speed_mps > 0:
        v += direction * deg.speed_mps
    if deg.yaw_rate_radps > 0:
        w[2] = deg.yaw_rate_radps * (1.0 if rng.random() < 0.5 else -1.0)
    if np.any(v) or np.any(w):
        kw["velocity_cam_mps"] = v
        kw["angular_velocity_cam_radps"] = w
    if deg.glare_fraction > 0:
        radius = marker_size_m * math.sqrt(deg.glare_fraction / math.pi)
        b = rng.uniform(0.0, 2.0 * math.pi)
        r = 0.3 * marker_size_m  # on the pattern (WhyCon's ring, ArUco's cells)
        kw["glare"] = Glare((r * math.cos(b), r * math.sin(b)), radius, deg.glare_strength)
    return kw


# --- scenes -----------------------------------------------------------------


def distance_for_size(camera: CameraModel, marker_size_m: float, size_px: float) -> float:
    """Distance at which a marker of ``marker_size_m`` spans ``size_px`` head-on."""
    if not (size_px > 0 and marker_size_m > 0):
        raise ValueError(f"need size_px > 0 and marker_size_m > 0, got {size_px}, {marker_size_m}")
    return camera.fx * marker_size_m / size_px


def view_for_size(
    camera: CameraModel,
    marker_size_m: float,
    size_px: float,
    *,
    tilt_deg: float = 0.0,
    tilt_azimuth_rad: float = 0.0,
    yaw_rad: float = 0.0,
    offset_marker_m: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """T_cam_marker (4, 4) of a camera seeing the marker at ``size_px``, tilted and yawed.

    ``offset_marker_m``: the marker moved in its own plane, so it sits off the image centre.
    """
    T = viewing_T_cam_marker(
        distance_for_size(camera, marker_size_m, size_px),
        tilt_rad=math.radians(tilt_deg),
        tilt_azimuth_rad=tilt_azimuth_rad,
        yaw_rad=yaw_rad,
    )
    shift = np.eye(4)
    shift[:2, 3] = offset_marker_m
    return T @ shift


def sample_view(
    rng: np.random.Generator,
    camera: CameraModel,
    marker_size_m: float,
    size_px: float,
    tilt_deg: float = 0.0,
    *,
    max_offset_frac: float = 0.08,
) -> np.ndarray:
    """A random scene at ``size_px``: random tilt direction, yaw and offset (± the
    fraction of the distance, keeping the marker well inside the image)."""
    d = distance_for_size(camera, marker_size_m, size_px)
    off = rng.uniform(-max_offset_frac, max_offset_frac, 2) * d
    return view_for_size(
        camera,
        marker_size_m,
        size_px,
        tilt_deg=tilt_deg,
        tilt_azimuth_rad=float(rng.uniform(0, 2 * math.pi)),
        yaw_rad=float(rng.uniform(-math.pi, math.pi)),
        offset_marker_m=(float(off[0]), float(off[1])),
    )


# --- the success rule ----------------------------------------------------------


@dataclass(frozen=True)
class Outcome:
    """One frame judged: ``correct`` (right config, pose within tolerance) or why not."""

    detected: bool
    correct: bool
    wrong_config: bool
    rel_error: float | None  # |position error| / distance (any detection)


def judge(detection, T_true: np.ndarray, config_id: int, rel_tol: float = REL_TOL) -> Outcome:
    """The one success rule: right config and position within ``rel_tol`` of the distance.

    Both poses are of the marker frame (the models are centred on the marker
    origin), so their translations compare directly.
    """
    if detection is None:
        return Outcome(False, False, False, None)
    dist = float(np.linalg.norm(T_true[:3, 3]))
    err = float(np.linalg.norm(detection.T_cam_marker[:3, 3] - T_true[:3, 3])) / dist
    right = detection.config_id == config_id
    return Outcome(True, right and err <= rel_tol, not right, err)


@dataclass(frozen=True)
class Stats:
    """Outcomes over n frames: rates and the correct detections' errors."""

    n_frames: int
    correct: int
    detected: int
    wrong_config: int
    rel_err_median: float | None  # over correct detections
    rel_err_p95: float | None

    @property
    def rate(self) -> float:
        return self.correct / self.n_frames

    @property
    def any_rate(self) -> float:
        """Any detection at all, right or wrong (the old, dishonest rule)."""
        return self.detected / self.n_frames

    def as_dict(self) -> dict:
        return {
            "frames": self.n_frames,
            "correct_rate": round(self.rate, 4),
            "any_detection_rate": round(self.any_rate, 4),
            "wrong_config": self.wrong_config,
            "rel_err_median_pct": _pct(self.rel_err_median),
            "rel_err_p95_pct": _pct(self.rel_err_p95),
        }


def summarise(outcomes: Sequence[Outcome]) -> Stats:
    errs = sorted(o.rel_error for o in outcomes if o.correct)
    return Stats(
        n_frames=len(outcomes),
        correct=sum(o.correct for o in outcomes),
        detected=sum(o.detected for o in outcomes),
        wrong_config=sum(o.wrong_config for o in outcomes),
        rel_err_median=float(np.median(errs)) if errs else None,
        rel_err_p95=errs[min(len(errs) - 1, int(0.95 * len(errs)))] if errs else None,
    )


def min_size(rates: Mapping[float, float], min_rate: float = 0.95) -> float | None:
    """Smallest size from which every larger size tested reaches ``min_rate``."""
    best = None
    for size in sorted(rates, reverse=True):
        if rates[size] < min_rate:
            break
        best = size
    return best


# --- one family, rendered and detected ------------------------------------------

Render = Callable[[np.ndarray, np.ndarray, np.random.Generator, Degradation], np.ndarray]


class MarkerBench:
    """One marker family on one camera: render a scene under a degradation, detect, judge.

    ``spec`` is the marker shown (config ``TRUE_ID``); ``distractor`` another
    config of the same family that the detector also searches for (``WRONG_ID``).
    ``render`` defaults to a ``SyntheticCamera`` on ``screen``.
    """

    TRUE_ID = 1
    WRONG_ID = 2

    def __init__(
        self,
        family: str,
        camera: CameraModel,
        screen,
        spec,
        distractor,
        *,
        marker_size_m: float,
        render: Render | None = None,
    ) -> None:
        from dynmarker.markers.render import render as render_fb

        if family not in ("whycon", "aruco_board"):
            raise ValueError(f"family must be 'whycon' or 'aruco_board', got {family!r}")
        self.family = family
        self.camera = camera
        self.marker_size_m = float(marker_size_m)
        # As the station builds them: a ring's model carries the screen around it.
        size = screen.size_mm if family == "whycon" else None
        self.models = {
            self.TRUE_ID: spec.model_3d(size) if size else spec.model_3d(),
            self.WRONG_ID: distractor.model_3d(size) if size else distractor.model_3d(),
        }
        self.framebuffer = render_fb(spec, screen)
        if render is None:
            from dynmarker.sim.synthetic_camera import SyntheticCamera

            sc = SyntheticCamera(camera, screen)

            def render(fb, T, rng, deg, sc=sc):
                kw = capture_kwargs(deg, camera, T, self.marker_size_m, rng)
                return sc.capture(fb, T, rng=rng, **kw)

        self.render = render
        if family == "whycon":
            from dynmarker.vision.whycon import WhyConDetector

            self.detector = WhyConDetector(camera)
        else:
            from dynmarker.vision.aruco import ArucoBoardDetector

            self.detector = ArucoBoardDetector(camera)

    def detect_cold(self, image: np.ndarray):
        """A whole-frame search with no state from earlier frames."""
        self.detector.reset()
        if self.family == "whycon":
            return self.detector.detect(image, self.models, 0.0, track=False)
        return self.detector.detect(image, self.models, 0.0)

    def frame(self, T: np.ndarray, rng: np.random.Generator, deg: Degradation) -> Outcome:
        img = self.render(self.framebuffer, T, rng, deg)
        return judge(self.detect_cold(img), T, self.TRUE_ID)

    def at_size(
        self, size_px: float, deg: Degradation, frames: int, seed: int, tilt_deg: float = 0.0
    ) -> Stats:
        rng = np.random.default_rng(seed)
        out = []
        for _ in range(frames):
            T = sample_view(rng, self.camera, self.marker_size_m, size_px, tilt_deg)
            out.append(self.frame(T, rng, deg))
        return summarise(out)

    def rates_by_size(
        self,
        sizes_px: Sequence[float],
        deg: Degradation,
        frames: int,
        seed: int,
        tilt_deg: float = 0.0,
        min_rate: float = 0.95,
    ) -> tuple[dict[float, Stats], float | None]:
        """Stats per size, largest first, stopping two sizes below the first miss."""
        stats: dict[float, Stats] = {}
        misses = 0
        for i, size in enumerate(sorted(sizes_px, reverse=True)):
            st = self.at_size(size, deg, frames, seed + 101 * i, tilt_deg)
            stats[size] = st
            misses += st.rate < min_rate
            if misses >= 2:
                break
        return stats, min_size({k: v.rate for k, v in stats.items()}, min_rate)


def _pct(v: float | None) -> float | None:
    return None if v is None else round(100.0 * v, 3)
