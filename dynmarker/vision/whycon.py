"""WhyCon detector: a black ring around a white disk, its 3D position from one image.

Our own implementation on numpy/OpenCV of the method of Krajník et al.
(2014, "A practical multirobot localization system"):

1. **Segmentation.** Pixels at or below a grey threshold are dark. Dark
   connected components (8-connected, ``cv2.connectedComponentsWithStats``)
   whose bounding box and fill could be a ring, and whose centroid falls on a
   bright pixel (a ring's centroid lies in its hole), are candidates, largest
   first. For each, the bright 4-connected component under the centroid is
   the inner disk; it must be enclosed by the ring. A whole-frame search
   labels a half-resolution copy first and verifies its candidates in
   full-resolution windows (the same code as tracking), then, if that finds
   nothing, labels the full frame.
2. **Tests.** Concentricity (centroids of ring and disk coincide), the
   inner/outer area ratio against the models' ratios, roundness (pixel
   counts against the bounding boxes, as the original, and later against
   the fitted ellipses' areas), contrast, and the ellipse fit's residual.
3. **Sub-pixel ellipses.** Black and white are measured in linear light
   (the 8-bit image is gamma-encoded, ``gamma``); edges lie half-way between
   them, where optical blur leaves an edge in place. From every 4-neighbour
   pair across the ring's boundary, the profile along that row or column is
   followed up to two pixels to where it rises through that level, and the
   crossing is interpolated linearly. Outer and inner boundary points are
   undistorted with the camera's distortion and fitted with direct
   least-squares ellipses (``cv2.fitEllipseDirect``), then turned into
   conics in normalised camera coordinates.
4. **Pose.** The outer ellipse is a cone; its two circle solutions
   (``dynmarker.geometry.circle_pose``) give two normals and centres. The
   inner ellipse cut by the same plane gives the true diameter ratio, free
   of perspective, which names the config; the chosen model's outer
   diameter fixes the distance. The circle centre's image (the pole of the
   plane's vanishing line) is the perspective-corrected centre.
5. **Adaptive threshold** (as the original): after a detection the threshold
   moves between the ring's and the inner disk's brightness (at
   ``threshold_position`` of the way, 0.4: a little dark of half-way, so that
   a small blurred ring does not merge with mid-grey ground around the
   screen); when nothing is found, the last threshold that worked and then a
   fixed search sequence (``search_thresholds``: spreading out from 40 % in
   linear light) are tried, a few per frame, carrying on in the next frame.
6. **Tiny rings by their hole** (``whycon_holes``): when no threshold finds
   a ring, rings of 5-12 px are looked for by a ring filter and fitted with
   the blurred-ring model, the screen's edge and bezel modelled too
   (``whycon_fit``); a fix needs two sightings.

**Which normal is primary.** Both are returned (``T_cam_marker`` and
``T_cam_marker_alt``). The primary is chosen, in this order, by
(a) *concentric circles*: for the true plane, the centre predicted from the
outer ellipse and from the inner ellipse coincide; for the wrong one they
differ by roughly the perspective shift of the centre. When one normal's
discrepancy is clearly the smaller (by ``concentric_margin_px`` and a factor
of three), it wins. On synthetic images the true normal's discrepancy is
below ~0.04 px and the wrong one's ~0.1 px at 22 px and 15 degrees, growing
with size and tilt (~1 px at 60 px and 40 degrees); so this decides from
~20 px unless the view is nearly head-on, where both normals are close.
(a') *inner support* (rings whose major axis spans twice ``small_below_px``):
seen 60-75 deg off the normal, both discrepancies are ~1 px (the short inner
outline's free fit is that uncertain), but each normal, with the named model's ratio, predicts the
inner ellipse exactly (``whycon_tilt``); the one whose prediction holds more
of the inner edge points (by ``TILT_NORMAL_MARGIN`` of them) wins.
(b) *continuity*: the normal closer to the previous detection's normal, if
that is at most ``continuity_timeout_s`` old. (c) *facing*: the normal that
points most along the line of sight (the less oblique view). The rule used is
in ``Detection.extra["ambiguity"]``.

**Yaw and the marker origin.** Yaw about the normal is unobservable
(``yaw_observable=False``); the rotation is the smallest one taking the
camera's z axis to the normal (``rotation_from_normal``). The translation is
set so that ``T_cam_marker @ center_marker_m`` is the measured circle centre;
with a model offset from the screen centre that origin is exact only when the
true yaw is zero.

**No stale results.** Every call looks at the image it is given; a frame
without a marker returns None, never the previous detection.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace

import cv2
import numpy as np

from dynmarker.geometry.camera import CameraModel
from dynmarker.geometry.circle_pose import (
    candidate_normals,
    conic_from_ellipse,
    frobenius_norm,
    plane_cuts,
    rotation_from_normal,
    sampson_distances,
)
from dynmarker.markers.specs import WhyConModel
from dynmarker.vision import whycon_fit, whycon_holes, whycon_tilt
from dynmarker.vision import whycon_robust as robust
from dynmarker.vision.results import Detection

#: How much better (residual RMS) the best held-ratio fit must explain a small ring than
#: a rival ratio's to name its model (``_fit_ring_models``).
HELD_NAME_MARGIN = 1.04
#: A held-ratio fit's black (linear light) at or below this is at the fit's bound (-0.05):
#: that ratio needs negative light to explain the band.
BLACK_FLOOR = -0.03
#: Below this outer diameter a ring fitted from the tracked prior alone must also pass
#: the hole path's ray test (``_fit_tracked``). Under 8 px, not at it: a held-ratio fit
#: reads a blurred 8 px ring 2-6 % small, and at 8.0 the rays dropped one such ring in
#: ten on the realistic camera; the edge the rays are there for fitted as 5 px.
TRACKED_RAYS_BELOW_PX = 7.5
#: The hole path's largest ring: from ~11 px a ring's band stays apart from the bezel
#: at some threshold and segmentation finds it (default rig: acquired out to 6 m, 10.5 px).
HOLE_MAX_OUTER_PX = 12.0


def search_thresholds(gamma: float = 2.2) -> list[int]:
    """Grey thresholds to try, in order, when no ring is found.

    Spaced in linear light (where black, white and edges live): 40 %, then
    60, 30, 50, 20, 70, 10, 80, 90 %, then a bisection of the rest, each as
    the camera's encoded grey value. With gamma 2.2: 168, 202, 148, 186, 123, ...
    (A dark ring on a bright screen is best cut a little below half-way:
    small rings then do not merge with mid-grey surroundings.)
    """
    # 60 % comes second: a glare spot on the ring (the sun on the glass) lifts part
    # of it above the 40 % cut, breaking the ring; a higher cut keeps it whole
    # (measured: a spot on 10 % of the marker, every frame found at 60-80 %, none
    # at 10-50 %).
    fr = [0.4, 0.6, 0.3, 0.5, 0.2, 0.7, 0.1, 0.8, 0.9]
    step = 0.5
    while step >= 1.0 / 64:
        fr += [step * j for j in range(1, int(round(1 / step)), 2)]
        step /= 2
    out: list[int] = []
    for f in fr:
        t = min(max(int(round(255.0 * f ** (1.0 / gamma))), 1), 254)
        if t not in out:
            out.append(t)
    return out


def _mean_step_of_blurred_edge(sigma_px: np.ndarray) -> np.ndarray:
    """Mean rise over one pixel step of a unit Gaussian-blurred edge, edge position uniform.

    Rise for an edge at fraction f between two samples: Phi((1-f)/s) - Phi(-f/s).
    """
    f = (np.arange(64) + 0.5) / 64.0
    s = np.asarray(sigma_px, dtype=np.float64)[:, None]
    erf = np.vectorize(math.erf)
    rise = 0.5 * (erf((1.0 - f) / (s * math.sqrt(2.0))) - erf(-f / (s * math.sqrt(2.0))))
    return rise.mean(axis=1)


_SIGMA_TABLE = np.linspace(0.05, 4.0, 80)
_STEP_TABLE = _mean_step_of_blurred_edge(_SIGMA_TABLE)  # decreasing in sigma


def _blur_sigma_px(mean_step: float) -> float:
    """Blur sigma (px) of an edge whose mean normalised rise per pixel is ``mean_step``."""
    return float(np.interp(-mean_step, -_STEP_TABLE, _SIGMA_TABLE))


#: Pixels around a ring's bounding box that its verification looks at.
_ROI_MARGIN = 3

_ANG = np.linspace(0.0, 2 * math.pi, 24, endpoint=False)
#: The unit circle in the marker plane, for the outline drawn from the pose.
_OUTLINE = np.column_stack([np.cos(_ANG), np.sin(_ANG), np.zeros_like(_ANG)])
_EYE4 = np.eye(4)
_EYE4.flags.writeable = False
# The inner-support test of a cold robust fit (``WhyConDetector._inner_supports``).
TILT_INNER_TOL_PX = 0.5
TILT_INNER_FRAC = 0.6
TILT_INNER_COVERAGE = 0.6
# ... and how much larger one normal's inlier fraction must be to decide the ambiguity.
TILT_NORMAL_MARGIN = 0.15
_ZERO3 = np.zeros(3)  # rvec and tvec of the camera frame itself
_ZERO3.flags.writeable = False


@dataclass(frozen=True)
class _Found:
    """A verified ring, everything in full-image pixel / normalised coordinates."""

    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), pixels
    C_outer: np.ndarray  # conic, normalised coordinates
    C_inner: np.ndarray
    fit_rms_px: float
    threshold_next: int
    threshold_used: int
    n_outer_points: int
    outer_px: float  # geometric mean of the bounding box sides, pixels
    outer_semi_axes_px: tuple[float, float]  # major, minor; undistorted pixels
    outer_center_px: tuple[float, float]  # the outer ellipse's centre, undistorted pixels
    saturated: bool  # the white around or inside the ring is clipped at 255
    outer_angle_rad: float = 0.0  # the outer ellipse's major axis, from the image x axis
    inner_scale: float = 0.5  # sqrt of the inner/outer ellipse areas, image (not perspective-free)
    occluded: bool = False  # found by the occlusion-tolerant fit
    contrast_grey: float = 255.0  # white - black, encoded grey levels
    from_hull: bool = False  # occluded, and with no track: the prior was its convex hull
    fitted: bool = False  # the ellipses are the blurred-ring model's (``whycon_fit``)
    fit_sigma_px: float | None = None  # that model's blur and black (linear), for the next
    fit_black: float | None = None
    # Every inner edge point (M, 2), undistorted pixels (rings from ``small_below_px``
    # and cold robust fits): the inner-support tests of a steep view (``whycon_tilt``).
    inner_points_px: np.ndarray | None = None
    from_hole: bool = False  # seeded by its hole alone (``whycon_holes``): needs a second sighting


class WhyConDetector:
    """Finds WhyCon circles (``detect``: one, ``detect_all``: every one) and their 3D positions.

    ``camera``: the intrinsics and distortion of the images given to
    ``detect`` (their size must match). Keyword options (all have defaults):

    * ``thresholds_per_frame``: how many thresholds a whole-frame search may
      try in one call (each costs one threshold + labelling of the frame).
    * ``ratio_tolerance``: a measured inner/outer diameter ratio within this
      of a model's ratio names that model (``config_id``).
    * ``accept_ratio_tolerance``: rings further than this from every model's
      ratio are rejected as not-a-WhyCon.
    * ``ratio_slack_px``: both tolerances grow by this over the outer
      diameter in pixels (blur makes a small ring's inner disk look smaller:
      at 10 px the measured ratio is ~0.05 low).
    * ``min_outer_px``: smallest outer diameter (bounding box) considered.
    * ``min_contrast``: grey levels between the ring and the inner disk.
    * ``max_fit_rms_px``: largest RMS distance of the outer boundary points
      from their ellipse (plus 1 % of the diameter).
    * ``track_margin``: the tracking window is the last bounding box grown
      by this fraction of its size on each side (at least 8 px).
    * ``continuity_timeout_s``: how old a previous normal may be to decide
      the ambiguity.
    * ``concentric_margin_px``: how much smaller (px) one normal's
      concentric-centre discrepancy must be to decide the ambiguity.
    * ``max_candidates``: dark components verified per labelling, largest
      first (bounds the time on busy textures).
    * ``gamma``: the encoding gamma of the 8-bit images (2.2 for ordinary
      cameras, 1.0 for linear raw output).
    * ``coarse``: a whole-frame search first looks for candidates at half
      resolution (faster for rings from ~12 px), then at full resolution.
    * ``threshold_position``: where between the ring's and the disk's grey
      level the next frame's threshold goes (0.5 is the original's mean).
    * ``surround_min``: outer boundary points are used only where the
      profile two pixels outside the ring reaches this fraction of the way
      from the edge level to the surround's white (the ring nearly touching
      the ground around a screen it fills would otherwise look stretched
      toward it: -3.5 % range at 10.5 px instead of -1.7 %); if that leaves
      too few points, all are used.
    * ``blur_correction``: grow both ellipses by this fraction of the
      first-order shrinkage of a blurred convex edge, sigma^2 / (2 R), with
      sigma estimated from the edges' steepness. Off (0) by default: on the
      synthetic camera 0.5 takes the range bias at 20 px from +0.2..0.4 % to
      within +-0.1 %, but over-corrects heavy blur (sigma 1.5 px plus motion:
      ~-0.4 %) and small rings seen head-on (-1 % at 14 px), because the
      small ring's measured black (not the true black) biases the other way.
    * ``track_effort``: when the tracking window finds nothing at the adapted
      threshold, search it again at five thresholds spread between its own
      black and white, upsampled (``upsample`` x, bilinear) when the last
      ring was under ``upsample_below_px``, and with the occlusion-tolerant
      fit (``whycon_robust``: RANSAC ellipses to the remaining boundary,
      checks on the fitted ellipses) when it was at least ``occlusion_min_px``.
    * ``cold_occlusion_tries``: with no track, how many broken rings (the
      hole leaks out) per call get the occlusion-tolerant fit, its prior the
      ring's convex hull (stricter: twice the contrast, 60 % of both outlines,
      the two ellipses agreeing on a plane). 0 disables it.
    * ``cold_recut_tries``: in a whole-frame search, how many large
      candidates (from ``occlusion_min_px`` and ``small_below_px``) that fail
      verification per call are searched again at their own cut, half-way
      between their window's black and white (a ring seen at 70 deg has lost
      contrast). 0 disables.
    * ``track_coast_frames``: missed frames the tracking window stays put.
    * ``fit_below_px``: in the tracking window, when nothing else finds a
      last ring under this outer diameter, the blurred two-ellipse model
      (``whycon_fit``) is fitted from it alone. 0 disables.
    * ``fit_refine``: rings under ``fit_below_px`` found by segmentation get
      their ellipses from that model too. ``None`` (the default): when a
      model carries its surround (``WhyConModel.surround_marker_m``, the
      screen's display area; the station's models do). Without the surround
      modelled, the laptop's ring (a quiet zone of a fifth of its radius)
      read 15 % too large at 7 px, its bezel taken for band (acquisition at
      6 m 0.92 with 20 wrong fixes); with it, within 5 % in 100 % of frames.
    * ``hole_seeds_per_frame``: in a whole-frame search that found nothing at
      its first thresholds, how many tiny rings (5 to ``HOLE_MAX_OUTER_PX``)
      found by their hole (``whycon_holes``) get the model fit. Such a ring's
      fix is given only on its second sighting, at the same place and size
      within 0.25 s (one look at a ring-like speck of texture is not a fix).
      0 disables. The ring filter costs ~10-20 ms a cold frame, each fit
      ~45 ms.
    * ``small_below_px``: rings under this need twice ``min_contrast``.
    * ``fit_fixed_ratio``, ``fit_glare`` (off by default; the blur prior
      1.0 +- 0.6 px goes with them): measured with all three on, the smallest
      ring kept at >= 95 % under the realistic degradation goes from > 12 px
      to 11 px, but on the paper rig's camera at 4 m (8.6 px, JPEG 50, thin
      quiet zone) the tracked fit gave 46 wrong fixes in 20 acquisitions
      against 19 (acquisition rate 0.85 against 0.80).
    * ``fit_fixed_ratio``: the model fit holds the inner/outer ratio at each
      model's (one fit per model, the smallest residual wins) instead of
      fitting it: with it free, a thin blurred band's width trades against its
      black and both ellipses move (8 px rings over JPEG 50: range -5..-7 %).
    * ``fit_glare``: the model fit may add a Gaussian glare spot (kept only
      when it explains much more): a spot on the band moved the fitted
      outline by 15-25 % of the size at 8-10 px (the realistic degradation).
    * ``fit_sigma_px`` / ``fit_sigma_sd_px``: the blur prior of the first fit
      of a track (later fits start from the last one's blur). The realistic
      degradation's blur fits at 1.1-1.3 px; a prior of 0.8 +- 0.25 pulled it
      down and the black up.
    * ``fit_reach``: the pixels fitted lie within this times the guessed
      outer ellipse. With ``fit_refine`` on the laptop (a quiet zone of a
      fifth of the radius) 1.2 lets its bezel pull the outline out (refined
      fixes 6-10 % short at 7 m) and 1.1 does not, but 1.1 doubles the error
      of refined 10 px rings on a wide quiet zone (0.5 -> 1.3 %); 1.05 leaves
      too little surround to fit.

    The result (``dynmarker.vision.results.Detection``, family "whycon"):
    ``T_cam_marker`` / ``T_cam_marker_alt`` for the two normals,
    ``yaw_observable`` False, ``config_id`` from the measured
    ``diameter_ratio`` (None when no model or two models match),
    ``outer_diameter_px`` (major axis of the outer ellipse, undistorted px),
    ``reprojection_error_px`` (RMS distance of the outer boundary points from
    their ellipse), ``quality`` (1 for a clean fit of >= 20 px, falling with
    the residual and below 20 px, halved when the white is clipped),
    ``image_points_px`` (24 points of the
    circle's outline, for drawing). ``extra``: ``center_px`` (the
    perspective-corrected image of the circle centre, distorted pixels),
    ``center_px_alt`` (the same for the other normal), ``ellipse_center_px``
    (the raw centre of the outer ellipse), ``center_cam_m`` (circle centre,
    camera frame), ``normal_cam`` / ``normal_cam_alt``, ``ambiguity``
    ("concentric", "inner_support", "continuity", "facing" or "none"),
    ``concentric_discrepancy_px`` (primary, alternative), ``threshold``,
    ``bbox_px`` (x0, y0, x1, y1), ``model_id`` (the model used for the
    scale), ``minor_diameter_px``, ``n_edge_points``, ``saturated`` (the
    white is clipped at 255: the edges, hence the range, are biased),
    ``occluded`` (found by the occlusion-tolerant fit), ``fitted`` (the
    ellipses are the blurred-ring model's).
    """

    def __init__(
        self,
        camera: CameraModel,
        *,
        thresholds_per_frame: int = 3,
        ratio_tolerance: float = 0.05,
        accept_ratio_tolerance: float = 0.15,
        ratio_slack_px: float = 0.7,
        min_outer_px: float = 5.0,
        min_contrast: float = 20.0,
        max_fit_rms_px: float = 0.35,
        track_margin: float = 0.5,
        continuity_timeout_s: float = 1.0,
        concentric_margin_px: float = 0.05,
        max_candidates: int = 16,
        gamma: float = 2.2,
        coarse: bool = True,
        threshold_position: float = 0.4,
        blur_correction: float = 0.0,
        surround_min: float = 0.5,
        track_effort: bool = True,
        upsample: int = 3,
        upsample_below_px: float = 16.0,
        occlusion_min_px: float = 14.0,
        cold_occlusion_tries: int = 3,
        cold_recut_tries: int = 2,
        track_coast_frames: int = 3,
        fit_below_px: float = 16.0,
        fit_refine: bool | None = None,
        small_below_px: float = 16.0,
        fit_fixed_ratio: bool = False,
        fit_glare: bool = False,
        fit_sigma_px: float = 0.8,
        fit_sigma_sd_px: float = 0.25,
        fit_reach: float = 1.2,
        hole_seeds_per_frame: int = 2,
    ) -> None:
        if thresholds_per_frame < 1:
            raise ValueError(f"thresholds_per_frame must be >= 1, got {thresholds_per_frame}")
        if not 0 < ratio_tolerance <= accept_ratio_tolerance:
            raise ValueError(
                f"need 0 < ratio_tolerance ({ratio_tolerance}) <= "
                f"accept_ratio_tolerance ({accept_ratio_tolerance})"
            )
        if min_outer_px < 4:
            raise ValueError(f"min_outer_px must be >= 4, got {min_outer_px}")
        self.camera = camera
        self.thresholds_per_frame = int(thresholds_per_frame)
        self.ratio_tolerance = float(ratio_tolerance)
        self.accept_ratio_tolerance = float(accept_ratio_tolerance)
        self.ratio_slack_px = float(ratio_slack_px)
        self.min_outer_px = float(min_outer_px)
        self.min_contrast = float(min_contrast)
        self.max_fit_rms_px = float(max_fit_rms_px)
        self.track_margin = float(track_margin)
        self.continuity_timeout_s = float(continuity_timeout_s)
        self.concentric_margin_px = float(concentric_margin_px)
        self.max_candidates = int(max_candidates)
        if not 0.2 <= gamma <= 5.0:
            raise ValueError(f"gamma must be in [0.2, 5], got {gamma}")
        self.gamma = float(gamma)
        self.coarse = bool(coarse)
        if not 0.1 <= threshold_position <= 0.9:
            raise ValueError(f"threshold_position must be in [0.1, 0.9], got {threshold_position}")
        self.threshold_position = float(threshold_position)
        if not 0.0 <= blur_correction <= 1.5:
            raise ValueError(f"blur_correction must be in [0, 1.5], got {blur_correction}")
        self.blur_correction = float(blur_correction)
        if not 0.0 <= surround_min <= 1.0:
            raise ValueError(f"surround_min must be in [0, 1], got {surround_min}")
        self.surround_min = float(surround_min)
        self.track_effort = bool(track_effort)
        if upsample not in (2, 3, 4):
            raise ValueError(f"upsample must be 2, 3 or 4, got {upsample}")
        self.upsample = int(upsample)
        self.upsample_below_px = float(upsample_below_px)
        self.occlusion_min_px = float(occlusion_min_px)
        self.cold_occlusion_tries = int(cold_occlusion_tries)
        if cold_recut_tries < 0:
            raise ValueError(f"cold_recut_tries must be >= 0, got {cold_recut_tries}")
        self.cold_recut_tries = int(cold_recut_tries)
        self._recut_budget = 0
        #: Diagnostics: the last inner-support test of a cold robust fit (``whycon_tilt``).
        self.last_inner_support: whycon_tilt.InnerSupport | None = None
        self._support_of: _Found | None = None
        self.track_coast_frames = int(track_coast_frames)
        self.fit_below_px = float(fit_below_px)
        self.fit_refine = None if fit_refine is None else bool(fit_refine)
        self.small_below_px = float(small_below_px)
        self.fit_fixed_ratio = bool(fit_fixed_ratio)
        self.fit_glare = bool(fit_glare)
        self.fit_sigma_px = float(fit_sigma_px)
        self.fit_sigma_sd_px = float(fit_sigma_sd_px)
        self.fit_reach = float(fit_reach)
        if hole_seeds_per_frame < 0:
            raise ValueError(f"hole_seeds_per_frame must be >= 0, got {hole_seeds_per_frame}")
        self.hole_seeds_per_frame = int(hole_seeds_per_frame)
        #: A hole-seeded ring waiting for its second sighting: (centre px, outer px, t s).
        self._hole_pending: tuple[tuple[float, float], float, float] | None = None
        self._img: np.ndarray | None = None
        self._fit_models: list[tuple[float, tuple | None]] = []
        self._robust_budget = 0
        # Grey value -> linear light: edges are located half-way in linear light,
        # where blur leaves them in place (half-way in grey values would not be).
        self._lin = ((np.arange(256) / 255.0) ** self.gamma).astype(np.float32)
        self._thresholds = search_thresholds(self.gamma)
        #: Diagnostics: how many candidates each test rejected since construction.
        self.rejections: Counter[str] = Counter()
        self._K = camera.K.copy()
        self._dist = camera.dist.copy()
        self._has_dist = bool(np.any(self._dist != 0))
        self._f_px = 0.5 * (camera.fx + camera.fy)
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget the track, the previous normal and the adapted threshold."""
        self._threshold = self._thresholds[0]
        self._last_ok_threshold: int | None = None
        self._search_index = 0
        self._last_bbox: tuple[int, int, int, int] | None = None
        self._last_found: _Found | None = None
        self._misses = 0
        self._prev_normal: np.ndarray | None = None
        self._prev_t_s: float | None = None
        self._hole_pending = None

    @property
    def threshold(self) -> int:
        """The grey threshold the next search starts with (dark: value <= threshold)."""
        return self._threshold

    # ------------------------------------------------------------------ API

    def detect(
        self,
        image: np.ndarray,
        models: Mapping[int, WhyConModel],
        t_capture_s: float,
        *,
        track: bool = True,
    ) -> Detection | None:
        """The WhyCon in ``image`` (uint8, shape (H, W) of the camera), or None.

        ``models``: config id -> WhyConModel; the measured diameter ratio
        picks one (``config_id``) and its outer diameter scales the position.
        With ``track``, a window around the last detection is searched first
        (at more thresholds, upsampled for small rings, and occlusion-tolerant).

        With several rings in view, a ring whose ratio names a model is
        preferred over one that names none (a second, foreign ring never
        lends its geometry to the expected model's pose): the search goes on
        past an unnamed ring, a few candidates further.
        """
        found = self._run(image, models, t_capture_s, track=track, want_all=False)
        return found[0] if found else None

    def detect_all(
        self,
        image: np.ndarray,
        models: Mapping[int, WhyConModel],
        t_capture_s: float,
        *,
        track: bool = True,
    ) -> list[Detection]:
        """Every WhyCon ring in ``image``, the one ``detect`` would return first.

        The rest follow: rings naming a model before unnamed ones, larger
        first. The whole frame is searched (at the first threshold that finds
        a ring, up to ``max_candidates`` components), so this costs more than
        ``detect``. The tracking state follows the first ring.
        """
        return self._run(image, models, t_capture_s, track=track, want_all=True)

    def _run(
        self,
        image: np.ndarray,
        models: Mapping[int, WhyConModel],
        t_capture_s: float,
        *,
        track: bool,
        want_all: bool,
    ) -> list[Detection]:
        img = self._check_image(image)
        if not models:
            raise ValueError("models is empty: need at least one WhyConModel")
        self._img = img  # for the occlusion-tolerant fit from inside a region's verification
        self._robust_budget = self.cold_occlusion_tries
        self._recut_budget = self.cold_recut_tries
        self._robust_tried: set[tuple[int, int, int]] = set()
        # Rings accepted so far this call: the searches stop escalating (more
        # thresholds, more effort) once one is, not merely once one is verified.
        self._n_accepted = 0
        # Plain floats: a handful of models, compared a few times per frame.
        ratios = [float(m.diameter_ratio) for m in models.values()]
        # Each model's white surround (the screen's display area), for the model fit.
        self._fit_models = [
            (float(m.diameter_ratio), m.surround_in_radii()) for m in models.values()
        ]
        has_surround = any(sur is not None for _, sur in self._fit_models)
        refine = has_surround if self.fit_refine is None else self.fit_refine
        ids = list(models)
        dets: list[tuple[Detection, _Found]] = []
        n_unnamed = 0
        tracked = track and self._last_found is not None
        sources = [self._iter_window(img, ratios)] if tracked else []
        if want_all or not tracked:
            sources.append(self._iter_frame(img, ratios))
        for k, gen in enumerate(sources):
            for f in gen:
                if any(_same_ring(f, g) for _, g in dets):
                    continue
                if refine and f.outer_px < self.fit_below_px and not (f.occluded or f.fitted):
                    f = self._fit_small(img, f, ratios)
                    if f is None:
                        continue
                d = self._make_detection(f, models, ids, ratios, t_capture_s)
                if d is None:
                    continue
                if f.from_hole and not self._hole_confirmed(f, t_capture_s):
                    continue
                dets.append((d, f))
                self._n_accepted += 1
                if want_all:
                    continue
                if d.config_id is not None:
                    break
                n_unnamed += 1
                if n_unnamed >= 3:
                    break
            if not want_all and dets and (dets[-1][0].config_id is not None or n_unnamed >= 3):
                break
            if not want_all and k == 0 and tracked and not dets:
                # The tracked window had nothing: the whole frame, as cold.
                sources.append(self._iter_frame(img, ratios))
        if not dets:
            # The window stays where the ring was for a few frames (a leg or a
            # glare flash can hide it for a frame); never its result.
            self._misses += 1
            if self._misses > self.track_coast_frames:
                self._last_bbox = None
                self._last_found = None
            return []
        self._misses = 0
        # Named first; among those (and among the unnamed) the tracked ring or
        # the first found, which is the largest component: the search order.
        dets.sort(key=lambda df: df[0].config_id is None)
        first, f = dets[0]
        self._last_bbox = f.bbox
        self._last_found = f
        self._last_ok_threshold = f.threshold_used
        self._threshold = f.threshold_next
        self._search_index = 0
        self._prev_normal = np.asarray(first.extra["normal_cam"]).copy()
        self._prev_t_s = float(t_capture_s)
        return [d for d, _ in dets]

    # ------------------------------------------------------------------ search

    def _check_image(self, image: np.ndarray) -> np.ndarray:
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim != 2:
            raise ValueError(f"image: expected uint8 (H, W) grey, got {img.dtype} {img.shape}")
        expect = (self.camera.height_px, self.camera.width_px)
        if img.shape != expect:
            raise ValueError(f"image: expected shape {expect} (the camera's), got {img.shape}")
        return np.ascontiguousarray(img)

    def _iter_window(self, img: np.ndarray, ratios: list[float]) -> Iterator[_Found]:
        """Rings near the last one: the adapted threshold, then more effort.

        The window is cheap, so when the adapted threshold finds nothing it is
        searched again at finer thresholds (spread between the window's own
        black and white), upsampled when the ring is small, and finally with
        the occlusion-tolerant fit at each of those thresholds.
        """
        # The hull-prior fit is for rings with no track: here the last ring is a
        # better prior (the tracked occlusion-tolerant fit below).
        budget, self._robust_budget = self._robust_budget, 0
        recut, self._recut_budget = self._recut_budget, 0  # it has its own thresholds
        try:
            yield from self._iter_window_stages(img, ratios)
        finally:
            self._robust_budget = budget
            self._recut_budget = recut

    def _iter_window_stages(self, img: np.ndarray, ratios: list[float]) -> Iterator[_Found]:
        assert self._last_bbox is not None and self._last_found is not None
        x0, y0, x1, y1 = self._last_bbox
        m = max(8, int(math.ceil(self.track_margin * max(x1 - x0, y1 - y0))))
        H, W = img.shape
        wx0, wy0 = max(0, x0 - m), max(0, y0 - m)
        wx1, wy1 = min(W, x1 + m), min(H, y1 + m)
        for f in self._iter_region(img, wx0, wy0, wx1, wy1, self._threshold, ratios):
            yield f
        if self._n_accepted or not self.track_effort:
            return
        sub = img[wy0:wy1, wx0:wx1]
        thresholds = self._window_thresholds(sub)
        for t in thresholds:
            for f in self._iter_region(img, wx0, wy0, wx1, wy1, t, ratios):
                yield f
            if self._n_accepted:
                return
        small = self._last_found.outer_px < self.upsample_below_px
        if small:
            for t in [self._threshold, *thresholds]:
                f = self._search_upsampled(img, wx0, wy0, wx1, wy1, t, ratios)
                if f is not None:
                    yield f
                    return
        if self._last_found.outer_px < self.fit_below_px:
            f = self._fit_tracked(img, ratios)
            if f is not None:
                yield f
                return
        if self._last_found.outer_px >= self.occlusion_min_px:
            for t in [self._threshold, *thresholds]:
                f = self._verify_occluded(img, t, ratios)
                if f is not None:
                    yield f
                    return

    def _window_thresholds(self, sub: np.ndarray) -> list[int]:
        """Thresholds at 40, 25, 55, 15 and 70 % of the way from the window's black to its
        white (2nd and 98th percentiles, linear light), the adapted one left out."""
        hist = cv2.calcHist([sub], [0], None, [256], [0, 256]).ravel()
        cum = np.cumsum(hist)
        g_lo = int(np.searchsorted(cum, 0.02 * cum[-1]))
        g_hi = int(np.searchsorted(cum, 0.98 * cum[-1]))
        lo, hi = float(self._lin[g_lo]), float(self._lin[g_hi])
        out: list[int] = []
        for fr in (0.4, 0.25, 0.55, 0.15, 0.7):
            t = min(max(int(round(self._enc(lo + fr * (hi - lo)))), 1), 254)
            if t != self._threshold and t not in out:
                out.append(t)
        return out

    def _iter_frame(self, img: np.ndarray, ratios: list[float]) -> Iterator[_Found]:
        # Thresholds in order: the adapted one, the last one that worked, then
        # the bisection sequence, carrying on where the last frame stopped.
        # With nothing adapted yet (cold), the first cut is 40 % of the frame's
        # own white instead of 40 % of full scale: a dim frame (exposure 0.35
        # puts the screen's white at grey ~150) is then cut between ring and
        # screen on the first try, not after most of the sequence. Once a
        # threshold finds a ring, the next thresholds are not tried.
        first = self._threshold
        if self._last_ok_threshold is None:
            first = self._cold_threshold(img)
        order = [first]
        last_ok = self._last_ok_threshold
        if last_ok is not None and last_ok != first and self.thresholds_per_frame > 1:
            order.append(last_ok)
        for t in order:
            for f in self._iter_frame_at(img, t, ratios):
                yield f
            if self._n_accepted:
                return
        yield from self._iter_holes(img, ratios)
        if self._n_accepted:
            return
        tried = set(order)
        tries = len(order)
        seq = self._thresholds
        for _ in range(len(seq)):
            if tries >= self.thresholds_per_frame:
                break
            t = seq[self._search_index % len(seq)]
            self._search_index += 1
            if t in tried:
                continue
            tried.add(t)
            tries += 1
            for f in self._iter_frame_at(img, t, ratios):
                yield f
            if self._n_accepted:
                return
            self._threshold = t

    @property
    def _hole_max_outer_px(self) -> float:
        """The largest ring the hole path seeds: one the model fit takes, and no larger
        than segmentation misses."""
        return min(self.fit_below_px, self.small_below_px, HOLE_MAX_OUTER_PX)

    def _iter_holes(self, img: np.ndarray, ratios: list[float]) -> Iterator[_Found]:
        """Tiny rings by their hole (``whycon_holes``), fitted with the ring model: where
        the band joins the bezel or ground beyond a screen's edge, no dark component
        is a ring at any threshold, but the hole is still enclosed."""
        if self.hole_seeds_per_frame == 0:
            return
        seeds = whycon_holes.hole_seeds(
            img,
            ratios,
            max_outer_px=self._hole_max_outer_px,
            min_outer_px=self.min_outer_px,
            min_contrast=self.min_contrast,
            max_seeds=self.hole_seeds_per_frame,
        )
        thr = self._threshold
        k_mid = float(np.median(ratios))
        for sd in seeds:
            self.rejections["hole_seed"] += 1
            r = sd.outer_radius_px
            cx, cy = sd.center_px
            x0, y0 = int(math.floor(cx - r)), int(math.floor(cy - r))
            x1, y1 = int(math.ceil(cx + r)) + 1, int(math.ceil(cy + r)) + 1
            template = _Found(
                bbox=(x0, y0, x1, y1),
                C_outer=np.eye(3),
                C_inner=np.eye(3),
                fit_rms_px=0.0,
                threshold_next=thr,
                threshold_used=thr,
                n_outer_points=0,
                outer_px=2.0 * r,
                outer_semi_axes_px=(r, r),
                outer_center_px=(cx, cy),
                saturated=bool(img[int(round(cy)), int(round(cx))] >= 255),
                inner_scale=k_mid,
                contrast_grey=sd.contrast_grey,
                from_hole=True,
            )
            # ``ratios`` given: the tracked checks (twice the contrast, a model's ratio).
            f = self._fitted_found(img, template, (cx, cy), (r, r), 0.0, k_mid, ratios, ratios)
            if f is not None:
                yield f

    def _hole_confirmed(self, f: _Found, t_capture_s: float) -> bool:
        """Whether a hole-seeded ring was also seen, at about that place and size, in a
        frame within 0.25 s (the hole path's own guard against a ring-like speck of
        texture: one look is not a fix). Records this sighting. Either order: the
        station's resight (``StationPipeline.resight``) searches the frames before a
        first fix with a copy of this state, newest first, and must find the earlier
        sighting too, or the latency measured from the change is a frame late
        (measured: +53 ms, and from 10 m a beacon that then gave no fix)."""
        c = f.outer_center_px
        prev = self._hole_pending
        self._hole_pending = (c, f.outer_px, float(t_capture_s))
        if prev is None:
            return False
        (pcx, pcy), p_px, p_t = prev
        if not 0.0 < abs(t_capture_s - p_t) <= 0.25:
            return False
        if math.hypot(c[0] - pcx, c[1] - pcy) > 3.0 + 0.5 * f.outer_px:
            return False
        return abs(math.log(f.outer_px / max(p_px, 1e-9))) <= 0.2

    def _iter_frame_at(self, img: np.ndarray, thr: int, ratios: list[float]) -> Iterator[_Found]:
        """The whole frame at one threshold: half resolution first, then full."""
        H, W = img.shape
        if self.coarse:
            yield from self._iter_coarse(img, thr, ratios)
        if not self._n_accepted:
            yield from self._iter_region(img, 0, 0, W, H, thr, ratios)

    def _iter_coarse(self, img: np.ndarray, thr: int, ratios: list[float]) -> Iterator[_Found]:
        """Candidates on a 2x downscaled frame, each verified in a full-resolution window.

        Labelling a quarter of the pixels is ~4x cheaper; rings from ~12 px
        keep their hole at half resolution. The verification is the same
        window search as tracking, so the result is the full-frame one.
        """
        H, W = img.shape
        small = cv2.resize(img, (W // 2, H // 2), interpolation=cv2.INTER_AREA)
        _, dark = cv2.threshold(small, thr, 255, cv2.THRESH_BINARY_INV)
        n, _, stats, cents = cv2.connectedComponentsWithStats(dark, connectivity=8)
        if n <= 1:
            return
        st = stats[1:]
        bx, by, bw, bh, area = st[:, 0], st[:, 1], st[:, 2], st[:, 3], st[:, 4]
        hh, ww = small.shape
        ok = (bw >= 5) & (bh >= 5) & (bx > 0) & (by > 0) & (bx + bw < ww) & (by + bh < hh)
        ok &= area < 0.85 * bw * bh
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return
        c = cents[1:][idx]
        cxi = np.rint(c[:, 0]).astype(np.intp)
        cyi = np.rint(c[:, 1]).astype(np.intp)
        idx = idx[dark[cyi, cxi] == 0]
        for i in idx[np.argsort(-area[idx], kind="stable")][: self.max_candidates]:
            x0, y0, w, h = 2 * int(bx[i]), 2 * int(by[i]), 2 * int(bw[i]), 2 * int(bh[i])
            m = max(6, int(math.ceil(0.25 * max(w, h))))
            for f in self._iter_region(
                img,
                max(0, x0 - m),
                max(0, y0 - m),
                min(W, x0 + w + m),
                min(H, y0 + h + m),
                thr,
                ratios,
            ):
                yield f
                break  # one ring per coarse component

    def _search_region(
        self, img: np.ndarray, x0: int, y0: int, x1: int, y1: int, thr: int, ratios: list[float]
    ) -> _Found | None:
        return next(self._iter_region(img, x0, y0, x1, y1, thr, ratios), None)

    def _iter_region(
        self,
        img: np.ndarray,
        x0: int,
        y0: int,
        x1: int,
        y1: int,
        thr: int,
        ratios: list[float],
        *,
        scale: int = 1,
    ) -> Iterator[_Found]:
        """Verified rings in img[y0:y1, x0:x1] at ``thr``, largest component first.

        ``scale`` > 1: ``img`` is an upsampled window (by that factor) whose
        pixel (0, 0) lies at (x0, y0) of the frame; the rings are returned in
        frame coordinates.
        """
        sub = img[y0:y1, x0:x1] if scale == 1 else img
        _, dark = cv2.threshold(sub, thr, 255, cv2.THRESH_BINARY_INV)
        n, labels, stats, cents = cv2.connectedComponentsWithStats(dark, connectivity=8)
        if n <= 1:
            return
        st = stats[1:]
        hh, ww = sub.shape
        if n <= 33:
            idx = self._candidates_few(st, cents, dark, ww, hh, scale)
        else:
            idx = self._candidates_many(st, cents, dark, ww, hh, scale)
        for i in idx[: self.max_candidates]:
            f = self._verify(
                sub, labels, int(i) + 1, st[i], cents[i + 1], thr, x0, y0, ratios, scale
            )
            if f is None and scale == 1 and self._recut_budget > 0:
                f = self._recut(sub, st[i], thr, x0, y0, ratios)
            if f is not None:
                yield f

    def _search_upsampled(
        self, img: np.ndarray, x0: int, y0: int, x1: int, y1: int, thr: int, ratios: list[float]
    ) -> _Found | None:
        """The window upsampled (bilinear, x ``upsample``): a small ring's hole and band
        span more pixels, so they survive the threshold as connected regions."""
        s = self.upsample
        sub = img[y0:y1, x0:x1]
        up = cv2.resize(sub, (sub.shape[1] * s, sub.shape[0] * s), interpolation=cv2.INTER_LINEAR)
        return next(self._iter_region(up, x0, y0, x1, y1, thr, ratios, scale=s), None)

    def _recut(
        self, sub: np.ndarray, st: np.ndarray, thr: int, ox: int, oy: int, ratios: list[float]
    ) -> _Found | None:
        """A large candidate that failed at the frame's cut, searched again at its own.

        The frame's cut assumes a black ring (40 % of the frame's white, then a
        fixed sequence); a ring seen 70 deg off its normal has lost contrast
        (its black is raised toward its white), and a cut near its band's grey
        frays the thin band (the hole leaks, noise specks change the areas). The
        window around the candidate is cut half-way in linear light between
        its own black and white (5th and 95th percentiles of its bounding box)
        and verified with every test unchanged. Candidates from ``occlusion_min_px``
        and ``small_below_px`` (small rings keep the frame's cuts).
        """
        bx, by, bw, bh, _ = (int(v) for v in st)
        if max(bw, bh) < max(self.occlusion_min_px, self.small_below_px):
            return None
        g = np.sort(sub[by : by + bh, bx : bx + bw], axis=None)
        lo, hi = int(g[int(0.05 * g.size)]), int(g[int(0.95 * g.size)])
        t = int(round(self._enc(0.5 * float(self._lin[lo] + self._lin[hi]))))
        if abs(t - thr) < 8 or self._enc(float(self._lin[hi])) - lo < 2.0 * self.min_contrast:
            return None
        self._recut_budget -= 1
        img = self._img
        assert img is not None
        H, W = img.shape
        m = max(6, int(math.ceil(0.25 * max(bw, bh))))
        X0, Y0 = max(0, ox + bx - m), max(0, oy + by - m)
        X1, Y1 = min(W, ox + bx + bw + m), min(H, oy + by + bh + m)
        budget, self._recut_budget = self._recut_budget, 0  # once, not recursively
        try:
            return self._search_region(img, X0, Y0, X1, Y1, t, ratios)
        finally:
            self._recut_budget = budget

    def _candidates_many(
        self, st: np.ndarray, cents: np.ndarray, dark: np.ndarray, ww: int, hh: int, scale: int = 1
    ) -> list[int]:
        """Indices into ``st`` of components that could be rings, largest first (vectorised)."""
        bx, by, bw, bh, area = st[:, 0], st[:, 1], st[:, 2], st[:, 3], st[:, 4]
        lo = self.min_outer_px * scale
        ok = (bw >= lo) & (bh >= lo) & (area >= 8 * scale * scale)
        # A ring never touches the region's border: it is closed and has a quiet zone.
        m = _ROI_MARGIN
        ok &= (bx >= m) & (by >= m) & (bx + bw <= ww - m) & (by + bh <= hh - m)
        # Fill of the bounding box: a ring leaves its corners and its hole empty.
        fill = area / np.maximum(bw * bh, 1)
        ok &= (fill > 0.12) & (fill < 0.80)
        aspect = bw / np.maximum(bh, 1)
        ok &= (aspect > 0.25) & (aspect < 4.0)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return []
        c = cents[1:][idx]
        # A component's centroid lies within its bounding box: no clipping needed.
        cxi = np.rint(c[:, 0]).astype(np.intp)
        cyi = np.rint(c[:, 1]).astype(np.intp)
        # The centroid of a ring lies in its hole: a bright pixel.
        idx = idx[dark[cyi, cxi] == 0]
        return idx[np.argsort(-area[idx], kind="stable")].tolist()

    def _candidates_few(
        self, st: np.ndarray, cents: np.ndarray, dark: np.ndarray, ww: int, hh: int, scale: int = 1
    ) -> list[int]:
        """The same tests as ``_candidates_many`` in plain Python: faster for a few components
        (a tracking window)."""
        lo = self.min_outer_px * scale
        min_area = 8 * scale * scale
        m = _ROI_MARGIN
        out = []
        for i, ((bx, by, bw, bh, area), (cx, cy)) in enumerate(
            zip(st.tolist(), cents[1:].tolist(), strict=True)
        ):
            if bw < lo or bh < lo or area < min_area:
                continue
            if bx < m or by < m or bx + bw > ww - m or by + bh > hh - m:
                continue
            if not 0.12 < area / (bw * bh) < 0.80 or not 0.25 < bw / bh < 4.0:
                continue
            if dark[int(round(cy)), int(round(cx))] != 0:
                continue
            out.append((-area, i))
        out.sort()
        return [i for _, i in out]

    # ------------------------------------------------------------------ verify

    def _verify(
        self,
        sub: np.ndarray,
        labels: np.ndarray,
        label: int,
        st: np.ndarray,
        cent: np.ndarray,
        thr: int,
        ox: int,
        oy: int,
        ratios: list[float],
        scale: int = 1,
    ) -> _Found | None:
        bx, by, bw, bh, ring_area = (int(v) for v in st)
        # Is it a ring? ROI: the bounding box and 3 pixels around it (the
        # edge search looks up to 2 pixels beyond the boundary).
        m = _ROI_MARGIN
        rx0, ry0, rx1, ry1 = bx - m, by - m, bx + bw + m, by + bh + m
        G = sub[ry0:ry1, rx0:rx1]
        ring = labels[ry0:ry1, rx0:rx1] == label
        cx, cy = float(cent[0]) - rx0, float(cent[1]) - ry0
        seg = _inner_disk(G, thr, cx, cy)
        if seg is None:
            if scale == 1 and self._robust_budget > 0 and max(bw, bh) >= self.occlusion_min_px:
                # The hole leaks out (a glare spot breaks the ring): try the
                # occlusion-tolerant fit, its prior from the ring's convex hull
                # if that is an ellipse with a bright middle.
                prior = _hull_prior(ring, ring_area, G > thr, self.ratios_min_scale(ratios))
                if prior is not None:
                    (hx, hy), axes, ang, sc = prior
                    key = (round((hx + rx0 + ox) / 3), round((hy + ry0 + oy) / 3), thr)
                    if key not in self._robust_tried:
                        self._robust_tried.add(key)
                        self._robust_budget -= 1
                        prior = ((hx + rx0 + ox, hy + ry0 + oy), axes, ang, sc)
                        for t in (thr, None):  # None: the local half-way cut
                            f = self._verify_occluded(self._img, t, ratios, prior)
                            if f is not None:
                                return f
            return self._reject("inner")
        inner, (ix, iy, iw, ih, inner_area), (icx, icy) = seg
        # Sizes in frame pixels (an upsampled window's masks are ``scale`` x finer).
        diam = math.sqrt(bw * bh) / scale
        # Concentricity of the ring's and the disk's centroids. Perspective
        # moves them apart by up to ~ f * alpha^2 (alpha: the ring's angular
        # radius), which matters for big, close, tilted rings.
        off_px = math.hypot(icx - cx, icy - cy) / scale
        if off_px > 0.5 + 0.06 * diam + 0.5 * (diam / 2) ** 2 / self._f_px:
            return self._reject("concentric")
        # Area ratio, coarse: must be near some model's ratio.
        rho_bin = math.sqrt(inner_area / (inner_area + ring_area))
        slack = self.accept_ratio_tolerance + 1.5 / max(diam, 1.0)
        if min(abs(r - rho_bin) for r in ratios) > slack:
            return self._reject("area_ratio")
        # Roundness, part 1 (as the original): an ellipse fills pi/4 of its
        # bounding box when its axes are the box's; a thin ellipse turned in
        # the image fills less, pi/4 sqrt(1 - c^2) with c the correlation of
        # its second moments (0.48 at 70 degrees of tilt turned by 45), so the
        # fill is compared with that (never below 0.4 of the box).
        lo, hi = 0.55 - 1.0 / diam, 0.86 + 1.0 / diam
        k_out = _fill_factor((ring | inner).view(np.uint8))
        if not lo < (ring_area + inner_area) / (bw * bh * k_out) < hi:
            return self._reject("round_outer")
        di = math.sqrt(iw * ih) / scale
        k_in = _fill_factor(inner.view(np.uint8))
        if not lo - 1.0 / di < inner_area / (iw * ih * k_in) < hi + 1.0 / di:
            return self._reject("round_inner")
        # Black and white levels in linear light, robust to noise and to blur
        # of small rings: a low percentile of the ring, a high one of the disk
        # and of the surround.
        lin = self._lin
        g_out, g_ring, g_inner = _region_percentiles(G, ring, inner)
        black = float(lin[g_ring])
        white = 0.5 * float(lin[g_inner] + lin[g_out])
        contrast = self._enc(white) - self._enc(black)
        if contrast < self.min_contrast:
            return self._reject("contrast")

        # Sub-pixel edges where blur leaves them in place: half-way in linear
        # light between black and white, found along rows and columns from
        # each boundary pair of the segmentation (whose threshold may differ).
        level = 0.5 * (black + white)
        w_out = float(lin[g_out])
        L = cv2.LUT(G, lin)  # lin[G], faster
        po_all, pi, step, bright = _edge_points(
            L, ring, inner, level, bright_min=level + self.surround_min * (w_out - level)
        )
        po = po_all[bright]
        if len(po) < max(10.0, 1.5 * diam * scale):
            # Too much of the outline faces dim surroundings: use it all (the
            # fit is then biased a little outward there, but the ring is found).
            po = po_all
        # Enough of the outer boundary must be there (all of it gives ~4
        # points per pixel of diameter); where the ring touches other dark
        # areas there is none.
        if len(po) < max(10.0, 1.5 * diam * scale) or len(pi) < 6:
            return self._reject("few_points")
        if scale == 1:
            po += (rx0 + ox, ry0 + oy)
            pi += (rx0 + ox, ry0 + oy)
        else:
            # Upsampled pixel u has its centre at (u + 0.5) / s - 0.5 of the window.
            po = (po + (rx0 + 0.5, ry0 + 0.5)) / scale + (ox - 0.5, oy - 0.5)
            pi = (pi + (rx0 + 0.5, ry0 + 0.5)) / scale + (ox - 0.5, oy - 0.5)
        try:
            # One undistortion call for both boundaries.
            both = self._undistort(np.concatenate([po, pi]))
            Co_px, uo, (ao, bo), ctr_o, ang_o = self._fit_ellipse(both[: len(po)])
            Ci_px, _, (ai, bi), ctr_i, ang_i = self._fit_ellipse(both[len(po) :])
        except ValueError:
            return self._reject("fit")
        res = sampson_distances(Co_px, uo)
        rms = math.sqrt(float(res @ res) / res.size)
        if rms > self.max_fit_rms_px + 0.01 * diam:
            return self._reject("fit_rms")
        # Roundness, part 2: the pixel counts against the fitted ellipses' areas.
        tol = 0.1 + 2.0 / diam
        s2 = float(scale * scale)
        if abs(math.pi * ao * bo * s2 / (ring_area + inner_area) - 1.0) > tol:
            return self._reject("area_outer")
        if abs(math.pi * ai * bi * s2 / inner_area - 1.0) > tol + 2.0 / di:
            return self._reject("area_inner")
        if self.blur_correction > 0:
            # A blurred convex region's half-level contour lies ~sigma^2 / (2 R)
            # inside its edge (both the ring's outline and the disk shrink).
            # sigma (blur incl. the pixel's own area) from the mean rise per
            # pixel at the crossings, relative to white - black.
            sig2 = self.blur_correction * _blur_sigma_px(step / max(w_out - black, 1e-6)) ** 2
            ko = 1.0 + sig2 / (2.0 * ao * bo)
            ki = 1.0 + sig2 / (2.0 * ai * bi)
            Co_px = conic_from_ellipse(ctr_o, (ao * ko, bo * ko), ang_o)
            Ci_px = conic_from_ellipse(ctr_i, (ai * ki, bi * ki), ang_i)
            ao, bo = ao * ko, bo * ko
        Co, Ci = self._conics_normalised(Co_px, Ci_px)
        if scale == 1:
            bbox = (bx + ox, by + oy, bx + bw + ox, by + bh + oy)
        else:
            bbox = (
                ox + bx // scale,
                oy + by // scale,
                ox + -(-(bx + bw) // scale),
                oy + -(-(by + bh) // scale),
            )
        # The next search threshold: between the ring's and the disk's grey
        # levels (the original takes the mean of their mean brightness).
        t_next = g_ring + self.threshold_position * (0.5 * (g_inner + g_out) - g_ring)
        t_next = min(max(int(round(t_next)), 1), 254)
        semi = (max(ao, bo), min(ao, bo))
        # Clipped white: the true mid-level is unknown (higher), so the ring
        # looks thinner and the range too long (~9 % at 20 px at 2.5x
        # overexposure on the synthetic camera). Flagged, and quality halved.
        saturated = max(g_out, g_inner) >= 254
        return _Found(
            bbox,
            Co,
            Ci,
            rms,
            t_next,
            thr,
            len(po),
            diam,
            semi,
            ctr_o,
            saturated,
            ang_o if ao >= bo else ang_o + math.pi / 2,  # the major axis's angle
            math.sqrt(max(ai * bi, 0.0) / max(ao * bo, 1e-9)),
            False,
            contrast,
            inner_points_px=both[len(po) :] if diam >= self.small_below_px else None,
        )

    @staticmethod
    def ratios_min_scale(ratios: list[float]) -> float:
        """The inner/outer scale assumed for a ring with no history: the smallest model's."""
        return min(ratios)

    def _tracked_prior(self) -> tuple[tuple[float, float], tuple[float, float], float, float]:
        """The last ring's outer ellipse in distorted frame pixels (centre, semi-axes major
        and minor, major axis angle) and its inner/outer scale."""
        last = self._last_found
        assert last is not None
        cx, cy = last.outer_center_px
        if self._has_dist:
            # The stored ellipse is undistorted; near the ring distortion is a shift.
            ray = np.array(
                [
                    [
                        (cx - self.camera.cx) / self.camera.fx,
                        (cy - self.camera.cy) / self.camera.fy,
                        1.0,
                    ]
                ]
            )
            d = self._to_px(ray)[0]
            cx, cy = float(d[0]), float(d[1])
        return (cx, cy), last.outer_semi_axes_px, last.outer_angle_rad, last.inner_scale

    def _verify_occluded(
        self,
        img: np.ndarray,
        thr: int | None,
        ratios: list[float],
        prior: tuple[tuple[float, float], tuple[float, float], float, float] | None = None,
    ) -> _Found | None:
        """The tracked ring, part of it hidden (glare, a landing leg, a shadow): robust fits.

        Near the last ring's outer ellipse (grown by 35 % and 3 px: the motion
        of one frame), the dark pixels are the ring (and whatever occludes it;
        the dark beyond that radius is cut off), the bright ones inside the
        middle of the last band its hole. Sub-pixel boundary points as in
        ``_verify``; each ellipse is fitted by RANSAC (``whycon_robust``) so
        the occluder's edges are outliers. The ring is kept only if both
        fits cover >= 55 % of their outline, agree with the last ring's size
        and centre, are concentric, have a ratio near a model's (checked on
        the fitted ellipses, not on pixel counts), the band between them is
        mostly dark and the disk inside mostly bright, and (in
        ``_make_detection``) the ratio names a model.
        """
        # With no track (the prior is a broken ring's hull) the evidence must be
        # stronger: twice the contrast, 60 % of both outlines, most points inliers.
        cold = prior is not None
        min_contrast = 2.0 * self.min_contrast if cold else self.min_contrast
        min_cover = 0.6 if cold else 0.55
        if prior is None:
            prior = self._tracked_prior()
        (pcx, pcy), (pa, pb), pth, inner_scale = prior
        a_max = max(pa, pb)
        r_win = int(math.ceil(1.35 * a_max + 3 + _ROI_MARGIN))
        H, W = img.shape
        x0, y0 = max(0, int(pcx) - r_win), max(0, int(pcy) - r_win)
        x1, y1 = min(W, int(pcx) + r_win + 1), min(H, int(pcy) + r_win + 1)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        G = img[y0:y1, x0:x1]
        prior_w = ((pcx - x0, pcy - y0), (pa, pb), pth)
        rho = robust.elliptical_radius_map(G.shape, prior_w)
        # Tracked, the ring may have moved a frame's worth; a hull prior is this frame's
        # own ring, so only its outline's uncertainty is allowed (a wider window takes
        # in the ground beyond a tilted screen's narrow quiet zone: outlier edges).
        grow = (1.12 + 2.0 / max(min(pa, pb), 1.0)) if cold else 1.35 + 3.0 / max(min(pa, pb), 1.0)
        mid = 0.5 * (1.0 + inner_scale)
        if thr is None:
            # The cut that found the broken ring may sit near its black (a ring seen
            # at 70 deg loses contrast): cut half-way between the local black and
            # white in linear light instead.
            near = np.sort(G[rho < grow], axis=None)
            g_lo, g_hi = int(near[int(0.05 * near.size)]), int(near[int(0.9 * near.size)])
            thr = int(round(self._enc(0.5 * float(self._lin[g_lo] + self._lin[g_hi]))))
        dark = G <= thr
        ring = dark & (rho < grow)
        m = _ROI_MARGIN  # the edge search looks 2 px beyond a ring pixel
        ring[:m] = ring[-m:] = False
        ring[:, :m] = ring[:, -m:] = False
        inner = ~dark & (rho < mid)
        if not ring.any() or not inner.any():
            return self._reject("occ_masks")
        lin = self._lin
        g_sorted_ring = np.sort(G[ring & (rho > 0.8 * inner_scale)], axis=None)
        if g_sorted_ring.size < 8:
            return self._reject("occ_masks")
        g_ring = int(g_sorted_ring[int(0.1 * g_sorted_ring.size)])
        bright = ~dark & (rho < grow)
        gb = np.sort(G[bright], axis=None)
        g_white = int(gb[int(0.6 * gb.size)])
        black, white = float(lin[g_ring]), float(lin[g_white])
        white_grey, black_grey = self._enc(white), self._enc(black)
        if white_grey - black_grey < min_contrast:
            return self._reject("occ_contrast")
        level = 0.5 * (black + white)
        L = cv2.LUT(G, lin)
        po, pi, _, _ = _edge_points(L, ring, inner, level)
        if cold:
            # No track pins the fit: each point at its own edge's half-way level
            # (a glare spot raises both sides of the edges under it).
            po, ok_o = whycon_tilt.local_level_edges(L, po)
            pi, ok_i = whycon_tilt.local_level_edges(L, pi)
            po, pi = po[ok_o], pi[ok_i]
        inl_px = (0.3 + 0.005 * a_max) if cold else 0.45 + 0.01 * a_max
        c0 = prior_w[0]
        fo = robust.ransac_ellipse(po, c0, inlier_px=inl_px, seed=len(po))
        fi = robust.ransac_ellipse(pi, c0, inlier_px=inl_px, seed=len(pi) + 1)
        if fo is None or fi is None:
            return self._reject("occ_fit")
        (mo, eo), (mi, ei) = fo, fi
        if (
            robust.angular_coverage(po[mo], eo) < min_cover
            or robust.angular_coverage(pi[mi], ei) < min_cover
        ):
            return self._reject("occ_coverage")
        if cold and (np.count_nonzero(mo) < 0.6 * len(po) or np.count_nonzero(mi) < 0.6 * len(pi)):
            return self._reject("occ_outliers")
        (ocx, ocy), (oa, ob), _ = eo
        (icx, icy), (ia, ib), _ = ei
        if not 0.75 < math.sqrt(oa * ob / max(pa * pb, 1e-9)) < 1.33:
            return self._reject("occ_size")
        if math.hypot(ocx - c0[0], ocy - c0[1]) > 0.5 * a_max + 4.0:
            return self._reject("occ_moved")
        if math.hypot(ocx - icx, ocy - icy) > 0.5 + 0.08 * max(oa, ob):
            return self._reject("occ_concentric")
        rho_img = math.sqrt(ia * ib / max(oa * ob, 1e-9))
        if min(abs(r - rho_img) for r in ratios) > self.accept_ratio_tolerance:
            return self._reject("occ_ratio")
        band_dark, hole_bright, _ = robust.region_fractions(dark, eo, ei)
        if band_dark < 0.6 or hole_bright < 0.6:
            return self._reject("occ_regions")
        # Pose from the inliers, undistorted, in frame pixels.
        po_in = po[mo] + (x0, y0)
        pi_in = pi[mi] + (x0, y0)
        try:
            both = self._undistort(np.concatenate([po_in, pi_in]))
            Co_px, uo, (ao, bo), ctr_o, ang_o = self._fit_ellipse(both[: len(po_in)])
            Ci_px, _, (ai, bi), _, _ = self._fit_ellipse(both[len(po_in) :])
        except ValueError:
            return self._reject("occ_fit")
        res = sampson_distances(Co_px, uo)
        rms = math.sqrt(float(res @ res) / res.size)
        if rms > self.max_fit_rms_px + 0.01 * 2 * a_max:
            return self._reject("occ_fit_rms")
        Co, Ci, bbox = self._to_camera(Co_px, Ci_px, ctr_o, max(ao, bo))
        return _Found(
            bbox,
            Co,
            Ci,
            rms,
            thr,  # the occluder biases the grey levels: keep the cut that worked
            thr,
            int(np.count_nonzero(mo)),
            2.0 * math.sqrt(ao * bo),
            (max(ao, bo), min(ao, bo)),
            ctr_o,
            g_white >= 254,
            ang_o if ao >= bo else ang_o + math.pi / 2,
            math.sqrt(max(ai * bi, 0.0) / max(ao * bo, 1e-9)),
            True,
            white_grey - black_grey,
            cold,
            inner_points_px=self._undistort(pi + (x0, y0)) if cold else None,
        )

    def _conics_normalised(
        self, Co_px: np.ndarray, Ci_px: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The outer and inner conics (3, 3) from undistorted pixels to normalised camera
        coordinates (x_px = K x_n, so C_n = K^T C_px K), each scaled to unit Frobenius norm."""
        Co = self._K.T @ Co_px @ self._K
        Ci = self._K.T @ Ci_px @ self._K
        Co /= frobenius_norm(Co)
        Ci /= frobenius_norm(Ci)
        return Co, Ci

    def _to_camera(
        self,
        Co_px: np.ndarray,
        Ci_px: np.ndarray,
        center_px: tuple[float, float],
        semi_major_px: float,
    ) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]]:
        """Both conics in normalised coordinates and the tracking bounding box
        (x0, y0, x1, y1, pixels) of a ring found from ellipses rather than a component:
        the outer ellipse's circumscribed square grown by one pixel."""
        Co, Ci = self._conics_normalised(Co_px, Ci_px)
        ext = semi_major_px + 1.0
        bbox = (
            int(math.floor(center_px[0] - ext)),
            int(math.floor(center_px[1] - ext)),
            int(math.ceil(center_px[0] + ext)),
            int(math.ceil(center_px[1] + ext)),
        )
        return Co, Ci, bbox

    def _fit_small(self, img: np.ndarray, f: _Found, ratios: list[float]) -> _Found | None:
        """A small ring's ellipses from the blurred two-ellipse model (``whycon_fit``).

        The edge points' ellipses seed the fit; its result replaces them (the
        band of a ring under ~16 px never reaches its black, so the half-way
        edges are misplaced by a few per cent of the size). Checks in
        ``_accept_fit``; a ring the model cannot explain is dropped (at these
        sizes a textured ground's blob is not rare, and a blob is what the
        model explains worst).
        """
        x0, y0, x1, y1 = f.bbox
        centre = (0.5 * (x0 + x1 - 1), 0.5 * (y0 + y1 - 1))  # distorted frame pixels
        return self._fitted_found(
            img, f, centre, f.outer_semi_axes_px, f.outer_angle_rad, f.inner_scale, None, ratios
        )

    def _fit_tracked(self, img: np.ndarray, ratios: list[float]) -> _Found | None:
        """The tracked small ring found by the model fit alone, seeded by the last ring.

        For rings whose band or hole no threshold keeps whole (under ~12 px,
        JPEG, glare): the segmentation finds no candidate, the pixels still
        hold the ring. Stricter than a refinement: the ratio must be near a
        model's, and the contrast twice ``min_contrast``.
        """
        last = self._last_found
        assert last is not None
        centre, axes, ang, rho = self._tracked_prior()
        f = self._fitted_found(img, last, centre, axes, ang, rho, ratios, ratios)
        if f is None or f.outer_px >= TRACKED_RAYS_BELOW_PX:
            return f
        # A tiny ring fitted from the prior alone must also pass the hole path's ray
        # test at its centre: the model explained a beacon's rolling-shutter edge as a
        # 5 px ring (10 m landings: 2 wrong-model poses in 4606 paired). Only below
        # 7.5 px: from there a streaked or noisy broken ring is kept by the fit alone
        # (tests/vision/test_whycon_fit.py), and the rays would drop it.
        x0, y0, x1, y1 = f.bbox
        seen = whycon_holes.ring_at(
            img,
            (0.5 * (x0 + x1 - 1), 0.5 * (y0 + y1 - 1)),
            ratios,
            max_outer_px=self._hole_max_outer_px + 2.0,
            min_outer_px=self.min_outer_px - 1.0,
            min_contrast=self.min_contrast,
        )
        return f if seen is not None else self._reject("fit_tracked_rays")

    def _fit_ring_models(
        self,
        L: np.ndarray,
        centre: tuple[float, float],
        axes: tuple[float, float],
        ang: float,
        rho: float,
        sigma_prior: tuple[float, float] | None,
        black_prior: tuple[float, float] | None,
        model_ratios: list[float],
    ) -> whycon_fit.RingFit | None:
        """The model fit: with ``fit_fixed_ratio`` or a model's surround known, one fit
        per model (rho held at its ratio, its surround modelled), the one with the
        smallest residual; otherwise one fit with rho free."""
        kw = {
            "sigma_prior": sigma_prior,
            "black_prior": black_prior,
            "glare": self.fit_glare,
            "reach": self.fit_reach,
        }
        with_surround = [
            (r, sur) for r, sur in self._fit_models if sur is not None and 0.15 <= r <= 0.92
        ]
        if with_surround:
            # With the surround modelled the ratio is held too: free, a thin band's
            # width trades against its black (measured at 7 px on the default rig:
            # 97 % of range errors within 5 % free, 100 % held).
            if len({round(r, 6) for r, _ in with_surround}) == 1:
                r, sur = with_surround[0]
                return whycon_fit.fit_ring(
                    L, centre, axes, ang, r, inner_scale_fixed=r, surround=sur, **kw
                )
            # Several ratios (the id banks alternate 0.45 and 0.60): the held fit that
            # explains the pixels best names the model, but only by a margin. On 7-9 px
            # rings of 0.45 the right ratio's residual was the smaller in 106 of 108
            # fits, by 15 % at the median and 1-7 % at the 5th percentile; a free
            # ratio is no judge there (0.45 reads 0.54: nearer 0.60). Short of the
            # margin the ratio is set between the two, which ``_make_detection``
            # names no model (config None): no pose is paired with a guess.
            held = []
            for r, sur in with_surround:
                fr = whycon_fit.fit_ring(
                    L, centre, axes, ang, r, inner_scale_fixed=r, surround=sur, **kw
                )
                if fr is not None:
                    held.append((fr, r))
            # A ratio that explains the band only with a black below zero (the fit's
            # bound) is not the one shown: a wider band needs no negative light.
            # (The 0.60 fits of 0.45 rings sat at that bound in every frame looked at.)
            held = [(fr, r) for fr, r in held if fr.black > BLACK_FLOOR]
            if not held:
                return None
            held.sort(key=lambda h: h[0].rms_rel)
            best, r_best = held[0]
            rivals = [(fr, r) for fr, r in held[1:] if abs(r - r_best) > 1e-6]
            if rivals and rivals[0][0].rms_rel < HELD_NAME_MARGIN * best.rms_rel:
                return replace(best, inner_scale=0.5 * (r_best + rivals[0][1]))
            return best
        if not self.fit_fixed_ratio:
            return whycon_fit.fit_ring(L, centre, axes, ang, rho, **kw)
        fits = []
        for r in sorted({round(v, 6) for v in model_ratios if 0.15 <= v <= 0.92}):
            fr = whycon_fit.fit_ring(L, centre, axes, ang, r, inner_scale_fixed=r, **kw)
            if fr is not None:
                fits.append(fr)
        if not fits:
            return None
        fits.sort(key=lambda fr: fr.rms_rel)
        return fits[0]

    def _fitted_found(
        self,
        img: np.ndarray,
        f: _Found,
        centre: tuple[float, float],
        axes: tuple[float, float],
        ang: float,
        rho: float,
        ratios: list[float] | None,
        model_ratios: list[float],
    ) -> _Found | None:
        """Fit the ring model near ``centre`` (distorted frame px) and check it; the result
        is ``f`` with the fitted ellipses (``ratios`` given: the stricter tracked checks;
        ``model_ratios``: the models' ratios, for ``fit_fixed_ratio``)."""
        cx, cy = centre
        a, b = axes
        r = int(math.ceil(1.5 * a + 2))
        H, W = img.shape
        wx0, wy0 = max(0, int(cx) - r), max(0, int(cy) - r)
        wx1, wy1 = min(W, int(cx) + r + 2), min(H, int(cy) + r + 2)
        if wx1 - wx0 < 6 or wy1 - wy0 < 6:
            return None
        L = self._lin[img[wy0:wy1, wx0:wx1]]
        last = self._last_found
        sig_mu = (
            self.fit_sigma_px if last is None or last.fit_sigma_px is None else last.fit_sigma_px
        )
        prior_black = None if last is None or last.fit_black is None else (last.fit_black, 0.08)
        sigma_prior: tuple[float, float] | None = (sig_mu, self.fit_sigma_sd_px)
        if (last is None or last.fit_sigma_px is None) and any(
            sur is not None for _, sur in self._fit_models
        ):
            # A first fit with the surround modelled and the ratio held needs no blur
            # prior to stay a ring, and the prior's 0.8 px (the realistic camera's
            # blur fits at 1.1-1.3) doubled the residual of 8 px rings and let the
            # wrong ratio fit better (2 of 3 first fixes named 0.60 for 0.45).
            sigma_prior = None
        fit = self._fit_ring_models(
            L,
            (cx - wx0, cy - wy0),
            (a, b),
            ang,
            rho,
            sigma_prior,
            prior_black,
            model_ratios,
        )
        if fit is None:
            return self._reject("fit_small")
        why = self._accept_fit(fit, (cx - wx0, cy - wy0), a, b, ratios)
        if why is not None:
            return self._reject(why)
        contrast = self._enc(min(fit.white_inner, fit.white_outer)) - self._enc(max(fit.black, 0.0))
        pts = np.concatenate([fit.ellipse_points(1.0), fit.ellipse_points(fit.inner_scale)]) + (
            wx0,
            wy0,
        )
        try:
            und = self._undistort(pts)
            Co_px, _, (ao, bo), ctr_o, ang_o = self._fit_ellipse(und[:32])
            Ci_px, _, (ai, bi), _, _ = self._fit_ellipse(und[32:])
        except ValueError:
            return self._reject("fit_small")
        Co, Ci, bbox = self._to_camera(Co_px, Ci_px, ctr_o, max(ao, bo))
        grey = self._enc(fit.black) + self.threshold_position * contrast
        return replace(
            f,
            bbox=bbox if ratios is not None else f.bbox,
            C_outer=Co,
            C_inner=Ci,
            fit_rms_px=min(f.fit_rms_px, self.max_fit_rms_px) if ratios is None else 0.0,
            threshold_next=f.threshold_next if ratios is None else min(max(int(grey), 1), 254),
            outer_px=2.0 * math.sqrt(ao * bo) if ratios is not None else f.outer_px,
            outer_semi_axes_px=(max(ao, bo), min(ao, bo)),
            outer_center_px=ctr_o,
            outer_angle_rad=ang_o if ao >= bo else ang_o + math.pi / 2,
            inner_scale=math.sqrt(max(ai * bi, 0.0) / max(ao * bo, 1e-9)),
            # A refinement keeps the measured contrast (the small-ring floor is set
            # on it); the fitted black of a thin band can overshoot.
            contrast_grey=f.contrast_grey if ratios is None else contrast,
            occluded=False,
            from_hull=False,
            fitted=True,
            fit_sigma_px=fit.sigma_px,
            fit_black=fit.black,
        )

    def _accept_fit(
        self,
        fit: whycon_fit.RingFit,
        centre: tuple[float, float],
        a: float,
        b: float,
        ratios: list[float] | None,
    ) -> str | None:
        """Why the fitted ring is not a ring (a rejection name), or None.

        The model must explain the pixels (residual within 25 % of the
        contrast: JPEG and glare leave ~15 %), with a plausible blur, the
        size and place of its seed, both whites above the black by
        ``min_contrast`` (twice that from the tracked prior alone) and, from
        the tracked prior, a ratio near a model's.
        """
        fa, fb = fit.semi_axes_px
        if fit.rms_rel > 0.25:
            return "fit_small_rms"
        if not 0.2 <= fit.sigma_px <= 3.0:
            return "fit_small_blur"
        # The seed is this frame's segmentation or the last frame's ring: a ring's
        # size and shape change little from either (a fit that ran off to explain
        # the surround changes both).
        # (From the last frame: the ring may have grown or shrunk by a fifth.)
        lo, hi = (0.87, 1.15) if ratios is None else (0.78, 1.28)
        if not lo < math.sqrt(fa * fb / (a * b)) < hi:
            return "fit_small_size"
        if abs(math.log((fa / fb) / (max(a, b) / min(a, b)))) > 0.25:
            return "fit_small_shape"
        if math.hypot(fit.center_px[0] - centre[0], fit.center_px[1] - centre[1]) > 0.5 * b + 1.0:
            return "fit_small_moved"
        contrast = self._enc(min(fit.white_inner, fit.white_outer)) - self._enc(max(fit.black, 0.0))
        need = self.min_contrast if ratios is None else 2.0 * self.min_contrast
        if contrast < need:
            return "fit_small_contrast"
        if ratios is not None:
            slack = self.accept_ratio_tolerance + self.ratio_slack_px / max(
                2.0 * math.sqrt(fa * fb), 1.0
            )
            if min(abs(r - fit.inner_scale) for r in ratios) > slack:
                return "fit_small_ratio"
        return None

    def _inner_support(self, f: _Found, ratios: list[float]) -> whycon_tilt.InnerSupport | None:
        """``whycon_tilt.inner_support`` of ``f``'s inner edge (once per ring and call)."""
        if f.inner_points_px is None:
            return None
        if self._support_of is not f:
            self._support_of = f
            self.last_inner_support = whycon_tilt.inner_support(
                f.C_outer, f.inner_points_px, ratios, self._K, tol_px=TILT_INNER_TOL_PX
            )
        return self.last_inner_support

    def _inner_supports(self, f: _Found, ratios: list[float], best: int) -> bool:
        """A cold robust fit's inner edge follows the inner circle that one of its outer
        ellipse's two poses predicts, with the ratio of the model it names (``whycon_tilt``).

        Most inner points (``TILT_INNER_FRAC``) within ``TILT_INNER_TOL_PX`` of the
        prediction, around most of its outline (``TILT_INNER_COVERAGE``), and clearly
        fewer (half) for any other model's ratio.
        """
        s = self._inner_support(f, ratios)
        return (
            s is not None
            and s.ratio_index == best
            and s.inlier_frac >= TILT_INNER_FRAC
            and s.coverage >= TILT_INNER_COVERAGE
            and s.runner_up_ratio_frac <= 0.5 * s.inlier_frac
        )

    def _cold_threshold(self, img: np.ndarray) -> int:
        """40 % (in linear light) of the frame's white: its 99.5th percentile grey.

        A subsample of every 4th pixel in each direction is enough for a
        percentile; the marker's white screen is the frame's brightest large
        area. Never above the fixed sequence's first value (a bright frame
        keeps the original behaviour).
        """
        hist = cv2.calcHist([img[::4, ::4]], [0], None, [256], [0, 256]).ravel()
        cum = np.cumsum(hist)
        white = int(np.searchsorted(cum, 0.995 * cum[-1]))
        t = int(round(self._enc(0.4 * float(self._lin[white]))))
        return min(max(t, 1), self._thresholds[0])

    def _reject(self, why: str) -> None:
        self.rejections[why] += 1
        return None

    def _enc(self, lin: float) -> float:
        """Linear light in [0, 1] -> 8-bit grey value (float), the camera's encoding."""
        return 255.0 * max(0.0, min(1.0, lin)) ** (1.0 / self.gamma)

    def _undistort(self, pts_px: np.ndarray) -> np.ndarray:
        """Distorted pixel points (N, 2) -> undistorted pixel points (N, 2)."""
        if not self._has_dist:
            return pts_px
        # 5 fixed-point iterations (OpenCV's default): < 3e-4 px at the
        # corners of the preset lenses.
        return cv2.undistortPoints(
            pts_px.reshape(-1, 1, 2), self._K, self._dist, P=self._K
        ).reshape(-1, 2)

    @staticmethod
    def _fit_ellipse(
        pts: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, tuple[float, float], tuple[float, float], float]:
        """Ellipse through undistorted pixel points (N, 2).

        Returns the conic (3, 3), the points, the semi-axes (OpenCV's order),
        the centre and the angle of the first axis (radians). OpenCV's direct
        least-squares fit (Fitzgibbon's method; the pure numpy
        ``fit_ellipse_conic`` gives the same to 1e-5 px but costs 3x more).
        """
        (cx, cy), (w, h), ang = cv2.fitEllipseDirect(pts.astype(np.float32))
        if not (w > 0 and h > 0 and math.isfinite(w) and math.isfinite(h)):
            raise ValueError("no ellipse fits")
        C = conic_from_ellipse((cx, cy), (w / 2.0, h / 2.0), math.radians(ang))
        return C, pts, (w / 2.0, h / 2.0), (cx, cy), math.radians(ang)

    def _to_px(self, rays: np.ndarray) -> np.ndarray:
        """Rays (N, 3) -> distorted pixel coordinates (N, 2)."""
        rays = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
        if not self._has_dist:
            xy = rays[:, :2] / rays[:, 2:3]
            return xy * (self.camera.fx, self.camera.fy) + (self.camera.cx, self.camera.cy)
        px, _ = cv2.projectPoints(rays, _ZERO3, _ZERO3, self._K, self._dist)
        return px.reshape(-1, 2)

    # ------------------------------------------------------------------ pose

    def _make_detection(
        self,
        f: _Found,
        models: Mapping[int, WhyConModel],
        ids: list[int],
        ratios: list[float],
        t_capture_s: float,
    ) -> Detection | None:
        try:
            # (plane_cuts takes the two normals as they come: no np.stack)
            N, rays_o, r_o = plane_cuts(f.C_outer, candidate_normals(f.C_outer))
            _, rays_i, r_i = plane_cuts(f.C_inner, N)
        except (ValueError, np.linalg.LinAlgError):
            return self._reject("pose")
        na, nb = N
        ca, cb = rays_o
        roa, rob = float(r_o[0]), float(r_o[1])
        cia, cib = rays_i
        ria = float(r_i[0])
        ratio = ria / roa
        err = [abs(r - ratio) for r in ratios]
        order = sorted(range(len(err)), key=err.__getitem__)
        best = order[0]
        # Blur shrinks a small inner disk more than the ring: widen by size.
        slack = self.ratio_slack_px / max(f.outer_px, 1.0)
        if err[best] > self.accept_ratio_tolerance + slack:
            return self._reject("ratio")
        tol = self.ratio_tolerance + slack
        config_id: int | None = None
        if err[best] <= tol:
            runner_up = err[order[1]] if len(order) > 1 else math.inf
            # Two models both close and about equally close: do not guess.
            if not (runner_up <= tol and runner_up < 2.0 * err[best]):
                config_id = ids[best]
        model = models[ids[best]]
        radius_m = model.outer_diameter_m / 2.0

        # Concentric-circle evidence: for the true plane the inner circle's
        # centre coincides with the outer's.
        disc_a = math.hypot(cia[0] - ca[0], cia[1] - ca[1]) * self._f_px
        disc_b = math.hypot(cib[0] - cb[0], cib[1] - cb[1]) * self._f_px
        if (
            f.from_hull
            and min(disc_a, disc_b) > 0.6 + 0.005 * f.outer_px
            and not self._inner_supports(f, ratios, best)
        ):
            # A cold robust fit whose inner and outer ellipses agree on no plane
            # is biased by what is left of the occluder (measured at 70 deg with
            # glare: > 1 px here went with 6-9 % range errors, < 0.7 px with < 2.5 %),
            # unless the inner edge follows the inner circle one of the outer
            # ellipse's two poses predicts (the free inner fit was the biased one).
            # (Tracked, the prior pins the fit: 25 % occlusions keep < 2 % there.)
            return self._reject("occ_discrepancy")
        cos_ab = float(na @ nb)
        if cos_ab > math.cos(math.radians(0.05)):
            primary_a, rule = True, "none"
        elif abs(disc_a - disc_b) > self.concentric_margin_px and 3.0 * min(disc_a, disc_b) < max(
            disc_a, disc_b
        ):
            primary_a, rule = disc_a < disc_b, "concentric"
        elif (
            f.outer_semi_axes_px[0] >= self.small_below_px
            and (sup := self._inner_support(f, ratios)) is not None
            and abs(sup.normal_fracs[0] - sup.normal_fracs[1]) >= TILT_NORMAL_MARGIN
        ):
            # Steep views: both centre discrepancies are ~1 px, but the inner edge
            # follows the inner circle of the true plane's pose more closely. Rings
            # from twice ``small_below_px`` across (at 20 px the edge noise decided
            # wrongly as often as not: 4 right in 12 where "facing" had 7).
            primary_a = sup.normal_fracs[0] > sup.normal_fracs[1]
            rule = "inner_support"
        elif (
            self._prev_normal is not None
            and self._prev_t_s is not None
            and abs(t_capture_s - self._prev_t_s) <= self.continuity_timeout_s
        ):
            primary_a = float(na @ self._prev_normal) >= float(nb @ self._prev_normal)
            rule = "continuity"
        else:
            # The normal closer to the line of sight: the less oblique view.
            fa = float(na @ ca) / math.sqrt(float(ca @ ca))
            fb = float(nb @ cb) / math.sqrt(float(cb @ cb))
            primary_a, rule = fa >= fb, "facing"
        if primary_a:
            n_p, ray_p, r_p, n_q, ray_q, r_q = na, ca, roa, nb, cb, rob
        else:
            n_p, ray_p, r_p, n_q, ray_q, r_q = nb, cb, rob, na, ca, roa
        # The cut at unit plane distance has radius r: scale to the model's radius.
        c = ray_p * (radius_m / (r_p * float(n_p @ ray_p)))
        c_alt = ray_q * (radius_m / (r_q * float(n_q @ ray_q)))

        off = np.asarray(model.center_marker_m, dtype=np.float64)
        R = rotation_from_normal(n_p)
        R_alt = rotation_from_normal(n_q)
        T = _EYE4.copy()  # np.eye(4), without its call cost
        T[:3, :3] = R
        T[:3, 3] = c - R @ off
        T_alt = _EYE4.copy()
        T_alt[:3, :3] = R_alt
        T_alt[:3, 3] = c_alt - R_alt @ off

        semi_major, semi_minor = f.outer_semi_axes_px
        ex, ey = f.outer_center_px
        # The centres (both normals', the ellipse's) and, as a drawing aid,
        # the circle's outline, 24 points.
        pts = np.empty((3 + len(_OUTLINE), 3))
        pts[0] = ray_p
        pts[1] = ray_q
        pts[2] = (
            (ex - self.camera.cx) / self.camera.fx,
            (ey - self.camera.cy) / self.camera.fy,
            1.0,
        )
        pts[3:] = _OUTLINE @ R.T * radius_m + c
        px = self._to_px(pts)
        quality = max(0.0, 1.0 - f.fit_rms_px / (self.max_fit_rms_px + 1e-9))
        quality *= min(1.0, semi_major / 10.0)
        if f.saturated:
            quality *= 0.5

        if config_id is None and f.contrast_grey < 2.0 * self.min_contrast:
            # A ring that names no model and barely stands out is more likely
            # ground texture (measured: a 12 px blob of ratio 0.36, contrast 22).
            return self._reject("unnamed_contrast")
        if f.outer_px < self.small_below_px and f.contrast_grey < 2.0 * self.min_contrast:
            # A small ring's shape tests rest on a few dozen pixels, so ground
            # texture passes them now and then (measured: 3 fixes in 4000 moving
            # ground frames, 5-9 px, contrast 20-25 grey levels); a screen's ring
            # stands out by >= 44 levels on the default rig at 10 m, >= 65 dim.
            return self._reject("small_contrast")
        if f.occluded and config_id is None:
            # The occlusion-tolerant fit is trusted only when its ratio names a model.
            return self._reject("occluded_unnamed")
        return Detection(
            t_capture_s=float(t_capture_s),
            family="whycon",
            T_cam_marker=T,
            config_id=config_id,
            yaw_observable=False,
            quality=float(min(1.0, quality)),
            reprojection_error_px=f.fit_rms_px,
            markers_used=(),
            image_points_px=px[3:],
            T_cam_marker_alt=T_alt,
            diameter_ratio=ratio,
            outer_diameter_px=2.0 * semi_major,
            extra={
                "center_px": px[0],
                "center_px_alt": px[1],
                "ellipse_center_px": px[2],
                "normal_cam": n_p,
                "normal_cam_alt": n_q,
                "center_cam_m": c,
                "ambiguity": rule,
                "concentric_discrepancy_px": (disc_a, disc_b) if primary_a else (disc_b, disc_a),
                "threshold": f.threshold_next,
                "bbox_px": f.bbox,
                "model_id": ids[best],
                "minor_diameter_px": 2.0 * semi_minor,
                "n_edge_points": f.n_outer_points,
                "saturated": f.saturated,
                "occluded": f.occluded,
                "fitted": f.fitted,
            },
        )


def _fill_factor(mask: np.ndarray) -> float:
    """The bounding-box fill of the ellipse with this mask's second moments, over pi/4."""
    mo = cv2.moments(mask, binaryImage=True)
    den = mo["mu20"] * mo["mu02"]
    if den <= 0:
        return 1.0
    c2 = mo["mu11"] * mo["mu11"] / den
    return max(0.4 / (math.pi / 4), math.sqrt(max(0.0, 1.0 - c2)))


def _hull_prior(
    ring: np.ndarray, ring_area: int, bright: np.ndarray, inner_scale: float
) -> tuple[tuple[float, float], tuple[float, float], float, float] | None:
    """An outer-ellipse guess for a broken ring: the ellipse of its convex hull's moments.

    None unless the hull looks like a ring's: its area within 12 % of that
    ellipse's, the component fills 30-90 % of it (a ring with a gap), and the
    middle is bright (the hole).
    """
    pts = cv2.findNonZero(ring.view(np.uint8))
    if pts is None or len(pts) < 8:
        return None
    hull = cv2.convexHull(pts)
    mo = cv2.moments(hull)
    if mo["m00"] <= 4:
        return None
    cx, cy = mo["m10"] / mo["m00"], mo["m01"] / mo["m00"]
    cov = np.array([[mo["mu20"], mo["mu11"]], [mo["mu11"], mo["mu02"]]]) / mo["m00"]
    w, v = np.linalg.eigh(cov)
    if w[0] <= 0:
        return None
    # A filled ellipse's variance along an axis is (semi-axis / 2)^2; the hull
    # through pixel centres misses about half a pixel all round.
    a, b = 2.0 * math.sqrt(w[1]), 2.0 * math.sqrt(w[0])
    if abs(mo["m00"] / (math.pi * a * b) - 1.0) > 0.12:
        return None
    if not 0.3 < ring_area / mo["m00"] < 0.9:
        return None
    xi, yi = int(round(cx)), int(round(cy))
    if not bright[yi, xi]:
        return None
    ang = math.atan2(v[1, 1], v[0, 1])
    outer = ((cx, cy), (a + 0.5, b + 0.5), ang)
    arc = _hull_arc_ellipse(hull.reshape(-1, 2), mo["m00"])
    if arc is not None:
        # The gap cut off a cap of the ellipse (glare at the end of a thin ring's
        # major axis): the moments give a shorter, off-centre ellipse, the hull's
        # vertices (all on the outer boundary) the whole one.
        (cx, cy), (a, b), ang = arc
        outer = ((cx, cy), (a + 0.5, b + 0.5), ang)
    # The band a ring of the smallest model's ratio would have must be mostly
    # dark, its middle mostly bright (ground blobs with a notch are not).
    inner = ((cx, cy), (inner_scale * a, inner_scale * b), ang)
    band_dark, hole_bright, _ = robust.region_fractions(~bright, outer, inner, margin_px=1.5)
    if band_dark < 0.6 or hole_bright < 0.6:
        return None
    return (cx, cy), (a + 0.5, b + 0.5), ang, inner_scale


def _hull_arc_ellipse(
    hull_px: np.ndarray, hull_area: float
) -> tuple[tuple[float, float], tuple[float, float], float] | None:
    """The ellipse through a convex hull's vertices (K, 2), pixel centres: (centre,
    semi-axes (major, minor), major axis angle), or None.

    A ring broken open keeps its whole outer boundary but a gap; every hull
    vertex lies on that boundary (the gap is one chord). Kept only when the
    vertices lie on it (RMS <= 0.7 px) and the hull fills 60-100 % of it.
    """
    if len(hull_px) < 6:
        return None
    (cx, cy), (w, h), ang_deg = cv2.fitEllipseDirect(hull_px.astype(np.float32))
    if not (w > 0 and h > 0 and math.isfinite(w) and math.isfinite(h)):
        return None
    a, b, ang = w / 2.0, h / 2.0, math.radians(ang_deg)
    if b > a:
        a, b, ang = b, a, ang + math.pi / 2
    C = conic_from_ellipse((cx, cy), (a, b), ang)
    res = sampson_distances(C, hull_px.astype(np.float64))
    if math.sqrt(float(res @ res) / res.size) > 0.7:
        return None
    fill = hull_area / (math.pi * a * b)
    if not 0.6 < fill < 1.0:
        return None
    return (float(cx), float(cy)), (a, b), ang


def _same_ring(a: _Found, b: _Found) -> bool:
    """Two finds of one ring (the coarse and the full-resolution search, or the window)."""
    ax, ay = a.outer_center_px
    bx, by = b.outer_center_px
    return math.hypot(ax - bx, ay - by) < 0.5 * max(a.outer_semi_axes_px[1], 1.0)


def _inner_disk(
    G: np.ndarray, thr: int, cx: float, cy: float
) -> tuple[np.ndarray, tuple[int, int, int, int, int], tuple[float, float]] | None:
    """The bright 4-connected component under (cx, cy), if enclosed: mask, stats, centroid."""
    _, bright = cv2.threshold(G, thr, 1, cv2.THRESH_BINARY)
    _, blab, bst, bcent = cv2.connectedComponentsWithStats(bright, connectivity=4)
    h, w = G.shape
    xi, yi = int(round(cx)), int(round(cy))
    if not (0 <= xi < w and 0 <= yi < h):
        return None
    li = int(blab[yi, xi])
    if li == 0:
        return None
    ix, iy, iw, ih, area = (int(v) for v in bst[li])
    if ix == 0 or iy == 0 or ix + iw >= w or iy + ih >= h:
        return None  # the "hole" leaks to the outside: not a closed ring
    if area < 3:
        return None
    return blab == li, (ix, iy, iw, ih, area), (float(bcent[li][0]), float(bcent[li][1]))


def _edge_points(
    L: np.ndarray,
    ring: np.ndarray,
    inner: np.ndarray,
    level: float,
    bright_min: float | None = None,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Sub-pixel boundary points of the ring: outer (N, 2) and inner (M, 2), ROI pixels (x, y).

    Also the mean rise of ``L`` over the pixel step that holds an outer
    crossing (a measure of the blur; the outer edge faces a wide white),
    and which outer points (N,) have a bright surround: the profile two
    pixels outside reaches ``bright_min`` (all True without it). Outer
    points whose surround stays dim (the ring nearly touches other dark
    areas there) are biased outward; the caller leaves them out if enough
    remain.

    ``L`` (h, w) linear light; ``ring``/``inner`` masks with >= 3 pixels of
    margin around the ring. Every 4-neighbour pair with exactly one ring
    pixel p straddles the boundary (a dark neighbour would belong to the
    ring). Along that row or column, outward from p, the profile rises
    through ``level`` between p-1 and p, p and p+1, or p+1 and p+2; the
    crossing is interpolated linearly. A pair whose profile does not rise
    through ``level`` there (the ring touches another dark area) gives no
    point. A point is on the inner boundary when p's neighbour is in ``inner``.
    """
    h, w = ring.shape
    Lf, rf, inf = L.ravel(), ring.ravel(), inner.ravel()
    # Both directions at once on flat indices: a row step is 1, a column step w.
    # Pair (y, x)-(y, x+1) is flat index f = y (w - 1) + x of the (h, w - 1)
    # comparison, pixel y w + x = f + f // (w - 1); pair (y, x)-(y+1, x) is
    # already the pixel's flat index.
    fh = np.flatnonzero(ring[:, :-1] ^ ring[:, 1:])
    fv = np.flatnonzero(ring[:-1, :] ^ ring[1:, :])
    first = np.concatenate([fh + fh // (w - 1), fv])
    unit = np.empty(first.size, np.intp)
    unit[: fh.size] = 1
    unit[fh.size :] = w
    first_is_ring = rf.take(first)
    d = np.where(first_is_ring, unit, -unit)  # outward from the ring pixel p
    p = np.where(first_is_ring, first, first + unit)
    p_out = p + d
    am, a0, a1, a2 = Lf.take(p - d), Lf.take(p), Lf.take(p_out), Lf.take(p_out + d)
    is_in = inf.take(p_out)
    inward = level < a0
    middle = ~inward & (level < a1)
    with np.errstate(divide="ignore", invalid="ignore"):
        pos = np.where(
            inward,
            -1.0 + (level - am) / (a0 - am),  # valid if am <= level
            np.where(middle, (level - a0) / (a1 - a0), 1.0 + (level - a1) / (a2 - a1)),
        )
    ok = np.where(inward, am <= level, middle | (a2 > level))
    mid_out = middle & ~is_in
    n_mid = int(np.count_nonzero(mid_out))
    step = float((a1[mid_out] - a0[mid_out]).sum()) / n_mid if n_mid else 1.0
    pos, p, d, is_in, a2 = pos[ok], p[ok], d[ok], is_in[ok], a2[ok]
    horiz = np.abs(d) == 1  # d is +-1 along a row, +-w (w > 1) along a column
    off = np.where(d > 0, pos, -pos)
    row, col = np.divmod(p, w)
    pts = np.empty((p.size, 2))
    pts[:, 0] = col + np.where(horiz, off, 0.0)
    pts[:, 1] = row + np.where(horiz, 0.0, off)
    out = ~is_in
    if bright_min is None:
        bright = np.ones(int(np.count_nonzero(out)), bool)
    else:
        bright = a2[out] >= bright_min
    return pts[out], pts[is_in], step, bright


def _region_percentiles(G: np.ndarray, ring: np.ndarray, inner: np.ndarray) -> tuple[int, int, int]:
    """Grey levels: 90th percentile outside, 10th of the ring, 90th of the inner disk.

    One histogram over (region, grey value): far cheaper than np.percentile.
    """
    # Key region * 256 + grey (region 0 outside, 1 ring, 2 disk; the masks
    # are disjoint) in 16 bits: the same histogram, fewer bytes to touch.
    code = ring.view(np.uint8) | (inner.view(np.uint8) << 1)
    key = (code.astype(np.uint16) << 8) | G
    hist = np.bincount(key.ravel(), minlength=3 * 256).reshape(3, 256)
    cum = np.cumsum(hist, axis=1)
    q = np.array([0.9, 0.1, 0.9]) * cum[:, -1]
    idx = (cum < q[:, None]).sum(axis=1)
    return int(idx[0]), int(idx[1]), int(idx[2])
