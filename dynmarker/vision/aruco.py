"""ArUco board detection and pose: OpenCV's ArucoDetector plus a small-marker decoder.

Pipeline for one frame:

1. the 8-bit image is linearised with the camera's encoding gamma (blur
   mixes light linearly; in gamma-encoded values a blurred black cell next
   to white looks far brighter than half-way, and OpenCV's Otsu bit
   threshold misreads small markers);
2. ``cv2.aruco.ArucoDetector`` finds and decodes markers; their contour
   corners are then refined from sub-pixel edge lines (``_refine_edges``);
3. the quads it rejected that are small (a few pixels per cell) are decoded
   again here: one bilinear sample at each cell centre, the threshold half-way
   between the black border and the white quiet zone around it, and an
   *exact* dictionary match in one of the four rotations (no error
   correction: a false marker on textured ground is worse than a miss);
   when neither found a marker of the wanted models, steps 2-3 run again on
   the image (or tracking window) resized ×2: OpenCV's contour stage misses
   many quads under ~16 px side at the native size and finds them at twice
   the size; corners map back as x = (x_up + 0.5) / 2 - 0.5 and the decoder
   samples the original image;
4. the detected ids name the config (id banks: consecutive configs use
   disjoint ids); with a first pose, the board's missing markers are decoded
   where the pose projects them (guided decoding, exact code required).
   Markers of the chosen config give the board pose with
   ``cv2.solvePnPGeneric(SOLVEPNP_IPPE)`` (planar, both solutions of the
   planar ambiguity) and ``cv2.solvePnPRefineLM``. When the two solutions
   fit about equally well (a single small or far marker: the "flip"), the
   one closer to the prior pose wins — the caller's ``prior_T_cam_marker``
   or this detector's last pose if it is recent.

Only dynmarker.vision calls OpenCV detection APIs; results are plain
:class:`~dynmarker.vision.results.Detection` objects.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from dynmarker.geometry.camera import CameraModel
from dynmarker.geometry.pose import rotation_angle_rad
from dynmarker.geometry.transforms import make_T
from dynmarker.markers.dictionaries import custom_dictionary
from dynmarker.markers.specs import ARUCO_DICTIONARIES, ArucoBoardModel
from dynmarker.vision.results import Detection

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)
#: Edge refinement: profile positions along each side (fractions of it) and
#: across it (fractions of the reach); corner index of the next / previous corner.
_EDGE_ALONG = np.linspace(0.15, 0.85, 9)
_EDGE_ACROSS = np.linspace(-1.0, 1.0, 15)
_NEXT = [1, 2, 3, 0]
_NEXT_IDX = np.array(_NEXT)
_PREV = [3, 0, 1, 2]
_PREV_IDX = np.array(_PREV)


@dataclass(frozen=True)
class MarkerObservation:
    """One decoded marker: its id and corners (4, 2) px in OpenCV order (TL, TR, BR, BL)."""

    marker_id: int
    corners_px: np.ndarray
    decoder: str  # "opencv", "small" or "guided"
    upscaled: bool = False  # found by the x2 pass

    @property
    def side_px(self) -> float:
        """Mean side length in pixels."""
        (x0, y0), (x1, y1), (x2, y2), (x3, y3) = self.corners_px.tolist()
        return 0.25 * (
            math.hypot(x1 - x0, y1 - y0)
            + math.hypot(x2 - x1, y2 - y1)
            + math.hypot(x3 - x2, y3 - y2)
            + math.hypot(x0 - x3, y0 - y3)
        )


@lru_cache(maxsize=16)
def _dictionary(name: str):
    if name not in ARUCO_DICTIONARIES:
        raise ValueError(
            f"unknown ArUco dictionary {name!r}; known: {', '.join(ARUCO_DICTIONARIES)}"
        )
    custom = custom_dictionary(name)
    if custom is not None:  # a dictionary file: its bits, as OpenCV packs them
        packed = np.concatenate([cv2.aruco.Dictionary.getByteListFromBits(b) for b in custom.bits])
        return cv2.aruco.Dictionary(packed, custom.marker_size, custom.max_correction_bits)
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@lru_cache(maxsize=16)
def _code_table(name: str) -> tuple[np.ndarray, dict[bytes, tuple[int, int]]]:
    """Inner bits of every id, and a lookup from observed bits to (id, rotation)."""
    d = _dictionary(name)
    n = d.bytesList.shape[0]
    bits = d.markerSize
    table: dict[bytes, tuple[int, int]] = {}
    codes = np.zeros((n, bits, bits), np.uint8)
    for marker_id in range(n):
        img = cv2.aruco.generateImageMarker(d, marker_id, bits + 2, borderBits=1)
        m = (img[1:-1, 1:-1] > 127).astype(np.uint8)
        codes[marker_id] = m
        for k in range(4):
            key = np.ascontiguousarray(np.rot90(m, k)).tobytes()
            table.setdefault(key, (marker_id, k))
    return codes, table


@lru_cache(maxsize=8)
def _cell_points(cells: int) -> np.ndarray:
    """Unit-square points (k, 2): the cell centres row by row, then the quiet-zone ring."""
    g = np.arange(cells) + 0.5
    cu, cv_ = np.meshgrid(g, g)
    g2 = np.arange(cells + 2) - 0.5
    ru, rv = np.meshgrid(g2, g2)
    on_ring = (ru < 0) | (rv < 0) | (ru > cells) | (rv > cells)
    pts = (
        np.vstack(
            [
                np.column_stack([cu.ravel(), cv_.ravel()]),
                np.column_stack([ru[on_ring], rv[on_ring]]),
            ]
        )
        / cells
    )
    pts.flags.writeable = False  # shared by every call
    return pts


@lru_cache(maxsize=16)
def _profile_rows(n_markers: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat-index bases for the edge profiles of n markers (see ``_refine_edges``).

    ``rows``: the first sample of each profile in the (M, 4, A, X) samples;
    ``srows``: s_steps[m, side, k - 1] of the (M, 4, X) steps is at srows + k.
    """
    n_along, n_across = _EDGE_ALONG.size, _EDGE_ACROSS.size
    rows = np.arange(n_markers * 4 * n_along) * n_across
    srows = np.repeat(np.arange(n_markers * 4) * n_across - 1, n_along)
    rows.flags.writeable = False
    srows.flags.writeable = False
    return rows, srows


@lru_cache(maxsize=8)
def _border_mask(cells: int) -> np.ndarray:
    """(cells, cells) True on the black border cells of a marker."""
    mask = np.ones((cells, cells), bool)
    mask[1:-1, 1:-1] = False
    mask.flags.writeable = False
    return mask


def _detector_parameters(adaptive_window_px: tuple[int, ...], min_side_px: float, image_max: int):
    p = cv2.aruco.DetectorParameters()
    p.adaptiveThreshWinSizeMin = int(min(adaptive_window_px))
    p.adaptiveThreshWinSizeMax = int(max(adaptive_window_px))
    if len(adaptive_window_px) > 1:
        w = sorted(adaptive_window_px)
        p.adaptiveThreshWinSizeStep = int(max(1, w[1] - w[0]))
    else:
        p.adaptiveThreshWinSizeStep = 10
    p.minMarkerPerimeterRate = max(1e-3, 4.0 * min_side_px / image_max)
    p.maxMarkerPerimeterRate = 4.0
    # No OpenCV corner refinement: the edge-line refinement replaces every
    # corner anyway. Measured on the perception bench's board trajectory:
    # a little faster, and the pose no worse (p95 position error 2.2 mm
    # against 4.0 mm with CORNER_REFINE_SUBPIX, same rates by size).
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
    # Small markers sit close to the screen edge when the screen is full;
    # a border of 2 px is enough for the corner refinement window.
    p.minDistanceToBorder = 2
    return p


class ArucoBoardDetector:
    """Find the ArUco board a display shows and estimate ``T_cam_marker``.

    ``camera``: intrinsics and distortion for the pose; ``dictionary``: the
    dictionary used when ``detect`` gets no model (and the default for
    :meth:`detect_markers`); models carry their own dictionary. ``gamma``:
    the encoding gamma of the 8-bit images (2.2 for ordinary cameras and the
    synthetic camera's default, 1.0 for linear output).
    ``adaptive_window_px``: OpenCV's adaptive-threshold window sizes (odd);
    one window halves the time of the usual three and, on the linearised
    image, loses nothing measurable down to the smallest markers found.
    ``small_marker_max_side_px``: rejected quads up to this size go through
    the small-marker decoder (0 switches it off).
    ``predicted_tracking``: while tracking, decode the last board where
    the last pose projects it before any contour search (see :meth:`detect`).
    ``upscale_fallback``: the ×2 pass (module docstring, step 3) when the
    native pass finds no marker of the models; a frame without markers then
    costs about 2.5 times as much (640×480: ~8 ms instead of ~3 ms).
    ``max_reprojection_error_px``: RMS above which a pose is refused (markers
    that do not fit are dropped first). ``prior_max_age_s``: how long the
    detector's own last pose serves as the prior for the flip decision.
    ``ambiguity_ratio``, ``ambiguity_abs_px``: the two IPPE solutions count
    as ambiguous when the worse one's RMS error is below this multiple of the
    better one's, or below the absolute bound; then the prior decides. (A
    wrong first choice is kept by continuity: with one small marker seen
    nearly head-on the two are not told apart by any single frame.)
    """

    def __init__(
        self,
        camera: CameraModel,
        dictionary: str = "DICT_4X4_50",
        *,
        gamma: float = 2.2,
        adaptive_window_px: tuple[int, ...] = (7,),
        min_side_px: float = 8.0,
        small_marker_max_side_px: float = 40.0,
        max_reprojection_error_px: float = 2.5,
        ambiguity_ratio: float = 2.0,
        ambiguity_abs_px: float = 0.5,
        prior_max_age_s: float = 1.0,
        track_max_age_s: float = 0.5,
        guided_decoding: bool = True,
        upscale_fallback: bool = True,
        predicted_tracking: bool = True,
    ) -> None:
        _dictionary(dictionary)
        if not 0.2 <= gamma <= 5.0:
            raise ValueError(f"gamma must be in [0.2, 5], got {gamma}")
        if not adaptive_window_px or any(w < 3 or w % 2 == 0 for w in adaptive_window_px):
            raise ValueError(f"adaptive_window_px must be odd sizes >= 3, got {adaptive_window_px}")
        self.camera = camera
        self.dictionary = dictionary
        self.gamma = float(gamma)
        self.small_marker_max_side_px = float(small_marker_max_side_px)
        self.max_reprojection_error_px = float(max_reprojection_error_px)
        self.ambiguity_ratio = float(ambiguity_ratio)
        self.ambiguity_abs_px = float(ambiguity_abs_px)
        self.prior_max_age_s = float(prior_max_age_s)
        self._params = _detector_parameters(
            tuple(adaptive_window_px), min_side_px, max(camera.width_px, camera.height_px)
        )
        self._detectors: dict[str, cv2.aruco.ArucoDetector] = {}
        self._roi_detectors: dict[str, cv2.aruco.ArucoDetector] = {}
        self._roi_params = _detector_parameters(
            tuple(adaptive_window_px), min_side_px, max(camera.width_px, camera.height_px)
        )
        self._min_side_px = float(min_side_px)
        self.upscale_fallback = bool(upscale_fallback)
        self._up_detectors: dict[str, cv2.aruco.ArucoDetector] = {}
        self._up_params = _detector_parameters(
            tuple(adaptive_window_px), min_side_px, max(camera.width_px, camera.height_px)
        )
        self.guided_decoding = bool(guided_decoding)

        self.track_max_age_s = float(track_max_age_s)
        self._last_bbox: tuple[float, float, float, float] | None = None
        self._lut = np.round(255.0 * (np.arange(256) / 255.0) ** self.gamma).astype(np.uint8)
        self._lut_f32 = self._lut.astype(np.float32)
        self._last_T: np.ndarray | None = None
        self._last_t: float | None = None
        self._last_config: int | None = None
        self.predicted_tracking = bool(predicted_tracking)
        #: Counters for diagnostics (refinements that fell back to the detector's corners).
        self.stats: dict[str, int] = {}

    def reset(self) -> None:
        """Forget the last pose (the flip prior) and the tracking window."""
        self._last_T = None
        self._last_t = None
        self._last_bbox = None
        self._last_config = None

    # ------------------------------------------------------------ markers

    def _cv_detector(self, dictionary: str) -> cv2.aruco.ArucoDetector:
        det = self._detectors.get(dictionary)
        if det is None:
            det = cv2.aruco.ArucoDetector(_dictionary(dictionary), self._params)
            self._detectors[dictionary] = det
        return det

    def _roi_detector(self, dictionary: str, roi_max_px: int) -> cv2.aruco.ArucoDetector:
        """A detector for a tracking window: the perimeter limits are rates of the window size."""
        det = self._roi_detectors.get(dictionary)
        if det is None:
            det = cv2.aruco.ArucoDetector(_dictionary(dictionary), self._params)
            self._roi_detectors[dictionary] = det
        p = self._roi_params
        p.minMarkerPerimeterRate = min(0.9, 4.0 * self._min_side_px / max(1, roi_max_px))
        det.setDetectorParameters(p)
        return det

    def _up_detector(self, dictionary: str, image_max_px: int) -> cv2.aruco.ArucoDetector:
        """A detector for the ×2 pass: only markers up to the small decoder's size."""
        det = self._up_detectors.get(dictionary)
        if det is None:
            det = cv2.aruco.ArucoDetector(_dictionary(dictionary), self._params)
            self._up_detectors[dictionary] = det
        p = self._up_params
        p.minMarkerPerimeterRate = min(0.9, 4.0 * 2.0 * self._min_side_px / max(1, image_max_px))
        p.maxMarkerPerimeterRate = min(
            4.0,
            4.0
            * 2.0
            * max(self.small_marker_max_side_px, 2 * self._min_side_px)
            / max(1, image_max_px),
        )
        det.setDetectorParameters(p)
        return det

    def _gray(self, image: np.ndarray) -> np.ndarray:
        """The validated 8-bit gray frame (gamma-encoded, as the camera gives it)."""
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            raise ValueError(
                f"image: expected a uint8 array, got {getattr(image, 'dtype', type(image))}"
            )
        if image.ndim == 3 and image.shape[2] == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if image.ndim != 2:
            raise ValueError(f"image: expected (H, W) or (H, W, 3), got shape {image.shape}")
        if image.shape != (self.camera.height_px, self.camera.width_px):
            raise ValueError(
                f"image shape {image.shape} does not match the camera "
                f"({self.camera.height_px}, {self.camera.width_px})"
            )
        return image

    def _linearise(self, gray: np.ndarray) -> np.ndarray:
        """8-bit linear light (module docstring, step 1) of a frame or a window of it."""
        return cv2.LUT(gray, self._lut) if self.gamma != 1.0 else gray

    def _linear_crop(
        self, gray: np.ndarray, x_min: float, y_min: float, x_max: float, y_max: float
    ) -> tuple[np.ndarray, int, int]:
        """float32 linear light of the pixels a bilinear sample in the box can touch.

        Returns (crop, x0, y0), the crop's top-left pixel in the frame. A box
        that is not finite (a degenerate quad) gets the whole frame.
        """
        h, w = gray.shape
        # cv2.LUT with the float32 table: the same values as indexing the
        # table with the pixels, several times faster.
        if not all(map(math.isfinite, (x_min, y_min, x_max, y_max))):
            return cv2.LUT(gray, self._lut_f32), 0, 0
        x0 = min(max(math.floor(x_min), 0), w - 1)
        y0 = min(max(math.floor(y_min), 0), h - 1)
        x1 = min(max(math.floor(x_max) + 2, x0 + 1), w)
        y1 = min(max(math.floor(y_max) + 2, y0 + 1), h)
        return cv2.LUT(gray[y0:y1, x0:x1], self._lut_f32), x0, y0

    def _sample_linear(
        self,
        gray: np.ndarray,
        x: np.ndarray,
        y: np.ndarray,
        crop: tuple[np.ndarray, int, int] | None = None,
    ) -> np.ndarray:
        """Bilinear samples of the linear image at pixel coordinates x, y (any equal shapes).

        Only the pixels under the samples are linearised (to float32): the
        sampled area is a small part of the frame. ``crop``: a
        :meth:`_linear_crop` known to contain every sample.
        """
        if crop is None:
            crop = self._linear_crop(
                gray, float(x.min()), float(y.min()), float(x.max()), float(y.max())
            )
        img, x0, y0 = crop
        shape = x.shape
        return cv2.remap(
            img,
            np.ascontiguousarray((x - x0).reshape(-1, shape[-1]), dtype=np.float32),
            np.ascontiguousarray((y - y0).reshape(-1, shape[-1]), dtype=np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).reshape(shape)

    def detect_markers(
        self, image: np.ndarray, dictionary: str | None = None
    ) -> list[MarkerObservation]:
        """All markers of one dictionary in a uint8 image (gray or BGR)."""
        gray = self._gray(image)
        return self._detect_markers_gray(gray, dictionary or self.dictionary)

    def _detect_markers_gray(
        self,
        gray: np.ndarray,
        dictionary: str,
        roi: tuple[int, int, int, int] | None = None,
        wanted: set[int] | None = None,
    ) -> list[MarkerObservation]:
        """Markers in the linearised image, or only inside roi = (x0, y0, x1, y1).

        With ``wanted`` (the ids of the models), the small-marker decoder only
        runs when OpenCV decoded none of them: otherwise guided decoding, from
        the board pose, finds the rest for less.
        """
        x0, y0 = 0, 0
        if roi is None:
            window = self._linearise(gray)
        else:
            x0, y0, x1, y1 = roi
            window = self._linearise(np.ascontiguousarray(gray[y0:y1, x0:x1]))
        out = self._candidates(gray, window, (x0, y0), dictionary, wanted, upscaled=False)
        if self.upscale_fallback and not any(wanted is None or m.marker_id in wanted for m in out):
            # Nothing of ours: OpenCV's contour stage loses many markers under
            # ~16 px (2.7 px per cell), at twice the size it finds their quads.
            out = self._candidates(gray, window, (x0, y0), dictionary, wanted, upscaled=True)
        # One observation per id: keep the largest (a duplicate is a reflection or noise).
        best: dict[int, MarkerObservation] = {}
        for m in out:
            if m.marker_id not in best or m.side_px > best[m.marker_id].side_px:
                best[m.marker_id] = m
        cells = _dictionary(dictionary).markerSize + 2
        return self._refine_edges(gray, list(best.values()), cells)

    def _candidates(
        self,
        gray: np.ndarray,
        window: np.ndarray,
        origin: tuple[int, int],
        dictionary: str,
        wanted: set[int] | None,
        *,
        upscaled: bool,
    ) -> list[MarkerObservation]:
        """OpenCV's markers plus the small-marker decoder's, corners in ``gray`` pixels.

        ``window``: the linearised frame, or the part of it with its top-left
        pixel at ``origin`` (x0, y0) of the frame. ``upscaled``: OpenCV
        searches the window resized ×2 (bilinear); its corners and rejected
        quads are mapped back with the pixel-centre convention
        x = (x_up + 0.5) / 2 - 0.5, and the small markers are decoded in the
        original image.
        """
        x0, y0 = origin
        whole = window.shape == gray.shape
        src = window
        if upscaled:
            src = cv2.resize(src, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_LINEAR)
            det = self._up_detector(dictionary, max(src.shape))
        elif whole:
            det = self._cv_detector(dictionary)
        else:
            det = self._roi_detector(dictionary, max(src.shape))
        corners, ids, rejected = det.detectMarkers(src)
        if upscaled:
            scale = 0.5
            shift = np.array([x0 + 0.25 - 0.5, y0 + 0.25 - 0.5], dtype=np.float64)
        else:
            scale = 1.0
            shift = np.array([x0, y0], dtype=np.float64)
        out: list[MarkerObservation] = []
        if ids is not None and len(ids):
            for c, i in zip(corners, np.asarray(ids).ravel(), strict=True):
                xy = c.reshape(4, 2).astype(np.float64) * scale + shift
                out.append(MarkerObservation(int(i), xy, "opencv", upscaled))
        if rejected is not None and len(rejected):
            rejected = np.asarray(rejected, dtype=np.float64).reshape(-1, 4, 2) * scale + shift
        run_small = wanted is None or not any(m.marker_id in wanted for m in out)
        if (
            run_small
            and self.small_marker_max_side_px > 0
            and rejected is not None
            and len(rejected)
        ):
            rej = rejected
            if out:
                # Quads inside a decoded marker are its own cells: not candidates.
                centres = rej.mean(axis=1)
                inside = np.zeros(len(rej), bool)
                for m in out:
                    lo, hi = m.corners_px.min(axis=0), m.corners_px.max(axis=0)
                    inside |= np.all((centres >= lo) & (centres <= hi), axis=1)
                rej = rej[~inside]
            if len(rej):
                small = self._decode_small(gray, rej, dictionary)
                if upscaled:
                    small = [
                        MarkerObservation(m.marker_id, m.corners_px, m.decoder, True) for m in small
                    ]
                out.extend(small)
        return out

    def _decode_small(self, gray: np.ndarray, rejected, dictionary: str) -> list[MarkerObservation]:
        """Decode rejected quads with a few pixels per cell (see module docstring).

        Stage 1 keeps quads that look like a dark-bordered square on white at
        their contour corners; stage 2 refines their corners from the edges
        (contour corners are off by up to a pixel, a third of a cell here),
        samples again and requires every check and an exact code.
        """
        codes, table = _code_table(dictionary)
        cells = codes.shape[1] + 2
        q = np.asarray(rejected, dtype=np.float64).reshape(-1, 4, 2)
        side = np.linalg.norm(q - q[:, _NEXT], axis=2)
        keep = (side.max(axis=1) <= self.small_marker_max_side_px) & (
            side.min(axis=1) >= 0.5 * cells
        )
        q = q[keep]
        if not len(q):
            return []
        # Clockwise in the image (y down): the positive-area orientation.
        d1, d2, d3 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0], q[:, 3] - q[:, 0]
        area2 = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) + (
            d2[:, 0] * d3[:, 1] - d2[:, 1] * d3[:, 0]
        )
        flip = area2 < 0
        q[flip] = q[flip][:, [0, 3, 2, 1]]
        grid, quiet = self._sample_cells(gray, q, cells)
        border_mask = _border_mask(cells)
        black = np.median(grid[:, border_mask], axis=1)
        white = np.median(quiet, axis=1)
        thr = 0.5 * (black + white)
        plausible = (
            (white - black >= 12.0)
            & (np.mean(grid[:, border_mask] < thr[:, None], axis=1) >= 0.8)
            & (np.mean(quiet > thr[:, None], axis=1) >= 0.7)
        )
        q = q[plausible]
        if not len(q):
            return []
        cand = [MarkerObservation(-1, c, "small") for c in q]
        q = np.stack([m.corners_px for m in self._refine_edges(gray, cand, cells)])
        grid, quiet = self._sample_cells(gray, q, cells)
        border = grid[:, border_mask]
        black = np.median(border, axis=1)
        white = np.median(quiet, axis=1)
        thr = 0.5 * (black + white)
        inner = grid[:, 1:-1, 1:-1]
        margin = np.min(np.abs(inner - thr[:, None, None]), axis=(1, 2))
        ok = (
            (white - black >= 12.0)  # linear levels: no contrast, no marker
            & (border.max(axis=1) < thr)
            # The quiet-zone ring is white (a few samples may touch a neighbour).
            & (np.mean(quiet <= thr[:, None], axis=1) <= 0.15)
            # Every bit clearly on one side: a cell near the threshold is a
            # guess, and guesses make false markers.
            & (margin >= 0.1 * (white - black))
        )
        out = []
        for i in np.flatnonzero(ok):
            key = np.ascontiguousarray((inner[i] > thr[i]).astype(np.uint8)).tobytes()
            hit = table.get(key)
            if hit is None:
                continue
            marker_id, k = hit
            out.append(MarkerObservation(marker_id, np.roll(q[i], k, axis=0), "small"))
        return out

    def _sample_cells(
        self, gray: np.ndarray, q: np.ndarray, cells: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre samples (n, cells, cells) and the quiet-zone ring (n, k) of quads q."""
        x, y = _square_to_quads(q, _cell_points(cells))  # (n, k) each
        vals = self._sample_linear(gray, x, y)
        n_c = cells * cells
        return vals[:, :n_c].reshape(-1, cells, cells), vals[:, n_c:]

    def _refine_edges(
        self,
        gray: np.ndarray,
        markers: list[MarkerObservation],
        cells: int,
        *,
        keep_unrefined: bool = True,
    ) -> list[MarkerObservation]:
        """Corners from sub-pixel edge lines: unbiased where corner detectors are not.

        Along each side, profiles across the black border / white quiet zone
        edge give the half-way crossing in linear light (symmetric blur
        leaves it in place); the points are undistorted, a line is fitted per
        side, and adjacent lines intersect at the corners, which are
        distorted back. A marker whose edges do not all fit keeps its corners
        (or, without ``keep_unrefined``, is dropped).
        (Written for few array operations: the arrays are small — usually one
        marker, 4 x 9 profiles of 15 samples — and numpy's per-call cost
        dominates. Corner and profile points are (x, y) pairs; the samples'
        coordinates are x and y rows with the 15 samples last, numpy's inner loop.)
        """
        if not markers:
            return markers
        cam = self.camera
        f, t = _EDGE_ALONG, _EDGE_ACROSS
        n_along, n_across = f.size, t.size
        M = len(markers)
        c = (
            markers[0].corners_px[None] if M == 1 else np.stack([m.corners_px for m in markers])
        )  # (M, 4, 2)
        d = c[:, _NEXT_IDX] - c
        length = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)  # (M, 4)
        # Outward normal for clockwise corners, (x, y) = (dy, -dx) / length: (M, 4, 1, 2).
        nrm = d[..., ::-1] / length[..., None]
        nrm[..., 1] *= -1.0
        nrm = nrm[:, :, None, :]
        # px each side of the edge: inside the border cell and the quiet zone
        reach = np.minimum(np.maximum(0.5 * length / cells, 1.2), 3.0)  # (M, 4)
        base = c[:, :, None, :] + f[:, None] * d[:, :, None, :]  # (M, 4, A, 2)
        s_steps = t * reach[..., None]  # (M, 4, X)
        # Steps across the edge as x and y rows (M, 4, 1, 2, X): the sample
        # arrays below then have the 15 samples as their last axis (numpy's
        # inner loop), not the (x, y) pair.
        s_xy = nrm[..., None] * s_steps[:, :, None, None, :]
        step = (t[1] - t[0]) * reach[..., None]  # (M, 4, 1)
        offset = np.zeros((M, 4, n_along))
        good = np.ones((M, 4, n_along), bool)
        rows, srows = _profile_rows(M)
        s_flat = s_steps.ravel()
        # Each step moves a profile by at most one reach and a profile spans one
        # reach each side: one crop holds every sample of the three steps.
        grow = 4.0 * float(reach.max()) + 1.0
        (lo_x, lo_y), (hi_x, hi_y) = c.min(axis=(0, 1)).tolist(), c.max(axis=(0, 1)).tolist()
        img, x0, y0 = self._linear_crop(gray, lo_x - grow, lo_y - grow, hi_x + grow, hi_y + grow)
        origin = np.array([[x0], [y0]], dtype=np.float64)
        for it in range(3):
            # The profile centres: on the side's line, moved by the offsets so far
            # (none in the first step).
            centres = base if it == 0 else base + offset[..., None] * nrm
            xy = (centres[..., None] + s_xy - origin).astype(np.float32).reshape(-1, 2, n_across)
            prof = cv2.remap(
                img, xy[:, 0], xy[:, 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            ).reshape(M, 4, n_along, n_across)
            lo = prof[..., 0] + prof[..., 1]
            hi = prof[..., -2] + prof[..., -1]
            mid = 0.25 * (lo + hi)
            above = prof > mid[..., None]
            # The first sample above the midpoint, from inside (dark) outwards
            # (k > 0 whenever the first sample is below and the last above).
            k = above.argmax(axis=-1)
            valid = (hi - lo > 16.0) & (above[..., -1] > above[..., 0])
            kf = np.maximum(k, 1).ravel()
            flat = prof.ravel()
            i1 = rows + kf
            p0 = flat[i1 - 1].reshape(k.shape)
            p1 = flat[i1].reshape(k.shape)
            frac = np.where(p1 > p0, (mid - p0) / np.maximum(p1 - p0, 1e-6), 0.5)
            s_cross = s_flat[srows + kf].reshape(k.shape) + frac * step
            offset += np.where(valid, s_cross, 0.0)
            good &= valid
        edge_pts = base + offset[..., None] * nrm
        und = cv2.undistortPoints(
            edge_pts.reshape(-1, 1, 2), cam.K, cam.dist, criteria=_UNDISTORT_CRITERIA
        ).reshape(M, 4, n_along, 2)
        # x and y as the rows of one C-ordered array (2, M, 4, A): every sum
        # below runs over a contiguous last axis, as with separate arrays.
        u = np.array(und.reshape(-1, 2).T, dtype=np.float64, order="C").reshape(2, M, 4, n_along)
        # Total-least-squares line per side, in closed form, for all sides at once.
        w = good.astype(np.float64)
        nw = np.maximum(w.sum(axis=-1), 1.0)
        m_xy = (u * w).sum(axis=-1) / nw  # (2, M, 4)
        mx, my = m_xy
        du = u - m_xy[..., None]
        w_du = w * du
        sxx, syy = (w_du * du).sum(axis=-1)
        sxy = (w_du[0] * du[1]).sum(axis=-1)
        theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # direction of the line
        nx, ny = -np.sin(theta), np.cos(theta)
        rho = nx * mx + ny * my
        # Corner j joins side j-1 and side j: solve the two line equations.
        nx0, ny0, r0 = np.stack([nx, ny, rho])[:, :, _PREV_IDX]
        det = nx0 * ny - ny0 * nx
        safe = np.abs(det) > 1e-9
        det = np.where(safe, det, 1.0)
        cx = (r0 * ny - ny0 * rho) / det
        cy = (nx0 * rho - r0 * nx) / det
        ok_lines = safe.all(axis=1) & (good.sum(axis=-1) >= 4).all(axis=1)
        # Back to distorted pixels (the corners are rays with z = 1: what
        # CameraModel.project_points computes, without its checks).
        xy_d = cam.distort_normalized(
            np.column_stack(
                [
                    np.where(ok_lines[:, None], cx, 0.0).ravel(),
                    np.where(ok_lines[:, None], cy, 0.0).ravel(),
                ]
            )
        )
        refined = np.column_stack(
            [
                cam.fx * xy_d[:, 0] + cam.K[0, 1] * xy_d[:, 1] + cam.cx,
                cam.fy * xy_d[:, 1] + cam.cy,
            ]
        ).reshape(M, 4, 2)
        e = refined - c
        moved = np.sqrt(e[..., 0] ** 2 + e[..., 1] ** 2).max(axis=1)
        # Lines that disagree with the detector by much: keep its corners.
        # (sum / 4: the mean, as ndarray.mean computes it)
        ok = ok_lines & (moved <= np.maximum(1.5, 0.1 * (length.sum(axis=1) / 4)))
        n_bad = int(M - ok.sum())
        if n_bad:
            self.stats["refine_fallback"] = self.stats.get("refine_fallback", 0) + n_bad
        return [
            MarkerObservation(m.marker_id, refined[i], m.decoder, m.upscaled) if ok[i] else m
            for i, m in enumerate(markers)
            if ok[i] or keep_unrefined
        ]

    # ------------------------------------------------------------ board pose

    def detect(
        self,
        image: np.ndarray,
        models: Mapping[int, ArucoBoardModel],
        t_capture_s: float,
        *,
        prior_T_cam_marker: np.ndarray | None = None,
        track: bool = True,
    ) -> Detection | None:
        """The board pose, or None when no marker of any given model is seen.

        With ``track`` (and a detection at most ``track_max_age_s`` old),
        first the last detection's board is decoded where the last pose puts
        its markers (``predicted_tracking``; no contour search, each marker
        refined from its edges and decoded exactly; ``extra["tracked"]`` is
        "predicted"; other configs are then not looked for), then a window
        around the last detection is searched (``extra["tracked"]`` True;
        configs whose markers lie outside the window are then not seen,
        ``other_configs`` only covers the window). A window that yields no
        pose falls back to the whole frame.

        ``models``: config id -> board model. The config is the one whose ids
        were seen most (id banks make this unambiguous); ``extra`` names other
        configs whose ids were also seen (``other_configs``: id -> count),
        unknown ids (``unknown_ids``), and whether the planar ambiguity was
        resolved by the prior (``flip_resolved_by``). When two configs tie
        (they share ids: no id banks), ``config_id`` is None and the pose is
        computed with the lowest config id's model: the caller must pair the
        frame with a model by its timeline. A pose whose RMS reprojection
        error stays above ``max_reprojection_error_px`` is no detection.
        """
        if not models:
            return None
        gray = self._gray(image)
        by_dict: dict[str, list[int]] = {}
        for cid, m in models.items():
            if not isinstance(m, ArucoBoardModel):
                raise ValueError(f"models[{cid}] is a {type(m).__name__}, not an ArucoBoardModel")
            by_dict.setdefault(m.dictionary, []).append(cid)
        prior = prior_T_cam_marker
        fresh = self._last_t is not None and 0.0 <= t_capture_s - self._last_t
        if prior is None and self._last_T is not None and fresh:
            if t_capture_s - self._last_t <= self.prior_max_age_s:
                prior = self._last_T
        det = None
        roi = None
        if track and self._last_bbox is not None and fresh:
            if t_capture_s - self._last_t <= self.track_max_age_s:
                roi = self._tracking_window(self._last_bbox)
        if roi is not None and self.predicted_tracking and self._last_config in models:
            det = self._detect_predicted(
                gray, models[self._last_config], self._last_config, prior, t_capture_s
            )
            if det is not None:
                det.extra["tracked"] = "predicted"
        if det is None and roi is not None:
            det = self._detect_in(gray, models, by_dict, roi, prior, t_capture_s)
            if det is not None:
                det.extra["tracked"] = True
        if det is None:
            det = self._detect_in(gray, models, by_dict, None, prior, t_capture_s)
        if det is not None:
            self._last_T = det.T_cam_marker
            self._last_t = t_capture_s
            self._last_config = det.config_id
            pts = det.image_points_px
            (bx0, by0), (bx1, by1) = pts.min(axis=0).tolist(), pts.max(axis=0).tolist()
            self._last_bbox = (bx0, by0, bx1, by1)
        else:
            self._last_bbox = None
            self._last_config = None
        return det

    def _detect_predicted(
        self,
        gray: np.ndarray,
        model: ArucoBoardModel,
        config_id: int,
        prior: np.ndarray | None,
        t_capture_s: float,
    ) -> Detection | None:
        """The last frame's board decoded where its pose puts the markers now.

        No contour search: each marker is refined from its edges near the
        projected quad and must decode exactly (see :meth:`_decode_guided`).
        Needs two markers (one for a single-marker board); otherwise None and
        the caller searches the tracking window.
        """
        T = self._last_T
        rvec, _ = cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))
        tvec = np.ascontiguousarray(T[:3, 3]).reshape(3, 1)
        found = self._decode_guided(gray, model, [], rvec, tvec, decoder="predicted")
        if len(found) < min(2, len(model.ids)):
            return None
        return self._board_pose(gray, model, found, prior, t_capture_s, config_id, {})

    def _tracking_window(
        self, bbox: tuple[float, float, float, float]
    ) -> tuple[int, int, int, int]:
        """The last detection's box grown by 60 % of its size (at least 32 px) on each side."""
        x0, y0, x1, y1 = bbox
        m = max(32.0, 0.6 * max(x1 - x0, y1 - y0))
        w, h = self.camera.width_px, self.camera.height_px
        return (
            max(0, int(x0 - m)),
            max(0, int(y0 - m)),
            min(w, int(x1 + m) + 1),
            min(h, int(y1 + m) + 1),
        )

    def _detect_in(
        self,
        gray: np.ndarray,
        models: Mapping[int, ArucoBoardModel],
        by_dict: dict[str, list[int]],
        roi: tuple[int, int, int, int] | None,
        prior: np.ndarray | None,
        t_capture_s: float,
    ) -> Detection | None:
        counts: dict[int, list[MarkerObservation]] = {}
        unknown: list[int] = []
        for dictionary, cids in by_dict.items():
            wanted = {i for c in cids for i in models[c].corners_marker_m}
            markers = self._detect_markers_gray(gray, dictionary, roi, wanted)
            for obs in markers:
                owners = [c for c in cids if obs.marker_id in models[c].corners_marker_m]
                if not owners:
                    unknown.append(obs.marker_id)
                for c in owners:
                    counts.setdefault(c, []).append(obs)
        if not counts:
            return None
        ranked = sorted(counts, key=lambda c: (-len(counts[c]), c))
        best = ranked[0]
        tied = [c for c in ranked if len(counts[c]) == len(counts[best])]
        config_id: int | None = best if len(tied) == 1 else None
        extra: dict = {}
        others = {c: len(counts[c]) for c in ranked if c != best}
        if others:
            extra["other_configs"] = others
        if len(tied) > 1:
            extra["tied_configs"] = tied
        if unknown:
            extra["unknown_ids"] = sorted(set(unknown))
        return self._board_pose(
            gray, models[best], counts[best], prior, t_capture_s, config_id, extra
        )

    def _board_pose(
        self,
        gray: np.ndarray,
        model: ArucoBoardModel,
        observations: list[MarkerObservation],
        prior: np.ndarray | None,
        t_capture_s: float,
        config_id: int | None,
        extra: dict,
    ) -> Detection | None:
        obs = list(observations)
        K, dist = self.camera.K, self.camera.dist
        guided_done = not self.guided_decoding
        while obs:
            obj = np.vstack([model.corners_marker_m[o.marker_id] for o in obs])
            img = np.vstack([o.corners_px for o in obs])
            sols = self._ippe(obj, img)
            if not sols:
                return None
            chosen, alt, ambiguous, resolved_by = self._choose(sols, prior)
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, chosen[0].copy(), chosen[1].copy())
            proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
            e = proj.reshape(-1, 2) - img
            res = np.sqrt((e * e).sum(axis=1))  # np.linalg.norm(e, axis=1)
            rms = math.sqrt(float((res**2).sum()) / res.size)
            if rms <= self.max_reprojection_error_px:
                if guided_done:
                    break
                guided_done = True
                found = self._decode_guided(gray, model, obs, rvec, tvec)
                if not found and alt is not None and ambiguous:
                    # Few markers and the other planar solution: if the board's
                    # other markers are where *it* puts them, it was the right one.
                    found = self._decode_guided(gray, model, obs, alt[0], alt[1])
                if not found:
                    break
                obs.extend(found)  # solve again with the recovered markers
                continue
            if len(obs) == 1:
                return None
            # Drop the marker that fits worst (a misread id or a bad corner) and retry.
            per_marker = res.reshape(len(obs), 4).max(axis=1)
            obs.pop(int(np.argmax(per_marker)))
        else:
            return None
        R, _ = cv2.Rodrigues(rvec)
        T = make_T(R, tvec.ravel())
        T_alt = None
        if alt is not None:
            T_alt = make_T(alt[3], alt[1].ravel())
        side_px = _mean_of_floats([o.side_px for o in obs])
        quality = (1.0 / (1.0 + rms)) * min(1.0, side_px / 20.0) * (0.5 if ambiguous else 1.0)
        extra = dict(extra)
        extra["ambiguous"] = ambiguous
        extra["mean_side_px"] = side_px
        extra["decoders"] = {o.marker_id: o.decoder for o in obs}
        extra["upscaled"] = any(o.upscaled for o in obs)
        if alt is not None:
            extra["alt_reprojection_error_px"] = float(alt[2])
        if resolved_by:
            extra["flip_resolved_by"] = resolved_by
        return Detection(
            t_capture_s=float(t_capture_s),
            family="aruco_board",
            T_cam_marker=T,
            config_id=config_id,
            yaw_observable=True,
            quality=float(quality),
            reprojection_error_px=rms,
            markers_used=tuple(sorted(o.marker_id for o in obs)),
            image_points_px=img,
            T_cam_marker_alt=T_alt,
            extra=extra,
        )

    def _decode_guided(
        self,
        gray: np.ndarray,
        model: ArucoBoardModel,
        obs: list[MarkerObservation],
        rvec: np.ndarray,
        tvec: np.ndarray,
        *,
        decoder: str = "guided",
    ) -> list[MarkerObservation]:
        """The board's other markers, looked for where the pose puts them.

        Each missing marker's quad is projected, its corners refined from the
        edges, and its cells sampled; it counts only if every cell is clearly
        black or white and the bits are exactly that id's, in that
        orientation. No contour is needed, so markers the detector missed
        (blur, noise, a few pixels per cell) come back. ``decoder``
        "predicted" (the pose is the last frame's, not this one's): a marker
        whose edges do not refine — it moved more than the refinement's
        tolerance — is dropped instead of kept at its projected corners.
        """
        seen = {o.marker_id for o in obs}
        missing = [m for m in model.ids if m not in seen]
        if not missing:
            return []
        codes, _ = _code_table(model.dictionary)
        cells = codes.shape[1] + 2
        obj = np.vstack([model.corners_marker_m[m] for m in missing])
        proj, _ = cv2.projectPoints(obj, rvec, tvec, self.camera.K, self.camera.dist)
        q = proj.reshape(-1, 4, 2).astype(np.float64)
        h, w = gray.shape
        e = q - q[:, _NEXT]
        side = np.sqrt(e[..., 0] * e[..., 0] + e[..., 1] * e[..., 1])  # (n, 4)
        q_lo, q_hi = q.min(axis=1), q.max(axis=1)  # (n, 2)
        inside = (
            (q_lo >= 3).all(axis=1)
            & (q_hi <= (w - 4, h - 4)).all(axis=1)
            & (side.min(axis=1) >= 0.5 * cells)
        )
        if not inside.any():
            return []
        ids = [m for m, ok in zip(missing, inside, strict=True) if ok]
        cand = [MarkerObservation(m, c, decoder) for m, c in zip(ids, q[inside], strict=True)]
        refined = self._refine_edges(gray, cand, cells, keep_unrefined=decoder != "predicted")
        if not refined:
            return []
        qr = np.stack([m.corners_px for m in refined])
        grid, quiet = self._sample_cells(gray, qr, cells)
        border_mask = _border_mask(cells)
        border = grid[:, border_mask]
        black = _median_rows(border)
        white = _median_rows(quiet)
        thr = 0.5 * (black + white)
        inner = grid[:, 1:-1, 1:-1]
        margin = np.abs(inner - thr[:, None, None]).min(axis=(1, 2))
        ok = (
            (white - black >= 12.0)
            & (border.max(axis=1) < thr)
            & ((quiet <= thr[:, None]).sum(axis=1) / quiet.shape[1] <= 0.15)
            & (margin >= 0.1 * (white - black))
        )
        out = []
        for i in np.flatnonzero(ok):
            bits = (inner[i] > thr[i]).astype(np.uint8)
            if np.array_equal(bits, codes[refined[i].marker_id]):
                out.append(refined[i])
        return out

    def _ippe(
        self, obj: np.ndarray, img: np.ndarray
    ) -> list[tuple[np.ndarray, np.ndarray, float, np.ndarray]]:
        """Both IPPE solutions (rvec, tvec, rms, R), in front of the screen, best first.

        R is rvec's rotation matrix (computed here anyway; callers reuse it).
        """
        try:
            n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
                obj, img, self.camera.K, self.camera.dist, flags=cv2.SOLVEPNP_IPPE
            )
        except cv2.error:
            return []
        sols = []
        errs = np.ravel(errs).tolist()
        for i in range(int(n)):
            rvec = np.asarray(rvecs[i], dtype=np.float64).reshape(3, 1)
            tvec = np.asarray(tvecs[i], dtype=np.float64).reshape(3, 1)
            R, _ = cv2.Rodrigues(rvec)
            # The camera must be on the viewing side (marker z points into the screen).
            eye_z = float(-(R.T @ tvec)[2, 0])
            if tvec[2, 0] <= 0 or eye_z >= 0:
                continue
            sols.append((rvec, tvec, float(errs[i]), R))
        sols.sort(key=lambda s: s[2])
        return sols

    def _choose(self, sols, prior: np.ndarray | None):
        """Pick one IPPE solution: (chosen, other, ambiguous, resolved_by)."""
        best = sols[0]
        alt = sols[1] if len(sols) > 1 else None
        if alt is None:
            return best, None, False, None
        # Both fit: within a factor of the better one, or within corner noise outright
        # (a single marker's two residual dof make tiny errors whose ratio means nothing).
        ambiguous = alt[2] <= max(self.ambiguity_ratio * best[2], self.ambiguity_abs_px)
        if not ambiguous or prior is None:
            return best, alt, ambiguous, None
        R_prior = np.asarray(prior, dtype=np.float64)[:3, :3]

        def angle(s) -> float:
            return rotation_angle_rad(R_prior, s[3])

        chosen, other = (alt, best) if angle(alt) < angle(best) else (best, alt)
        return chosen, other, True, "prior"


def _mean_of_floats(values: list[float]) -> float:
    """``float(np.mean(values))`` for a short list, without building an array.

    numpy adds fewer than 8 values one after the other (its pairwise sum
    starts at 8), so a plain loop gives the same value; longer lists go to numpy.
    """
    if len(values) >= 8:
        return float(np.mean(values))
    total = values[0]
    for v in values[1:]:
        total += v
    return total / len(values)


def _median_rows(a: np.ndarray) -> np.ndarray:
    """np.median(a, axis=1) of a finite 2-D array, without its per-call overhead.

    Same values: the middle element, or the mean of the two middle ones
    computed as np.median does ((a + b) / 2 in a's dtype).
    """
    n = a.shape[1]
    s = np.sort(a, axis=1)
    if n % 2:
        return s[:, n // 2]
    return (s[:, n // 2 - 1] + s[:, n // 2]) / 2


def _square_to_quads(quads: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map unit-square points uv (k, 2) into each quad (n, 4, 2) by its homography: x, y (n, k).

    Corners (0,0), (1,0), (1,1), (0,1) go to quad corners 0..3 (Heckbert's
    closed form). One or two quads (the tracking case) get their
    coefficients in plain floats, more get them vectorised over the quads:
    the same operations either way, so the same values.
    """
    u, v = uv[:, 0], uv[:, 1]
    if len(quads) <= 2:
        xs, ys = [], []
        for (x0, y0), (x1, y1), (x2, y2), (x3, y3) in quads.tolist():
            dx1, dx2, dx3 = x1 - x2, x3 - x2, x0 - x1 + x2 - x3
            dy1, dy2, dy3 = y1 - y2, y3 - y2, y0 - y1 + y2 - y3
            den = dx1 * dy2 - dx2 * dy1
            if abs(den) < 1e-12:
                den = 1e-12
            g = (dx3 * dy2 - dx2 * dy3) / den
            h = (dx1 * dy3 - dx3 * dy1) / den
            w = g * u + h * v + 1.0
            xs.append((((x1 - x0 + g * x1) * u) + (x3 - x0 + h * x3) * v + x0) / w)
            ys.append((((y1 - y0 + g * y1) * u) + (y3 - y0 + h * y3) * v + y0) / w)
        if len(xs) == 1:
            return xs[0][None], ys[0][None]
        return np.stack(xs), np.stack(ys)
    x0, x1, x2, x3 = (quads[:, i, 0] for i in range(4))
    y0, y1, y2, y3 = (quads[:, i, 1] for i in range(4))
    dx1, dx2, dx3 = x1 - x2, x3 - x2, x0 - x1 + x2 - x3
    dy1, dy2, dy3 = y1 - y2, y3 - y2, y0 - y1 + y2 - y3
    den = dx1 * dy2 - dx2 * dy1
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    g = (dx3 * dy2 - dx2 * dy3) / den
    h = (dx1 * dy3 - dx3 * dy1) / den
    a, b, c = x1 - x0 + g * x1, x3 - x0 + h * x3, x0
    d, e, f = y1 - y0 + g * y1, y3 - y0 + h * y3, y0
    u = u[None, :]
    v = v[None, :]
    w = g[:, None] * u + h[:, None] * v + 1.0
    x = (a[:, None] * u + b[:, None] * v + c[:, None]) / w
    y = (d[:, None] * u + e[:, None] * v + f[:, None]) / w
    return x, y


def marker_side_px(detection: Detection) -> float | None:
    """Mean marker side in pixels of an ArUco detection (from its image points)."""
    pts = detection.image_points_px
    if pts is None or len(pts) < 4:
        return None
    quads = pts.reshape(-1, 4, 2)
    return float(np.mean(np.linalg.norm(quads - np.roll(quads, -1, axis=1), axis=2)))
