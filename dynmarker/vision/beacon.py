"""Find a temporally coded beacon (``markers.specs.Beacon``) by its blinking.

The station knows when the beacon lit up (its displayed-ack, in station time)
and so which state (dark / light) every camera row showed: a rolling shutter
exposes row ``r`` of a frame captured at ``t`` (mid-frame) around
``t + readout · ((r + 0.5) / h − 0.5)``, for up to ``exposure_max_s``. Rows
whose sensing window, widened by the timing uncertainty and one display
refresh, may straddle a chip boundary are not used (label 0).

Per frame, the last ``window_s`` of frames are aligned to the newest by a
global image shift (phase correlation between consecutive frames: at
altitude, the ground moves almost as one plane), and each pixel's temporal
sequence is fitted by ``a + b·τ + c·s`` (``s`` the expected state, ``τ`` the
time, which absorbs a slow drift such as a texture sliding by after an
imperfect alignment). A beacon pixel has a large, significant ``c`` (dark
when the code says dark) over at least ``min_frames_per_state`` frames of
each state; moving textured ground gives differences whose sign does not
follow the code. The pixels that pass must form one compact blob, found
again at the same (motion-compensated) place in consecutive frames.

No simulator import: the detector sees images, capture-time estimates and
the declared camera timing only.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from dynmarker.geometry.camera import CameraModel
from dynmarker.markers.beacon import chip_label


@dataclass(frozen=True)
class BeaconTiming:
    """What the station knows of when a row was exposed (declared values, not truth)."""

    readout_s: float = 0.018
    exposure_max_s: float = 0.012
    #: Capture-time and clock-sync uncertainty of the frame times against tb, s.
    timing_error_s: float = 0.020
    #: The display's refresh period: a flip comes up to one refresh after its boundary.
    refresh_s: float = 1.0 / 60.0


@dataclass(frozen=True)
class BeaconDetectorConfig:
    window_s: float = 1.0
    min_frames_per_state: int = 3
    #: |t| of the code coefficient; the null (textured ground) stays far below.
    min_t_stat: float = 8.0
    #: Smallest light-minus-dark difference, grey levels of the gain-normalised frame:
    #: a screen at 20 m gives 40-60 after smoothing, ground texture slid by a residual
    #: misalignment up to about 33.
    min_contrast: float = 38.0
    #: Largest blob as a fraction of the image (a bigger one is a global change).
    max_blob_fraction: float = 0.3
    #: The fix must be found again within this many px in consecutive frames.
    max_jump_px: float = 4.0
    #: Gaussian smoothing of every frame before alignment and statistics, px.
    blur_sigma_px: float = 1.2
    #: Phase correlation: a peak weaker than this, or a shift that changed by more than
    #: this from the last frame's, is taken as a failure (the last motion is kept).
    min_phase_response: float = 0.03
    max_shift_change_px: float = 12.0
    #: Consecutive agreeing evaluations needed before a fix is given.
    min_consistent: int = 4
    #: Capture-time offset search. The station's frame times carry its video-latency
    #: belief, and while only the beacon is shown no marker change confirms that
    #: belief: it may stay the prior, tens of ms off. Rows within ``timing_error_s``
    #: of a chip boundary are labelled, so an error beyond that mislabels them and the
    #: code fit fails for seconds at a time. With no fix for ``offset_dwell``
    #: evaluations of a full window, the detector tries the next offset of
    #: 0, -step, +step, -2 step, ... up to ±``offset_search_s``, and keeps the one that
    #: gives fixes (re-searching after ``offset_relock`` evaluations without one).
    #: 0 turns the search off.
    offset_search_s: float = 0.075
    offset_step_s: float = 0.025
    offset_dwell: int = 8
    offset_relock: int = 30
    #: The weakened detector (tests, false-fix counter): plain frame differencing,
    #: no code check, no consistency. Never use it to fly.
    check_code: bool = True


@dataclass(frozen=True)
class BeaconFix:
    """A bearing to the beacon's centre in the camera frame (x right, y down, z forward).

    ``angle_x_rad`` / ``angle_y_rad``: atan of the undistorted normalised
    coordinates; ``bearing_cam``: the unit ray, shape (3,).
    """

    t_capture_s: float
    u_px: float
    v_px: float
    angle_x_rad: float
    angle_y_rad: float
    bearing_cam: np.ndarray
    area_px: int
    contrast: float
    t_stat: float
    n_frames: int


@dataclass
class _Frame:
    gray: np.ndarray  # float32 (h, w)
    t_capture_s: float
    pos_px: np.ndarray  # cumulative image shift (x, y): where this frame sits in the mosaic
    t_presented_s: float | None
    code: str | None
    chip_s: float | None
    #: ``_row_labels`` of this frame, computed once per capture-time offset: they
    #: depend on the frame's own times, the detector's timing and that offset only,
    #: and every evaluation in the window asks.
    labels: np.ndarray | None = None
    labels_key: tuple | None = None


class BeaconDetector:
    """Feed every frame with the beacon's schedule (or None when no beacon is shown)."""

    def __init__(
        self,
        camera: CameraModel,
        timing: BeaconTiming | None = None,
        config: BeaconDetectorConfig | None = None,
    ) -> None:
        self.camera = camera
        self.timing = timing or BeaconTiming()
        self.config = config or BeaconDetectorConfig()
        self._frames: deque[_Frame] = deque()
        self._spec_prev: np.ndarray | None = None
        self._hann: np.ndarray | None = None
        self._streak: list[np.ndarray] = []  # consistent candidate centres (mosaic px)
        self._last_shift = np.zeros(2)
        self.last_response = 0.0
        self.n_candidates = 0
        self.n_alignment_failures = 0
        self._offsets_s = _offset_schedule(self.config.offset_search_s, self.config.offset_step_s)
        self._offset_i = 0
        self._evals_without_fix = 0
        self._offset_locked = False

    @property
    def time_offset_s(self) -> float:
        """The capture-time correction in use, s (added to every frame's capture time)."""
        return self._offsets_s[self._offset_i]

    def reset(self) -> None:
        self._frames.clear()
        self._spec_prev = None
        self._streak = []
        self._last_shift = np.zeros(2)

    # --- alignment ------------------------------------------------------

    def _shift_from_previous(self, gray: np.ndarray) -> np.ndarray:
        """Image shift (x, y) px of this frame's content relative to the previous one.

        Phase correlation, but the peak is searched only near the last frame's shift
        (the vehicle's motion changes little in 33 ms): ground textures repeat, and a
        global search locks onto a repeat as readily as onto the true shift."""
        if self._hann is None or self._hann.shape != gray.shape:
            self._hann = cv2.createHanningWindow(gray.shape[::-1], cv2.CV_32F)
        spec = np.fft.rfft2((gray - gray.mean()) * self._hann)
        prev, self._spec_prev = self._spec_prev, spec
        if prev is None or prev.shape != spec.shape:
            return np.zeros(2)
        cross = spec * np.conj(prev)
        corr = np.fft.irfft2(cross / np.maximum(np.abs(cross), 1e-9), s=gray.shape)
        corr = np.fft.fftshift(corr)
        h, w = gray.shape
        r = int(self.config.max_shift_change_px)
        px, py = np.rint(self._last_shift).astype(int)
        cy0, cx0 = h // 2 + py, w // 2 + px
        y0, y1 = max(1, cy0 - r), min(h - 1, cy0 + r + 1)
        x0, x1 = max(1, cx0 - r), min(w - 1, cx0 + r + 1)
        if y1 <= y0 or x1 <= x0:
            self.n_alignment_failures += 1
            return self._last_shift.copy()
        win = corr[y0:y1, x0:x1]
        iy, ix = np.unravel_index(int(np.argmax(win)), win.shape)
        yy, xx = y0 + iy, x0 + ix
        self.last_response = float(corr[yy, xx])
        if self.last_response < self.config.min_phase_response:
            self.n_alignment_failures += 1
            return self._last_shift.copy()

        # Sub-pixel: the centroid of the positive peak in its 5x5 neighbourhood (a
        # parabola through 3 samples is biased towards whole pixels, and the bias adds up).
        nb = np.clip(corr[yy - 2 : yy + 3, xx - 2 : xx + 3], 0.0, None)
        if nb.shape != (5, 5) or nb.sum() <= 0:
            nb = np.zeros((5, 5))
            nb[2, 2] = 1.0
        g = np.arange(-2, 3)
        sx = xx - w // 2 + float((nb.sum(0) * g).sum() / nb.sum())
        sy = yy - h // 2 + float((nb.sum(1) * g).sum() / nb.sum())
        shift = np.array([sx, sy])
        self._last_shift = shift
        return shift

    # --- labels ---------------------------------------------------------

    def _row_labels(self, f: _Frame, h: int) -> np.ndarray:
        """Expected state per row of frame ``f``: +1 dark, -1 light, 0 unknown, (h,).
        Cached on the frame (the caller must not modify the array)."""
        offset_s = self.time_offset_s
        key = (h, self.timing, offset_s)
        if f.labels is not None and f.labels_key == key:
            return f.labels
        if f.t_presented_s is None:
            labels = np.zeros(h, dtype=np.int8)
        else:
            tm = self.timing
            rows = (np.arange(h) + 0.5) / h - 0.5
            t_row = f.t_capture_s + offset_s - f.t_presented_s + tm.readout_s * rows
            half = tm.exposure_max_s / 2.0
            labels = chip_label(
                f.code, f.chip_s, t_row - half, t_row + half, tm.timing_error_s, tm.refresh_s
            )
        f.labels, f.labels_key = labels, key
        return labels

    # --- the detector -----------------------------------------------------

    def detect(
        self,
        image: np.ndarray,
        t_capture_s: float,
        t_presented_s: float | None,
        code: str | None = None,
        chip_s: float | None = None,
    ) -> BeaconFix | None:
        """Add one frame and return a fix when the beacon is found.

        ``image``: uint8 grey (h, w) or BGR; ``t_presented_s``: when the beacon
        config lit up (station time), None when no beacon is on screen.
        """
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if image.ndim != 2:
            raise ValueError(f"image: expected (h, w) or (h, w, 3), got {image.shape}")
        # Smoothed: a pixel or two of residual misalignment (the global shift is only
        # an approximation of the ground's motion) then still finds the patch's core.
        gray = cv2.GaussianBlur(image.astype(np.float32), (0, 0), self.config.blur_sigma_px)
        # Gain-normalised: a near screen's blinking moves the auto-exposure, and the whole
        # ground then brightens and darkens in step with the code (or against it).
        # The median of the frame follows the gain and hardly the beacon itself.
        gray *= 128.0 / max(float(np.median(gray[::4, ::4])), 1.0)
        if t_presented_s is not None and (code is None or chip_s is None):
            raise ValueError("a beacon schedule needs t_presented_s, code and chip_s")
        shift = self._shift_from_previous(gray)
        pos = (self._frames[-1].pos_px + shift) if self._frames else np.zeros(2)
        if self._frames and self._frames[-1].gray.shape != gray.shape:
            self.reset()
            pos = np.zeros(2)
        self._frames.append(_Frame(gray, t_capture_s, pos, t_presented_s, code, chip_s))
        while self._frames and self._frames[0].t_capture_s < t_capture_s - self.config.window_s:
            self._frames.popleft()
        if t_presented_s is None:
            self._streak = []
            return None
        fix = self._evaluate()
        self._search_offset(fix is not None)
        return fix

    def _search_offset(self, found: bool) -> None:
        """Keep the capture-time offset that gives fixes; step on when none come."""
        if found:
            self._offset_locked = True
            self._evals_without_fix = 0
            return
        if len(self._offsets_s) == 1:
            return
        # Only a full window tests a hypothesis: a shorter one fails for want of frames.
        # The newest frame has the beacon on screen (the caller evaluated it).
        first = next(f for f in self._frames if f.t_presented_s is not None)
        if self._frames[-1].t_capture_s - first.t_capture_s < 0.8 * self.config.window_s:
            return
        self._evals_without_fix += 1
        limit = self.config.offset_relock if self._offset_locked else self.config.offset_dwell
        if self._evals_without_fix >= limit:
            self._offset_i = (self._offset_i + 1) % len(self._offsets_s)
            self._evals_without_fix = 0
            self._offset_locked = False
            self._streak = []

    def _overlap(self, f: _Frame, cur: _Frame):
        """Integer shift (dx, dy) taking frame ``f``'s pixels into the newest frame's
        (``f``'s pixel p is the newest's p + d) and the overlap's source slices."""
        h, w = cur.gray.shape
        d = np.rint(cur.pos_px - f.pos_px).astype(int)
        dx, dy = int(d[0]), int(d[1])
        xs = slice(max(0, -dx), min(w, w - dx))
        ys = slice(max(0, -dy), min(h, h - dy))
        return dx, dy, xs, ys

    def _evaluate(self) -> BeaconFix | None:
        cfg = self.config
        frames = [f for f in self._frames if f.t_presented_s is not None]
        cur = frames[-1]
        if len(frames) < 2 * cfg.min_frames_per_state:
            self._streak = []
            return None
        h, w = cur.gray.shape
        # Pass 1, whole image: mean of the frames expected dark and of those expected
        # light, per (aligned) pixel. Cheap, and it leaves few candidates.
        s_dark = np.zeros((h, w), np.float32)
        s_light = np.zeros((h, w), np.float32)
        # The counts as differences along x (+1 where a run's overlap starts, -1 past
        # its end), summed once below: small integers, exact in float32 in any order,
        # so the same counts as adding 1 to every pixel of every run.
        dn_dark = np.zeros((h, w + 1), np.float32)
        dn_light = np.zeros((h, w + 1), np.float32)
        geo = []
        for f in frames:
            dx, dy, xs, ys = self._overlap(f, cur)
            rl = self._row_labels(f, h)
            geo.append((dx, dy, xs, ys, rl))
            if xs.stop <= xs.start or ys.stop <= ys.start:
                continue
            xd = slice(xs.start + dx, xs.stop + dx)
            # The labels change only at chip boundaries: a few runs of rows, each
            # added as one slice (the same sums as row by row, much cheaper than
            # gathering and scattering the rows by index).
            for r0, r1, sign in _label_runs(rl, ys.start, ys.stop):
                acc, dcnt = (s_dark, dn_dark) if sign == 1 else (s_light, dn_light)
                acc[r0 + dy : r1 + dy, xd] += f.gray[r0:r1, xs]
                dcnt[r0 + dy : r1 + dy, xd.start] += 1.0
                dcnt[r0 + dy : r1 + dy, xd.stop] -= 1.0
        n_dark = np.cumsum(dn_dark, axis=1, dtype=np.float32)[:, :w]
        n_light = np.cumsum(dn_light, axis=1, dtype=np.float32)[:, :w]
        enough = (n_dark >= cfg.min_frames_per_state) & (n_light >= cfg.min_frames_per_state)
        with np.errstate(invalid="ignore", divide="ignore"):
            diff = np.where(enough, s_light / n_light - s_dark / n_dark, 0.0)
        cand = diff >= cfg.min_contrast
        if not cfg.check_code:
            # The weakened detector: any change between the two states' frames.
            cand = np.abs(diff) >= cfg.min_contrast
            return self._weak_fix(cand, cur, len(frames)) if cand.any() else None
        ys_c, xs_c = np.nonzero(cand)
        if ys_c.size == 0:
            self._streak = []
            return None
        # Pass 2, candidates only: the code's coefficient with a drift term, and its t.
        F, N = len(frames), ys_c.size
        Y = np.zeros((F, N))
        S = np.zeros((F, N))
        for i, (f, (dx, dy, _, _, rl)) in enumerate(zip(frames, geo, strict=True)):
            sy, sx = ys_c - dy, xs_c - dx
            inside = (sy >= 0) & (sy < h) & (sx >= 0) & (sx < w)
            Y[i, inside] = f.gray[sy[inside], sx[inside]]
            S[i, inside] = rl[sy[inside]]
        W = (S != 0).astype(np.float64)
        tau = np.array([f.t_capture_s - cur.t_capture_s for f in frames])[:, None]
        c, t_stat = _code_fit(Y, S, tau, W)
        contrast = -2.0 * c  # light minus dark
        good = (contrast >= cfg.min_contrast) & (t_stat <= -cfg.min_t_stat)
        self.n_candidates = int(good.sum())
        if not good.any():
            self._streak = []
            return None
        mask = np.zeros((h, w), np.uint8)
        mask[ys_c[good], xs_c[good]] = 1
        score = np.zeros((h, w), np.float64)
        score[ys_c[good], xs_c[good]] = contrast[good]
        return self._blob_fix(mask, score, cur, len(frames), float(np.min(t_stat[good])))

    def _blob_fix(self, mask, score, cur: _Frame, n_frames: int, t_min: float) -> BeaconFix | None:
        cfg = self.config
        h, w = mask.shape
        # Gaps of a pixel inside a small blob (noise, JPEG blocks) join it.
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            self._streak = []
            return None
        sums = np.bincount(labels.ravel(), weights=score.ravel(), minlength=n)
        sums[0] = -1.0
        best = int(np.argmax(sums))
        area = int(stats[best, cv2.CC_STAT_AREA])
        bw, bh = int(stats[best, cv2.CC_STAT_WIDTH]), int(stats[best, cv2.CC_STAT_HEIGHT])
        if area > cfg.max_blob_fraction * h * w or area < 0.3 * bw * bh:
            # Not compact: a sparse scatter of pixels, or a global change of the image.
            self._streak = []
            return None
        # The runner-up must be clearly weaker: two equal "beacons" mean neither is one.
        second = np.partition(sums, -2)[-2] if n > 2 else 0.0
        if second > 0.5 * sums[best]:
            self._streak = []
            return None
        sel = labels == best
        wts = score * sel
        u = float((wts.sum(0) * np.arange(w)).sum() / wts.sum())
        v = float((wts.sum(1) * np.arange(h)).sum() / wts.sum())
        # A fixed ground point at mosaic m appears at pixel m + pos (pos: content shift).
        centre_mosaic = np.array([u, v]) - cur.pos_px
        if self._streak and np.linalg.norm(centre_mosaic - self._streak[-1]) > cfg.max_jump_px:
            self._streak = []
        self._streak.append(centre_mosaic)
        if len(self._streak) < cfg.min_consistent:
            return None
        contrast = float(score[sel].mean())
        return self._fix(u, v, cur, area, contrast, t_min, n_frames)

    def _weak_fix(self, cand: np.ndarray, cur: _Frame, n_frames: int) -> BeaconFix | None:
        """Plain differencing: the largest blob of changed pixels (the counter's test)."""
        n, labels, stats, cents = cv2.connectedComponentsWithStats(
            cand.astype(np.uint8), connectivity=8
        )
        if n <= 1:
            return None
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        u, v = cents[best]
        return self._fix(
            float(u), float(v), cur, int(stats[best, cv2.CC_STAT_AREA]), 0.0, 0.0, n_frames
        )

    def _fix(self, u, v, cur: _Frame, area, contrast, t_stat, n_frames) -> BeaconFix:
        xn, yn = self.camera.undistort_pixels(np.array([[u, v]]))[0]
        ray = np.array([xn, yn, 1.0])
        return BeaconFix(
            t_capture_s=cur.t_capture_s,
            u_px=u,
            v_px=v,
            angle_x_rad=math.atan(xn),
            angle_y_rad=math.atan(yn),
            bearing_cam=ray / np.linalg.norm(ray),
            area_px=area,
            contrast=contrast,
            t_stat=t_stat,
            n_frames=n_frames,
        )


def _offset_schedule(search_s: float, step_s: float) -> list[float]:
    """0, -step, +step, -2 step, +2 step, ... within ±search_s (s)."""
    if search_s < 0 or step_s <= 0:
        raise ValueError("offset_search_s must be >= 0 and offset_step_s > 0")
    out = [0.0]
    k = 1
    while k * step_s <= search_s + 1e-12:
        out += [-k * step_s, k * step_s]
        k += 1
    return out


def _label_runs(labels: np.ndarray, start: int, stop: int) -> list[tuple[int, int, int]]:
    """The runs [r0, r1) of equal, non-zero label within rows [start, stop): (r0, r1, label)."""
    seg = labels[start:stop]
    if seg.size == 0:
        return []
    cuts = np.flatnonzero(seg[1:] != seg[:-1]) + 1
    bounds = [0, *cuts.tolist(), seg.size]
    return [
        (start + a, start + b, int(seg[a]))
        for a, b in zip(bounds[:-1], bounds[1:], strict=True)
        if seg[a] != 0
    ]


def _code_fit(Y: np.ndarray, S: np.ndarray, tau: np.ndarray, W: np.ndarray):
    """Per column, weighted least squares of Y on [1, tau, S]: the S coefficient and its
    t statistic. Y, S, W (F, N), tau (F, 1); W is 0/1. Returns (c, t) each (N,).

    The 3x3 normal equations are solved in closed form (adjugate), column-wise."""
    tau = np.broadcast_to(tau, Y.shape)
    n = W.sum(0)
    a01, a02 = (W * tau).sum(0), (W * S).sum(0)
    a11, a12, a22 = (W * tau * tau).sum(0), (W * tau * S).sum(0), (W * S * S).sum(0)
    b0, b1, b2 = (W * Y).sum(0), (W * tau * Y).sum(0), (W * S * Y).sum(0)
    a00 = n
    # Cofactors of the symmetric matrix [[a00, a01, a02], [a01, a11, a12], [a02, a12, a22]].
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    det = np.where(np.abs(det) < 1e-12, np.inf, det)  # singular: no estimate (t = 0)
    beta0 = (c00 * b0 + c01 * b1 + c02 * b2) / det
    beta1 = (c01 * b0 + c11 * b1 + c12 * b2) / det
    beta2 = (c02 * b0 + c12 * b1 + c22 * b2) / det
    res = (Y - (beta0 + beta1 * tau + beta2 * S)) * W
    dof = np.maximum(n - 3.0, 1.0)
    # A floor on the noise: 8-bit quantisation and JPEG never give exactly 0.
    sigma2 = np.maximum((res * res).sum(0) / dof, 1.0)
    se = np.sqrt(sigma2 * np.maximum(c22 / det, 1e-12))
    return beta2, np.where(np.isfinite(det), beta2 / se, 0.0)
