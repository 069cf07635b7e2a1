"""The synthetic camera: the grayscale image a camera sees of a screen lying on the ground.

Geometry. The screen's framebuffer (from ``dynmarker.markers.render``) is a
texture on the plane z = 0 of the marker frame (origin at the screen centre,
x right, y down the screen, z into the screen, metres); framebuffer pixel
(x, y) covers [x, x+1) × [y, y+1) and the screen centre is (W/2, H/2). The
ground is the same plane (the simulator's screen lies on the ground), so one
homography ``G = K [r1 r2 t]`` maps plane metres to undistorted camera pixels
for screen, bezel and ground alike. Rays that miss the plane (above the
horizon) see a uniform sky.

Rendering, per frame (all cheap OpenCV calls on precomputed tables, no
per-pixel Python):

1. area sampling: the screen texture is a half-octave pyramid of exact area
   (box) resamplings, the ground texture a ``cv2.pyrDown`` pyramid; the
   level (the nearest half octave) follows the local compression at the
   screen centre, so a far marker blurs into a few pixels instead of
   aliasing, much as a camera pixel integrates the light over its area;
2. ``cv2.warpPerspective`` into an undistorted canvas, then a fixed
   ``cv2.remap`` applies the lens distortion (the canvas is large enough for
   the barrel-distorted image corners);
3. optional glare (a bright Gaussian spot on the screen glass), optical blur,
   motion blur along the image motion of the screen centre during the
   exposure, exposure gain, shot and read noise (a pre-drawn noise bank,
   offset at random each frame: cheap and deterministic), gamma encoding
   to 8 bits, optional JPEG compression (the paper's WiFi video).

Radiance is linear in [0, 1]: the screen's white is ``screen_white``, its
black ``screen_black`` (backlight leak and reflections), the bezel
``bezel_radiance``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from dynmarker.geometry.camera import CameraModel
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.sim.textures import ground_texture

#: cv2.LUT accepts 16-bit indices from OpenCV 5 on (the project allows 4.8+).
_LUT_TAKES_16_BIT = int(cv2.__version__.split(".")[0]) >= 5

#: Depth beyond which the ground is replaced by sky, metres (keeps the
#: near-horizon band, where the ground texture would be compressed without
#: limit, out of the image).
_FAR_M = 200.0

#: Spacing of the coarse grid on which each pixel's motion is computed, px:
#: the motion field of a plane is smooth, and upsampling it costs far less
#: than a projective map per pixel.
_MOTION_STEP_PX = 16

#: Most sub-exposure samples a motion blur is integrated with, and their
#: largest spacing, px (bilinear samples closer than a pixel blend smoothly).
_MAX_BLUR_SAMPLES = 16
_BLUR_SAMPLE_PX = 1.0

#: Largest per-pixel displacement followed, px (rays near the horizon can
#: move without bound; they see uniform sky).
_MAX_SHIFT_PX = 96.0


@dataclass(frozen=True)
class Glare:
    """A specular reflection on the screen glass, centred at ``center_marker_m`` (x, y).

    ``radius_m`` is the Gaussian's sigma on the screen plane; ``strength`` the
    linear radiance added at its centre (0.5 washes a black cell half-way to
    white). Only the screen area (not the bezel or ground) gets the glare.
    """

    center_marker_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.02
    strength: float = 0.5


@dataclass
class _ScreenPyramid:
    framebuffer: np.ndarray  # the caller's array, kept to detect reuse by identity
    checksum: int
    levels: list[np.ndarray]  # float32 linear radiance incl. bezel


#: Pyramids of read-only framebuffers, most recent first, shared by all
#: cameras in the process (about 17 MB each for a 1920×1080 screen).
_SHARED_PYRAMIDS: list[tuple[_ScreenPyramid, tuple]] = []
_SHARED_PYRAMIDS_MAX = 8


class _CanvasMaps:
    """Undistorted canvas size/offset and the remap tables to the distorted image."""

    def __init__(self, camera: CameraModel) -> None:
        w, h = camera.width_px, camera.height_px
        if not camera.has_distortion:
            self.offset = (0, 0)
            self.size = (w, h)
            self.map1 = self.map2 = None
            return
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        xy = camera.undistort_pixels(np.column_stack([u.ravel(), v.ravel()]))
        uu = camera.fx * xy[:, 0] + camera.K[0, 1] * xy[:, 1] + camera.cx
        vu = camera.fy * xy[:, 1] + camera.cy
        ox = math.floor(uu.min()) - 2
        oy = math.floor(vu.min()) - 2
        self.offset = (ox, oy)
        self.size = (math.ceil(uu.max()) - ox + 3, math.ceil(vu.max()) - oy + 3)
        # Two float32 maps, not the fixed-point CV_16SC2 pair: with OpenCV 5.1
        # a float image remaps faster from them (measured 0.6 ms against
        # 1.05 ms at 640×480), and without the pair's 1/32 px quantisation.
        self.map1 = np.ascontiguousarray((uu - ox).reshape(h, w), dtype=np.float32)
        self.map2 = np.ascontiguousarray((vu - oy).reshape(h, w), dtype=np.float32)

    def motion_grid(self, camera: CameraModel) -> tuple[np.ndarray, np.ndarray, tuple]:
        """The coarse grid the per-pixel motion is computed on.

        Returns (canvas_xy (hc, wc, 2) float64: the canvas point each coarse sensor
        sample sees; row_px (hc,): the samples' sensor rows; coarse size (wc, hc)).
        The samples sit where ``cv2.resize(INTER_LINEAR)`` puts a coarse pixel's
        centre, so an upsampled coarse field is aligned with the sensor pixels.
        """
        if getattr(self, "_grid", None) is not None:
            return self._grid
        w, h = camera.width_px, camera.height_px
        wc, hc = max(2, math.ceil(w / _MOTION_STEP_PX)), max(2, math.ceil(h / _MOTION_STEP_PX))
        gu = (np.arange(wc) + 0.5) * (w / wc) - 0.5
        gv = (np.arange(hc) + 0.5) * (h / hc) - 0.5
        u, v = np.meshgrid(gu, gv)
        ox, oy = self.offset
        if self.map1 is None:
            xy = np.stack([u, v], axis=-1)
        else:
            n = camera.undistort_pixels(np.column_stack([u.ravel(), v.ravel()]))
            uu = camera.fx * n[:, 0] + camera.K[0, 1] * n[:, 1] + camera.cx - ox
            vu = camera.fy * n[:, 1] + camera.cy - oy
            xy = np.stack([uu.reshape(hc, wc), vu.reshape(hc, wc)], axis=-1)
        self._grid = (xy, gv, (wc, hc))
        return self._grid


_CANVAS_CACHE: dict[tuple, _CanvasMaps] = {}


def _canvas_maps(camera: CameraModel) -> _CanvasMaps:
    key = (camera.width_px, camera.height_px, camera.K.tobytes(), camera.dist.tobytes())
    maps = _CANVAS_CACHE.get(key)
    if maps is None:
        if len(_CANVAS_CACHE) > 16:
            _CANVAS_CACHE.clear()
        maps = _CANVAS_CACHE[key] = _CanvasMaps(camera)
    return maps


_GROUND_CACHE: dict[tuple, list[np.ndarray]] = {}


def _ground_pyramid(seed: int, size_px: int, mean: float) -> list[np.ndarray]:
    key = (seed, size_px, mean)
    levels = _GROUND_CACHE.get(key)
    if levels is None:
        if len(_GROUND_CACHE) > 8:
            _GROUND_CACHE.clear()
        levels = [ground_texture(seed, size_px, mean=mean)]
        while levels[-1].shape[0] > 8:
            # Wrap-around padding keeps every level seamless.
            pad = np.pad(levels[-1], 8, mode="wrap")
            levels.append(np.ascontiguousarray(cv2.pyrDown(pad)[4:-4, 4:-4]))
        _GROUND_CACHE[key] = levels
    return levels


#: Largest tiled ground source, texels (float32: 4 bytes each).
_TILED_MAX_TEXELS = 4 * 1024 * 1024
_TILED_CACHE: dict[tuple, np.ndarray] = {}


def _ground_source(
    key: tuple, level: np.ndarray, M: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, int]:
    """The ground level, texel-to-output matrix and border mode to warp with, fast.

    OpenCV's ``BORDER_WRAP`` takes a slow per-pixel path for every output
    pixel that maps outside the source, which for a small periodic tile
    seen from a few metres is nearly all of them (4 ms of a 640×480 frame).
    The texture is periodic, so the same image comes from a source tiled
    enough times to hold the whole footprint, shifted by whole tiles so the
    footprint starts inside it: same texels, same interpolation, and the
    wrap border only remains as a fallback. ``M`` maps level texels to
    output pixels; ``size`` is the output (w, h).

    When the source covers the footprint no sample falls outside it, so the
    border mode returned is ``BORDER_REPLICATE``: any mode gives the same
    image there, and OpenCV 5.1's warp is about a third faster with it than
    with ``BORDER_WRAP``.
    """
    fallback = (level, M, cv2.BORDER_WRAP)
    n = level.shape[0]
    w, h = size
    corners = np.array([[0.0, 0.0, 1.0], [w, 0.0, 1.0], [0.0, h, 1.0], [w, h, 1.0]])
    p = corners @ np.linalg.inv(M).T
    if np.any(p[:, 2] <= 1e-12):
        return fallback  # rays above the horizon: the footprint is unbounded
    xy = p[:, :2] / p[:, 2:3]
    lo = np.floor(xy.min(axis=0)) - 2.0
    hi = np.ceil(xy.max(axis=0)) + 2.0
    if not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)):
        return fallback
    tx, ty = math.floor(lo[0] / n), math.floor(lo[1] / n)
    nx = max(1, math.ceil((hi[0] - tx * n) / n))
    ny = max(1, math.ceil((hi[1] - ty * n) / n))
    if nx * ny * n * n > _TILED_MAX_TEXELS:
        return fallback
    if nx == ny == 1:
        tiled = level
    else:
        tkey = (*key, n, nx, ny)
        tiled = _TILED_CACHE.get(tkey)
        if tiled is None:
            if len(_TILED_CACHE) > 24:
                _TILED_CACHE.clear()
            tiled = _TILED_CACHE[tkey] = np.tile(level, (ny, nx))
    shift = np.array([[1.0, 0.0, tx * n], [0.0, 1.0, ty * n], [0.0, 0.0, 1.0]])
    return tiled, M @ shift, cv2.BORDER_REPLICATE


def _level_matrix(scale: float, off_x: float, off_y: float) -> np.ndarray:
    return np.array([[scale, 0.0, off_x], [0.0, scale, off_y], [0.0, 0.0, 1.0]])


def _compression(G: np.ndarray, X: float, Y: float, units_per_m: float) -> float | None:
    """Texture units per image pixel along the most compressed direction at plane (X, Y).

    None when the point is behind the camera. Plain floats: this runs twice
    a frame, and numpy's per-call overhead on 2×2 matrices (an SVD) cost
    more than the arithmetic.
    """
    g = G.tolist()
    hx = g[0][0] * X + g[0][1] * Y + g[0][2]
    hy = g[1][0] * X + g[1][1] * Y + g[1][2]
    hw = g[2][0] * X + g[2][1] * Y + g[2][2]
    if hw <= 1e-9:
        return None
    # J = d(pixel)/d(plane metres) = (G[:2, :2] hw - h[:2] G[2, :2]) / hw².
    inv_w2 = 1.0 / (hw * hw)
    a = (g[0][0] * hw - hx * g[2][0]) * inv_w2
    b = (g[0][1] * hw - hx * g[2][1]) * inv_w2
    c = (g[1][0] * hw - hy * g[2][0]) * inv_w2
    d = (g[1][1] * hw - hy * g[2][1]) * inv_w2
    # Smallest singular value of [[a, b], [c, d]]: sqrt of the smaller
    # eigenvalue of JᵀJ, from its trace and determinant.
    tr = a * a + b * b + c * c + d * d
    det = abs(a * d - b * c)
    disc = max(tr * tr - 4.0 * det * det, 0.0)
    s_min = math.sqrt(max((tr - math.sqrt(disc)) / 2.0, 0.0))
    if s_min <= 0:
        return None
    return units_per_m / s_min


def _blur_ksize(sigma_px: float) -> int:
    """Gaussian kernel size: every tap above 1e-5 of the centre weight.

    OpenCV's automatic size for float images (about 8 sigma) keeps, at
    sigma 0.6 px, two taps of 4e-6 that change no grey level yet cost a
    third of the blur; from 0.7 to 1.4 px the two rules agree, and above
    that OpenCV's smaller size is kept.
    """
    # exp(-(r + 1)² / (2 sigma²)) < 1e-5  <=>  r + 1 > sigma sqrt(2 ln 1e5) ≈ 4.8 sigma
    radius = max(1, math.ceil(4.8 * sigma_px) - 1)
    opencv_auto = round(8.0 * sigma_px + 1.0) | 1
    return min(2 * radius + 1, opencv_auto)


def _motion_kernel(d_px: np.ndarray) -> np.ndarray | None:
    """A normalized line kernel for a displacement (dx, dy) px, or None if below 0.5 px."""
    length = float(np.hypot(*d_px))
    if length < 0.5:
        return None
    r = math.ceil(length / 2) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    n = math.ceil(length * 4) + 1
    t = np.linspace(-0.5, 0.5, n)
    x = r + t * d_px[0]
    y = r + t * d_px[1]
    x0 = np.floor(x).astype(int)
    y0 = np.floor(y).astype(int)
    fx = (x - x0).astype(np.float32)
    fy = (y - y0).astype(np.float32)
    np.add.at(k, (y0, x0), (1 - fx) * (1 - fy))
    np.add.at(k, (y0, x0 + 1), fx * (1 - fy))
    np.add.at(k, (y0 + 1, x0), (1 - fx) * fy)
    np.add.at(k, (y0 + 1, x0 + 1), fx * fy)
    return k / k.sum()


class SyntheticCamera:
    """Renders what ``camera`` sees of a ``screen`` lying on textured ground.

    Parameters (linear radiance in [0, 1] unless stated):

    * ``bezel_mm``: width of the dark frame around the display area;
    * ``ground_texture_seed``, ``ground_texel_m``, ``ground_tile_px``: the
      procedural ground (a seamless tile of ``ground_tile_px`` texels of
      ``ground_texel_m`` each, repeated over the plane), ``ground_mean``;
    * ``screen_black``, ``screen_white``: what the display's 0 and 255 emit,
      with display gamma 2.2 in between; ``bezel_radiance``, ``sky_radiance``;
    * ``blur_sigma_px``: optical blur (lens and focus), Gaussian sigma;
    * ``read_noise``, ``shot_noise``: noise sigma = sqrt(shot_noise² · L + read_noise²)
      for linear radiance L after exposure;
    * ``seed``: the default per-frame generator when ``capture`` gets none;
    * ``ground_resolution``: the ground is rendered at this fraction of the
      image resolution and scaled up (0.5: a quarter of the ground's cost,
      for large simulated cameras; the ground is then a little softer).
    """

    def __init__(
        self,
        camera: CameraModel,
        screen: ScreenGeometry,
        *,
        bezel_mm: float = 8.0,
        ground_texture_seed: int = 0,
        ground_texel_m: float = 0.003,
        ground_tile_px: int = 1024,
        ground_mean: float = 0.35,
        screen_black: float = 0.03,
        screen_white: float = 0.9,
        bezel_radiance: float = 0.04,
        sky_radiance: float = 0.7,
        blur_sigma_px: float = 0.6,
        read_noise: float = 0.006,
        shot_noise: float = 0.03,
        seed: int = 0,
        ground_resolution: float = 1.0,
    ) -> None:
        if not 0.25 <= ground_resolution <= 1.0:
            raise ValueError(f"ground_resolution must be in [0.25, 1], got {ground_resolution}")
        if bezel_mm < 0 or ground_texel_m <= 0 or blur_sigma_px < 0:
            raise ValueError("bezel_mm and blur_sigma_px must be >= 0, ground_texel_m > 0")
        if not 0.0 <= screen_black < screen_white:
            raise ValueError(
                f"need 0 <= screen_black < screen_white, got {screen_black}, {screen_white}"
            )
        self.camera = camera
        self.screen = screen
        self.bezel_mm = float(bezel_mm)
        self.ground_texel_m = float(ground_texel_m)
        self.screen_black = float(screen_black)
        self.screen_white = float(screen_white)
        self.bezel_radiance = float(bezel_radiance)
        self.sky_radiance = float(sky_radiance)
        self.blur_sigma_px = float(blur_sigma_px)
        self.read_noise = float(read_noise)
        self.shot_noise = float(shot_noise)
        self.ground_resolution = float(ground_resolution)
        self._maps = _canvas_maps(camera)
        self._ground = _ground_pyramid(ground_texture_seed, ground_tile_px, ground_mean)
        self._ground_key = (ground_texture_seed, ground_tile_px, ground_mean)
        self._bezel_px = int(round(bezel_mm * screen.px_per_mm))
        self._rng = np.random.default_rng(seed)
        # Noise bank: twice the image in each direction; a random window per frame.
        bank_rng = np.random.default_rng([seed, 0x5EED])
        h, w = camera.height_px, camera.width_px
        self._noise = bank_rng.standard_normal((2 * h, 2 * w), dtype=np.float32)
        # Its negation too, so a frame's random sign costs no extra pass.
        self._noise_neg = -self._noise
        self._pyramids: list[_ScreenPyramid] = []
        # Display gamma: framebuffer value -> emitted linear radiance.
        v = np.arange(256) / 255.0
        self._display_lut = (screen_black + (screen_white - screen_black) * v**2.2).astype(
            np.float32
        )
        self._gamma_luts: dict[float, np.ndarray] = {}

    # ----------------------------------------------------------------- geometry

    def plane_to_pixel_homography(self, T_cam_screen: np.ndarray) -> np.ndarray:
        """G (3, 3): marker-plane (x, y, 1) in metres to undistorted pixels (homogeneous)."""
        T = _check_T(T_cam_screen)
        return self.camera.K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])

    def project_marker_points(self, T_cam_screen: np.ndarray, p_marker_m: np.ndarray) -> np.ndarray:
        """Distorted pixel coordinates (N, 2) of marker-frame points (N, 3)."""
        T = _check_T(T_cam_screen)
        p = np.asarray(p_marker_m, dtype=np.float64)
        return self.camera.project_points(p @ T[:3, :3].T + T[:3, 3])

    def screen_corners_marker_m(self) -> np.ndarray:
        """The display area's corners (4, 3) in the marker frame: TL, TR, BR, BL."""
        w = self.screen.width_mm / 2000.0
        h = self.screen.height_mm / 2000.0
        return np.array([[-w, -h, 0.0], [w, -h, 0.0], [w, h, 0.0], [-w, h, 0.0]])

    # ----------------------------------------------------------------- textures

    def _screen_levels(self, framebuffer: np.ndarray) -> list[np.ndarray]:
        fb = framebuffer
        if not isinstance(fb, np.ndarray) or fb.dtype != np.uint8 or fb.ndim != 2:
            raise ValueError(
                f"framebuffer: expected a 2-D uint8 array, got "
                f"{getattr(fb, 'dtype', type(fb))} with shape {getattr(fb, 'shape', None)}"
            )
        if fb.shape != (self.screen.height_px, self.screen.width_px):
            raise ValueError(
                f"framebuffer shape {fb.shape} does not match the screen "
                f"({self.screen.height_px}, {self.screen.width_px})"
            )
        # Identity plus a sparse checksum: cheap, and catches in-place edits
        # of most kinds (render() always returns a new array anyway). A
        # read-only array owning its data (the simulator's render cache)
        # cannot change under us: identity alone is enough, and its pyramid
        # is shared process-wide, so later landings reuse it.
        frozen = not fb.flags.writeable and fb.base is None
        if frozen:
            checksum = 0
            key = (self._bezel_px, self.bezel_radiance, self.screen_black, self.screen_white)
            for i, (p, p_key) in enumerate(_SHARED_PYRAMIDS):
                if p.framebuffer is fb and p_key == key:
                    if i:  # most recently used first
                        _SHARED_PYRAMIDS.insert(0, _SHARED_PYRAMIDS.pop(i))
                    return p.levels
        else:
            checksum = int(fb[::7, ::5].sum(dtype=np.int64)) ^ int(
                fb[3::11, 2::13].sum(dtype=np.int64)
            )
            for p in self._pyramids:
                if p.framebuffer is fb and p.checksum == checksum:
                    return p.levels
        b = self._bezel_px
        # cv2.LUT: the same table look-up as self._display_lut[fb], about 3x faster
        # on a 1920x1080 framebuffer (a new config's first frame builds this).
        rad = cv2.LUT(fb, self._display_lut)
        if b > 0:
            rad = cv2.copyMakeBorder(
                rad, b, b, b, b, cv2.BORDER_CONSTANT, value=self.bezel_radiance
            )
        levels = [rad]
        h0, w0 = rad.shape
        k = 1
        while min(levels[-1].shape) > 4:
            # Half-octave steps with exact area resampling: each level is the
            # previous one box-filtered, so every level carries about 0.5 of
            # its own pixels of pre-filter, whatever the step.
            size = (max(1, round(w0 / 2 ** (k / 2))), max(1, round(h0 / 2 ** (k / 2))))
            levels.append(cv2.resize(levels[-1], size, interpolation=cv2.INTER_AREA))
            k += 1
        if frozen:
            _SHARED_PYRAMIDS.insert(0, (_ScreenPyramid(fb, checksum, levels), key))
            del _SHARED_PYRAMIDS[_SHARED_PYRAMIDS_MAX:]
        else:
            self._pyramids.insert(0, _ScreenPyramid(fb, checksum, levels))
            del self._pyramids[3:]
        return levels

    def _screen_level_matrix(self, levels: list[np.ndarray], level: int) -> np.ndarray:
        """Level pixel index -> marker-plane metres (3, 3).

        Area convention: level-0 edge coordinate = (x_k + 0.5) * (W_0 / W_k).
        """
        k = 1000.0 * self.screen.px_per_mm
        b = self._bezel_px
        h0, w0 = levels[0].shape
        hk, wk = levels[level].shape
        sx, sy = w0 / wk, h0 / hk
        return np.array(
            [
                [sx / k, 0.0, (0.5 * sx - b - self.screen.width_px / 2) / k],
                [0.0, sy / k, (0.5 * sy - b - self.screen.height_px / 2) / k],
                [0.0, 0.0, 1.0],
            ]
        )

    # ----------------------------------------------------------------- capture

    def capture(
        self,
        framebuffer: np.ndarray | None,
        T_cam_screen: np.ndarray,
        *,
        rng: np.random.Generator | int | None = None,
        velocity_cam_mps: np.ndarray | None = None,
        angular_velocity_cam_radps: np.ndarray | None = None,
        exposure_time_s: float = 0.004,
        readout_s: float = 0.0,
        screen_frames: Sequence[tuple[float, float, np.ndarray]] | None = None,
        motion_blur_px: tuple[float, float] | None = None,
        exposure: float = 1.0,
        gamma: float = 2.2,
        glare: Glare | None = None,
        illumination: float = 1.0,
        screen_reflectance: float = 0.0,
        viewing_angle_falloff: float = 0.0,
        jpeg_quality: int | None = None,
        blur_sigma_px: float | None = None,
        noise: bool = True,
    ) -> np.ndarray:
        """The camera image, uint8 shape (height_px, width_px).

        ``framebuffer``: the display's uint8 (H, W) image; ``T_cam_screen``
        (4, 4): the marker (screen) frame in the camera frame, metres, at the
        middle of the frame's sensing window (time 0 below). The camera must
        be in front of the screen (on its viewing side).

        Time and motion. Sensor row r (of h) is exposed for ``exposure_time_s``
        centred at ``readout_s · ((r + 0.5) / h − 0.5)``: a rolling shutter
        (``readout_s`` 0: a global shutter). ``velocity_cam_mps`` /
        ``angular_velocity_cam_radps`` (3,): the camera's motion relative to
        the ground, in the camera frame; every pixel is sampled at its own
        row's time and pose, and integrated over the exposure along its own
        image motion (a per-row projective map on a coarse grid, upsampled;
        a remap per sub-exposure sample). ``motion_blur_px`` (dx, dy) instead
        smears the whole image by one fixed line kernel.

        ``screen_frames``: what the display showed over the window, as
        ``(t_from_s, t_to_s, framebuffer)`` in the same time (``framebuffer``
        is then ignored): a row whose exposure straddles a refresh
        integrates both frames, so one image can mix two configs.

        Light. ``illumination`` scales the ambient light on the ground and
        sky (the screen emits its own); ``screen_reflectance`` adds the
        ambient light the glass reflects over the display area;
        ``viewing_angle_falloff`` k scales the display's contrast by
        cos(viewing angle)^k per pixel; ``glare`` adds the sun's specular
        spot. ``exposure`` scales radiance; ``gamma`` is the sensor's
        encoding gamma; ``jpeg_quality`` (1..100) adds compression artefacts.

        ``rng``: a Generator or an int seed for this frame's noise; None uses
        the camera's own generator (seeded at construction, so a sequence of
        captures is reproducible).
        """
        T = _check_T(T_cam_screen)
        eye_marker = -T[:3, :3].T @ T[:3, 3]
        if eye_marker[2] >= -1e-6:
            raise ValueError(
                f"camera is not in front of the screen (camera z in the marker frame is "
                f"{eye_marker[2]:.4g} m; it must be negative: the marker z axis points into "
                f"the screen)"
            )
        if exposure < 0 or gamma <= 0 or exposure_time_s < 0 or readout_s < 0:
            raise ValueError("exposure, exposure_time_s and readout_s must be >= 0, gamma > 0")
        if illumination <= 0 or screen_reflectance < 0 or viewing_angle_falloff < 0:
            raise ValueError(
                "illumination must be > 0, screen_reflectance and viewing_angle_falloff >= 0"
            )
        if jpeg_quality is not None and not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {jpeg_quality}")
        if rng is None:
            gen = self._rng
        elif isinstance(rng, np.random.Generator):
            gen = rng
        else:
            gen = np.random.default_rng(rng)
        if screen_frames is None:
            if framebuffer is None:
                raise ValueError("give a framebuffer or screen_frames")
            screen_frames = ((-math.inf, math.inf, framebuffer),)
        elif len(screen_frames) == 0:
            raise ValueError("screen_frames is empty: something must be on screen")
        shown = [(float(a), float(b), self._screen_levels(fb)) for a, b, fb in screen_frames]

        cam = self.camera
        ox, oy = self._maps.offset
        cw, ch = self._maps.size
        to_canvas = np.array([[1.0, 0.0, -ox], [0.0, 1.0, -oy], [0.0, 0.0, 1.0]])
        G = to_canvas @ cam.K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])

        # Ground: level chosen at the plane point under the image centre.
        Ginv = np.linalg.inv(G)
        centre = Ginv @ np.array([cam.cx - ox, cam.cy - oy, 1.0])
        n_g = len(self._ground)
        lod_g = float(n_g - 1)
        if centre[2] > 0:
            c = _compression(
                G, centre[0] / centre[2], centre[1] / centre[2], 1.0 / self.ground_texel_m
            )
            if c is not None:
                lod_g = min(max(math.log2(c), 0.0), n_g - 1.0)
        r = self.ground_resolution
        if r < 1.0:
            lod_g = min(lod_g + math.log2(1.0 / r), n_g - 1.0)
        lg = int(math.ceil(lod_g - 0.25))  # lean to the blurrier level: ground must not alias
        lg = min(max(lg, 0), n_g - 1)
        A_g = _level_matrix(self.ground_texel_m * 2.0**lg, 0.0, 0.0)
        if r < 1.0:
            # Canvas pixel i <-> small pixel r (i + 0.5) - 0.5 (pixel centres kept).
            S = np.array([[r, 0.0, 0.5 * r - 0.5], [0.0, r, 0.5 * r - 0.5], [0.0, 0.0, 1.0]])
            small_size = (math.ceil(cw * r), math.ceil(ch * r))
            src, M, border = _ground_source(
                (self._ground_key, lg), self._ground[lg], S @ G @ A_g, small_size
            )
            small = cv2.warpPerspective(
                src, M, small_size, flags=cv2.INTER_LINEAR, borderMode=border
            )
            canvas = cv2.resize(small, (cw, ch), interpolation=cv2.INTER_LINEAR)
        else:
            src, M, border = _ground_source(
                (self._ground_key, lg), self._ground[lg], G @ A_g, (cw, ch)
            )
            canvas = cv2.warpPerspective(
                src, M, (cw, ch), flags=cv2.INTER_LINEAR, borderMode=border
            )
        if illumination != 1.0:
            canvas *= np.float32(illumination)
        self._apply_horizon(canvas, Ginv, self.sky_radiance * illumination)

        light = _ScreenLight(T, screen_reflectance * illumination, viewing_angle_falloff)
        canvases = []
        for i, (_, _, levels) in enumerate(shown):
            c = canvas if i == len(shown) - 1 else canvas.copy()
            self._draw_screen(c, levels, G, light)
            if glare is not None and glare.strength > 0:
                self._apply_glare(c, G, Ginv, glare)
            canvases.append(c)

        maps, residual_px = None, 0.0
        if motion_blur_px is None:
            maps, residual_px = self._motion_maps(
                G, T, velocity_cam_mps, angular_velocity_cam_radps, exposure_time_s, readout_s
            )
        if maps is None and self._maps.map1 is not None:
            maps = [(self._maps.map1, self._maps.map2)]
        imgs = [_integrate(c, maps) for c in canvases]
        img = imgs[0] if len(imgs) == 1 else self._mix_rows(imgs, shown, exposure_time_s, readout_s)
        sigma = self.blur_sigma_px if blur_sigma_px is None else blur_sigma_px
        if residual_px > 0:
            # The smear within one sample (a box of that length, variance L²/12) joins
            # the optical blur: isotropic, but below a pixel the direction hardly shows.
            sigma = math.sqrt(sigma * sigma + residual_px * residual_px / 12.0)
        if sigma > 0:
            img = cv2.GaussianBlur(img, (_blur_ksize(sigma),) * 2, sigma)
        if motion_blur_px is not None:
            k = _motion_kernel(np.asarray(motion_blur_px, dtype=np.float64).reshape(2))
            if k is not None:
                img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)
        if exposure != 1.0:
            if img.flags.writeable and img.base is None and img is not canvases[-1]:
                img *= np.float32(exposure)  # a fresh array (blur, remap or mix): in place
            else:
                img = img * np.float32(exposure)
        if noise and (self.read_noise > 0 or self.shot_noise > 0):
            img = self._add_noise(img, gen)
        out = self._encode(img, gamma)
        if jpeg_quality is not None:
            ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
            if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
                raise RuntimeError("JPEG encoding failed")
            out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        return out

    # ----------------------------------------------------------------- motion

    def _motion_maps(
        self,
        G: np.ndarray,
        T: np.ndarray,
        v_cam: np.ndarray | None,
        w_cam: np.ndarray | None,
        t_exp: float,
        readout: float,
    ) -> tuple[list[tuple[np.ndarray, np.ndarray]] | None, float]:
        """Remap tables (one per sub-exposure sample) from sensor pixels to the canvas,
        and the largest smear within one sample, px.

        The canvas is rendered at the pose ``T`` (time 0). A sensor pixel in
        row r at time τ sees the plane point ``G(τ)⁻¹ p``, which the canvas
        shows at ``G G(τ)⁻¹ p``: one 3×3 map per coarse row and sample time.
        None: the camera does not move relative to the ground.
        """
        v = np.zeros(3) if v_cam is None else np.asarray(v_cam, dtype=np.float64).reshape(3)
        w = np.zeros(3) if w_cam is None else np.asarray(w_cam, dtype=np.float64).reshape(3)
        if not (np.any(v) or np.any(w)) or (t_exp <= 0 and readout <= 0):
            return None, 0.0
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
            raise ValueError("velocity_cam_mps / angular_velocity_cam_radps must be finite")
        xy, row_px, (wc, hc) = self._maps.motion_grid(self.camera)
        h, wd = self.camera.height_px, self.camera.width_px
        tau_rows = readout * ((row_px + 0.5) / h - 0.5)  # (hc,)
        C = G @ np.linalg.inv(np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]))
        p = np.concatenate([xy, np.ones((hc, wc, 1))], axis=-1)  # (hc, wc, 3)

        def sources(offsets_s: tuple[float, ...]) -> list[np.ndarray]:
            # Every offset in one batch of per-row maps: the numpy calls cost
            # mostly per-call overhead on arrays this small.
            k = len(offsets_s)
            tau = np.concatenate([tau_rows + o for o in offsets_s])
            R_t, t_t = moved_pose(T, v, w, tau)  # (k hc, 3, 3), (k hc, 3)
            G_t = C @ np.stack([R_t[:, :, 0], R_t[:, :, 1], t_t], axis=-1)
            M = (G @ np.linalg.inv(G_t)).reshape(k, hc, 3, 3)
            out = []
            for i in range(k):
                q = p @ M[i].transpose(0, 2, 1)  # (hc, wc, 3): each row's map on its points
                with np.errstate(divide="ignore", invalid="ignore"):
                    d = q[..., :2] / q[..., 2:3] - xy
                d[~np.isfinite(d)] = 0.0
                d[q[..., 2] <= 0] = 0.0
                out.append(np.clip(d, -_MAX_SHIFT_PX, _MAX_SHIFT_PX))
            return out

        # Over one exposure (<= 20 ms) each pixel's image motion is a straight line
        # to well under 0.01 px: the two ends give every sub-exposure sample.
        if t_exp > 0:
            d0, d1 = sources((-t_exp / 2, t_exp / 2))
            q0, q1 = xy + d0, xy + d1
            length = float(np.hypot(*(q1 - q0).transpose(2, 0, 1)).max())
        else:
            q0 = q1 = xy + sources((0.0,))[0]
            length = 0.0
        # n samples, each standing for 1/n of the exposure (at most _BLUR_SAMPLE_PX of
        # smear); the smear within one sample is left to residual_blur_px.
        n = min(_MAX_BLUR_SAMPLES, max(1, math.ceil(length / _BLUR_SAMPLE_PX)))
        maps = []
        for j in range(n):
            f = 0.5 if n == 1 else (j + 0.5) / n
            # The whole map (lens distortion included) is smooth: upsampling it from
            # the coarse grid is within 0.02 px of the exact one (16 px grid).
            # Upsampled per sample (not start + f * sweep, nor as one two-channel
            # map): either shortcut moves coordinates by float32 rounding, which
            # flips remap's 1/32 px steps on a few edge pixels (up to 10 grey
            # levels there), and neither measured faster on this machine.
            q = (q0 + f * (q1 - q0)).astype(np.float32)
            mx = cv2.resize(np.ascontiguousarray(q[..., 0]), (wd, h))  # bilinear
            my = cv2.resize(np.ascontiguousarray(q[..., 1]), (wd, h))
            maps.append((mx, my))
        return maps, length / n

    def _mix_rows(
        self,
        imgs: list[np.ndarray],
        shown: list[tuple[float, float, list]],
        t_exp: float,
        readout: float,
    ) -> np.ndarray:
        """Each row integrates every screen frame over the part of its exposure it was lit."""
        h = self.camera.height_px
        tau = readout * ((np.arange(h) + 0.5) / h - 0.5)
        lo, hi = tau - t_exp / 2, tau + t_exp / 2
        out = np.zeros_like(imgs[0])
        total = np.zeros(h)
        for img, (a, b, _) in zip(imgs, shown, strict=True):
            if t_exp > 0:
                wgt = np.clip(np.minimum(hi, b) - np.maximum(lo, a), 0.0, None) / t_exp
            else:
                wgt = ((tau >= a) & (tau < b)).astype(np.float64)
            total += wgt
            if np.any(wgt > 0):
                out += img * wgt.astype(np.float32)[:, None]
        # A row lit by no frame (gaps in the history) keeps the newest frame.
        gap = total < 1e-9
        if np.any(gap):
            out[gap] = imgs[-1][gap]
        elif np.any(np.abs(total - 1.0) > 1e-6):
            out /= total.astype(np.float32)[:, None]
        return out

    def _draw_screen(
        self, canvas: np.ndarray, levels: list[np.ndarray], G: np.ndarray, light: _ScreenLight
    ) -> None:
        """Warp the screen (with bezel) onto the canvas at the nearest half-octave mip level,
        then the light on the display area (reflection, viewing-angle contrast)."""
        ch, cw = canvas.shape
        b_m = self._bezel_px / (1000.0 * self.screen.px_per_mm)
        w = self.screen.width_mm / 2000.0 + b_m
        h = self.screen.height_mm / 2000.0 + b_m
        corners = np.array([[-w, -h, 1.0], [w, -h, 1.0], [w, h, 1.0], [-w, h, 1.0]]) @ G.T
        x0, y0, x1, y1 = 0, 0, cw, ch
        if np.all(corners[:, 2] > 1e-9):
            uv = corners[:, :2] / corners[:, 2:3]
            x0 = max(0, math.floor(uv[:, 0].min()) - 2)
            y0 = max(0, math.floor(uv[:, 1].min()) - 2)
            x1 = min(cw, math.ceil(uv[:, 0].max()) + 3)
            y1 = min(ch, math.ceil(uv[:, 1].max()) + 3)
            if x1 <= x0 or y1 <= y0:
                return  # the screen is outside the image
        c = _compression(G, 0.0, 0.0, 1000.0 * self.screen.px_per_mm)
        n = len(levels)
        w0 = levels[0].shape[1]
        if c is None:
            l0, frac = n - 1, 0.0
        else:
            # The most detailed level that is still compressed (residual >= 1),
            # and how far (in log scale) the residual is towards the next one.
            l0 = 0
            while l0 + 1 < n and w0 / levels[l0 + 1].shape[1] <= c:
                l0 += 1
            s0 = w0 / levels[l0].shape[1]
            if l0 + 1 < n and c > s0:
                s1 = w0 / levels[l0 + 1].shape[1]
                frac = math.log(c / s0) / math.log(s1 / s0)
            else:
                frac = 0.0
        roi = canvas[y0:y1, x0:x1]
        shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])

        def warp(level: int, dst: np.ndarray) -> np.ndarray:
            M = shift @ G @ self._screen_level_matrix(levels, level)
            return cv2.warpPerspective(
                levels[level],
                M,
                (x1 - x0, y1 - y0),
                dst=dst,
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_TRANSPARENT,
            )

        # The nearest half-octave level: one warp (blending two levels cost a
        # second warp for a difference below the optical blur).
        level = l0 + 1 if frac >= 0.5 and l0 + 1 < n else l0
        if roi.flags.c_contiguous:
            # The box spans whole canvas rows (a near screen): OpenCV can warp
            # into the canvas itself, no copy in and out.
            warp(level, roi)
            if light.active:
                self._light_display_area(roi, G, (x0, y0), light)
            return
        base = roi.copy()
        warp(level, base)
        if light.active:
            self._light_display_area(base, G, (x0, y0), light)
        roi[...] = base

    def _light_display_area(
        self, roi: np.ndarray, G: np.ndarray, origin: tuple[int, int], light: _ScreenLight
    ) -> None:
        """Reflected ambient light and viewing-angle contrast loss on the display area.

        The contrast factor cos(θ)^k (θ between the pixel's ray and the screen
        normal) is smooth over the screen: computed on a grid of every 4th
        pixel and upsampled. The display area is the projected quad (not the bezel).
        """
        h, w = roi.shape
        x0, y0 = origin
        sw, sh = self.screen.width_mm / 2000.0, self.screen.height_mm / 2000.0
        quad = np.array([[-sw, -sh, 1.0], [sw, -sh, 1.0], [sw, sh, 1.0], [-sw, sh, 1.0]]) @ G.T
        if np.any(quad[:, 2] <= 1e-9):
            return
        pts = quad[:, :2] / quad[:, 2:3] - np.array([x0, y0])
        mask = np.zeros((h, w), np.uint8)
        cv2.fillConvexPoly(mask, np.round(pts * 16).astype(np.int32), 1, cv2.LINE_AA, 4)
        m = mask.astype(np.float32)
        if light.falloff > 0:
            cam = self.camera
            ox, oy = self._maps.offset
            step = 4
            xs = ((x0 + np.arange(0, w + step, step) + ox) - cam.cx) / cam.fx
            ys = ((y0 + np.arange(0, h + step, step) + oy) - cam.cy) / cam.fy
            n = light.normal_cam
            dot = np.abs(n[0] * xs[None, :] + (n[1] * ys + n[2])[:, None])
            norm = np.sqrt(xs[None, :] ** 2 + (ys**2 + 1.0)[:, None])
            loss = (1.0 - np.clip(dot / norm, 0.0, 1.0) ** light.falloff).astype(np.float32)
            # Grid point i sits at pixel i * step, resize puts it at (i + 0.5) * step - 0.5:
            # a 1.5 px shift of a field that changes by far less than 1 % over it.
            full = cv2.resize(loss, (loss.shape[1] * step, loss.shape[0] * step))
            k = full[:h, :w] * m
            mid = np.float32(0.5 * (self.screen_black + self.screen_white))
            # roi -= k (roi - mid), with one temporary instead of two.
            t = roi - mid
            t *= k
            roi -= t
        if light.reflected > 0:
            roi += np.float32(light.reflected) * m

    def _apply_horizon(self, canvas: np.ndarray, Ginv: np.ndarray, sky: float) -> None:
        """Sky where the ray misses the plane or meets it beyond _FAR_M."""
        ch, cw = canvas.shape
        # The third row of G^-1 gives 1/depth of the plane point, linear in (u, v).
        r = Ginv[2]
        corners = np.array([[0, 0, 1], [cw - 1, 0, 1], [0, ch - 1, 1], [cw - 1, ch - 1, 1.0]])
        inv_depth = corners @ r
        if np.all(inv_depth > 1.0 / _FAR_M):
            return
        row = (r[0] * np.arange(cw, dtype=np.float32))[None, :]
        col = (r[1] * np.arange(ch, dtype=np.float32) + r[2])[:, None]
        canvas[(row + col) <= 1.0 / _FAR_M] = sky

    def _apply_glare(
        self, canvas: np.ndarray, G: np.ndarray, Ginv: np.ndarray, glare: Glare
    ) -> None:
        gx, gy = glare.center_marker_m
        h = G @ np.array([gx, gy, 1.0])
        if h[2] <= 1e-9:
            return
        cu, cv_ = h[0] / h[2], h[1] / h[2]
        J = (G[:2, :2] * h[2] - np.outer(h[:2], G[2, :2])) / (h[2] * h[2])
        sigma_px = max(0.5, glare.radius_m * math.sqrt(abs(np.linalg.det(J))))
        ch, cw = canvas.shape
        r = 3.0 * sigma_px
        x0, x1 = max(0, int(cu - r)), min(cw, int(cu + r) + 2)
        y0, y1 = max(0, int(cv_ - r)), min(ch, int(cv_ + r) + 2)
        if x1 <= x0 or y1 <= y0:
            return
        u = np.arange(x0, x1, dtype=np.float64)[None, :]
        v = np.arange(y0, y1, dtype=np.float64)[:, None]
        blob = glare.strength * np.exp(-((u - cu) ** 2 + (v - cv_) ** 2) / (2 * sigma_px**2))
        # Only on the display area: map the window back to the plane.
        pw = Ginv[2, 0] * u + Ginv[2, 1] * v + Ginv[2, 2]
        px = (Ginv[0, 0] * u + Ginv[0, 1] * v + Ginv[0, 2]) / pw
        py = (Ginv[1, 0] * u + Ginv[1, 1] * v + Ginv[1, 2]) / pw
        inside = (
            (pw > 0)
            & (np.abs(px) <= self.screen.width_mm / 2000.0)
            & (np.abs(py) <= self.screen.height_mm / 2000.0)
        )
        canvas[y0:y1, x0:x1] += (blob * inside).astype(np.float32)

    def _add_noise(self, img: np.ndarray, gen: np.random.Generator) -> np.ndarray:
        h, w = img.shape
        oy = int(gen.integers(0, h + 1))
        ox = int(gen.integers(0, w + 1))
        bank = self._noise if gen.random() < 0.5 else self._noise_neg
        z = bank[oy : oy + h, ox : ox + w]
        # sigma = sqrt(shot² · L + read²); OpenCV's element-wise calls make
        # fewer passes over the image than the numpy expression. L >= 0 here:
        # warps, blurs (non-negative kernels), glare and exposure keep it so.
        var = cv2.addWeighted(img, self.shot_noise**2, img, 0.0, self.read_noise**2)
        # img += sigma · z in one pass; img is always a fresh array here
        # (remap, blur or filter output), never the caller's.
        out = img if img.flags.writeable and img.base is None else img.copy()
        cv2.accumulateProduct(cv2.sqrt(var), z, out)
        return out

    def _encode(self, img: np.ndarray, gamma: float) -> np.ndarray:
        lut = self._gamma_luts.get(gamma)
        if lut is None:
            x = np.linspace(0.0, 1.0, 4096)
            lut = np.round(255.0 * x ** (1.0 / gamma)).astype(np.uint8)
            # Indices past 4095 (radiance > 1) saturate to white: one 16-bit
            # table instead of a clip pass.
            lut = np.concatenate([lut, np.full(65536 - 4096, 255, np.uint8)])
            self._gamma_luts[gamma] = lut
        # Scale, round and saturate (negatives to 0) to uint16 in one OpenCV pass;
        # OpenCV 5's LUT takes 16-bit indices and is faster than np.take
        # (OpenCV 4's LUT takes 8-bit ones only).
        idx = cv2.addWeighted(img, 4095.0, img, 0.0, 0.0, dtype=cv2.CV_16U)
        return cv2.LUT(idx, lut) if _LUT_TAKES_16_BIT else np.take(lut, idx)


@dataclass(frozen=True)
class _ScreenLight:
    """The light on the display area for one frame: see ``SyntheticCamera.capture``."""

    T_cam_screen: np.ndarray
    reflected: float
    falloff: float

    @property
    def active(self) -> bool:
        return self.reflected > 0 or self.falloff > 0

    @property
    def normal_cam(self) -> np.ndarray:
        return self.T_cam_screen[:3, 2]


def moved_pose(
    T: np.ndarray, v: np.ndarray, w: np.ndarray, tau: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The screen's pose in the camera frame at times ``tau`` (n,) from its pose at 0.

    A point fixed on the ground moves, seen from the camera (velocity ``v``,
    angular velocity ``w``, camera frame, constant over the frame), by
    p(τ) = exp(−τ [w]×) p − τ v. Returns R (n, 3, 3) and t (n, 3).
    """
    theta = np.linalg.norm(w)
    n = len(tau)
    if theta > 0:
        k = w / theta
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        a = -tau * theta
        Rw = (
            np.eye(3)[None]
            + np.sin(a)[:, None, None] * K[None]
            + (1.0 - np.cos(a))[:, None, None] * (K @ K)[None]
        )
    else:
        Rw = np.broadcast_to(np.eye(3), (n, 3, 3))
    R_t = Rw @ T[:3, :3]
    t_t = Rw @ T[:3, 3] - tau[:, None] * v[None, :]
    return R_t, t_t


def _integrate(canvas: np.ndarray, maps: list[tuple[np.ndarray, np.ndarray]] | None) -> np.ndarray:
    """The sensor image: the canvas remapped by each sub-exposure table, averaged."""
    if maps is None:
        return canvas
    img = cv2.remap(canvas, maps[0][0], maps[0][1], cv2.INTER_LINEAR)
    if len(maps) == 1:
        return img
    buf = np.empty_like(img)  # one scratch image for every further sample
    for m1, m2 in maps[1:]:
        cv2.remap(canvas, m1, m2, cv2.INTER_LINEAR, dst=buf)
        img += buf
    img *= np.float32(1.0 / len(maps))
    return img


def _check_T(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_cam_screen: expected shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("T_cam_screen contains NaN or inf")
    return T
