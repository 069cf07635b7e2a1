"""A small WhyCon ring fitted to its pixels: a blurred two-ellipse model, least squares.

Below ~16 px the edge points of ``whycon`` lose their footing: the 2 px band
never reaches its true black, so the half-way level (and with it the inner
disk and the outline) is misplaced, and the measured size, hence the range,
is biased by several per cent. Here the ring's image is modelled instead, in
linear light, and the model fitted to every pixel near the ring:

    I(x) = w_out + (black - w_out) Phi((d_o - s^2 / 2 g) / s)
                 + (w_in - black) Phi((d_i - s^2 / 2 rho g) / s)

``d_o`` and ``d_i`` are the (first-order) signed distances of pixel x inside
the outer ellipse {(x - c)^T M (x - c) = 1} and the concentric inner one
(the same shape scaled by ``rho``), ``g`` the local radius (r / |M (x - c)|,
the radius of a circle), ``s`` the blur (optics, motion, the pixel's own
area, as one Gaussian). The terms s^2 / 2 g are where a Gaussian-blurred
convex edge has its half level: inside the true edge by s^2 over twice the
radius of curvature; with them in the model, the fitted ellipses are the
unblurred ones. The inner disk's white and the surround's are separate
(glare, the screen's falloff). Perspective makes the two circles' images
slightly non-concentric; at the sizes this is for (< 20 px) that is far
below a pixel.

Two options for what the ring alone does not explain: ``inner_scale_fixed``
holds rho at a model's ratio (with rho free, a thin band's width and its black
trade against each other), and ``glare`` adds a Gaussian spot on the glass,
amplitude, centre and width free, kept only when it lowers the residual RMS
by a fifth (a spot on the band otherwise drags the outline).

Pure numpy/scipy: no camera, no clock. Pixel coordinates are the window's,
(0, 0) the centre of its first pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.special import ndtr

#: Parameters: cx, cy, m11, m12, m22, rho, black, w_in, w_out, sigma.
_N_PARAMS = 10
#: The residual RMS of a real ring (linear light; noise, JPEG), to weight the priors.
_TYPICAL_RMS = 0.08
#: Least-squares tolerances: 1e-4 of the cost and of the parameters is ~0.01 px on a
#: 10 px ring, far below its noise, and takes a third of the iterations of 1e-8.
FIT_TOL = 1e-4


@dataclass(frozen=True)
class RingFit:
    """The fitted ring, window pixels and linear light."""

    center_px: tuple[float, float]
    semi_axes_px: tuple[float, float]  # outer ellipse, major then minor
    angle_rad: float  # the major axis, from the window's x axis
    inner_scale: float  # rho: inner/outer size in the image
    black: float
    white_inner: float
    white_outer: float
    sigma_px: float
    rms_rel: float  # residual RMS over (min white - black)
    n_px: int
    nfev: int
    glare_amp: float = 0.0  # the fitted glare spot's peak (linear light), 0 without one

    def ellipse_points(self, scale: float = 1.0, n: int = 32) -> np.ndarray:
        """n points (n, 2) on the outer ellipse (``scale`` 1) or a scaled copy (rho: inner)."""
        t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        a, b = self.semi_axes_px
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        u, v = scale * a * np.cos(t), scale * b * np.sin(t)
        return np.column_stack(
            [self.center_px[0] + c * u - s * v, self.center_px[1] + s * u + c * v]
        )


def _model(
    p: np.ndarray, x: np.ndarray, y: np.ndarray, surround: tuple | None = None
) -> np.ndarray:
    cx, cy, m11, m12, m22, rho, black, w_in, w_out, sig = p[:_N_PARAMS]
    dx, dy = x - cx, y - cy
    mx = m11 * dx + m12 * dy
    my = m12 * dx + m22 * dy
    q = np.maximum(dx * mx + dy * my, 0.0)
    r = np.sqrt(q)
    n = np.sqrt(mx * mx + my * my)
    det = max(m11 * m22 - m12 * m12, 1e-12)
    g0 = det**-0.25  # the mean radius: the limit at the centre
    g = np.where(n > 1e-9 * g0, r / np.maximum(n, 1e-300), g0)
    sig = abs(sig) + 1e-3
    rho = abs(rho)
    s2 = 0.5 * sig * sig
    d_o = (1.0 - r) * g - s2 / g0
    d_i = (rho - r) * g - s2 / max(rho * g0, 1e-6)
    out = (black - w_out) * ndtr(d_o / sig) + (w_in - black) * ndtr(d_i / sig)
    k = _N_PARAMS
    if surround is None:
        out = out + w_out
    else:  # the white rectangle around the ring, and what lies beyond it
        theta, beyond = p[k], p[k + 1]
        k += 2
        inside = _rectangle(surround, theta, m11, m12, m22, dx, dy, sig)
        out = out + beyond + (w_out - beyond) * inside
    if p.size > k:  # a glare spot: amplitude, centre, sigma (``_with_glare``)
        ga, gx, gy, gs = p[k : k + 4]
        out = out + ga * np.exp(-((x - gx) ** 2 + (y - gy) ** 2) / (2.0 * gs * gs))
    return out


def _rectangle(
    surround: tuple, theta: float, m11: float, m12: float, m22: float, dx, dy, sig: float
) -> np.ndarray:
    """The blurred indicator of the white rectangle around the ring at offsets (dx, dy).

    ``surround`` (x0, y0, x1, y1): the rectangle in the ring's plane, in units of
    the outer radius, from the ring's centre. The ring's ellipse fixes the
    plane's affine image up to an in-plane turn, ``theta``; the blur is taken
    as round in the plane (the ring's mean radius scales it), which is close
    for the near-frontal views that tiny rings come from.
    """
    ev, evec = np.linalg.eigh(np.array([[m11, m12], [m12, m22]]))
    half = evec @ np.diag(np.sqrt(np.maximum(ev, 1e-12))) @ evec.T  # M^(1/2): image -> plane
    c, s = math.cos(theta), math.sin(theta)
    a11, a12 = c * half[0, 0] + s * half[1, 0], c * half[0, 1] + s * half[1, 1]
    a21, a22 = -s * half[0, 0] + c * half[1, 0], -s * half[0, 1] + c * half[1, 1]
    px, py = a11 * dx + a12 * dy, a21 * dx + a22 * dy
    sp = sig * math.sqrt(math.sqrt(max(ev[0] * ev[1], 1e-24)))  # px -> plane units
    x0, y0, x1, y1 = surround
    along_x = ndtr((x1 - px) / sp) - ndtr((x0 - px) / sp)
    return along_x * (ndtr((y1 - py) / sp) - ndtr((y0 - py) / sp))


def _surround_angle(x, y, z, center0, a0, surround) -> float:
    """A first in-plane turn of the rectangle: its short side's direction is where the
    surround is darkest (the bezel or ground beyond the nearest edge)."""
    dx, dy = x - center0[0], y - center0[1]
    r = np.hypot(dx, dy) / a0
    x0, y0, x1, y1 = surround
    near = min(-x0, -y0, x1, y1)
    sel = (r > 1.05) & (r < near + 0.8)
    if sel.sum() < 4:
        return 0.0
    wgt = np.maximum(z[sel].max() - z[sel], 0.0)
    phi = np.arctan2(dy[sel], dx[sel])
    # The dark mass's axis (angle doubled: both ends of the short side count alike).
    dark_axis = 0.5 * math.atan2(float(wgt @ np.sin(2 * phi)), float(wgt @ np.cos(2 * phi)))
    # The plane's short extent is along its y if the rectangle is wider than tall.
    short_is_y = (x1 - x0) >= (y1 - y0)
    return dark_axis - (math.pi / 2 if short_is_y else 0.0)


def fit_ring(
    L: np.ndarray,
    center0: tuple[float, float],
    semi_axes0: tuple[float, float],
    angle0_rad: float,
    inner_scale0: float,
    *,
    sigma0_px: float = 0.8,
    reach: float = 1.2,
    max_nfev: int = 60,
    sigma_prior: tuple[float, float] | None = None,
    black_prior: tuple[float, float] | None = None,
    inner_scale_fixed: float | None = None,
    glare: bool = False,
    glare_gain: float = 0.8,
    surround: tuple[float, float, float, float] | None = None,
) -> RingFit | None:
    """Fit the model to ``L`` (h, w) linear light, from a first guess of the outer ellipse.

    Only pixels within ``reach`` times the guessed outer ellipse are used (the
    ring and its quiet zone, not what lies beyond). None when the fit fails
    or leaves a degenerate ellipse; the caller judges the result.

    ``sigma_prior`` / ``black_prior``: (mean, sd) of the blur and the black, e.g.
    from the same ring in the last frames. A thin blurred band alone cannot tell
    a darker black and more blur from a wider band: the priors (weighted like a
    tenth of the pixels) keep that trade-off from running off.

    ``inner_scale_fixed``: rho held at this value (a model's inner/outer ratio)
    instead of fitted. A thin blurred band's width trades against its black
    (a greyer black and a wider band look alike), and with rho free that
    trade moves both ellipses: the outer out, the inner in. With rho known,
    the band's width is tied to the outline and only the black is left free.

    ``surround``: the white area the ring is drawn on (the screen's display
    area), (x0, y0, x1, y1) in the ring's plane in units of its outer radius,
    from its centre. When the area's edge is within a pixel or two of the
    ring (the largest ring a screen holds, seen from far away), the bezel or
    ground beyond it blurs into the band, and a model whose surround is all
    white reads the ring too large (measured: -15 % range at 7 px on the
    default rig). With it, the area's edge, its in-plane turn and the level
    beyond are modelled too, and the window reaches past the nearest edge.
    """
    L = np.asarray(L, dtype=np.float64)
    if L.ndim != 2:
        raise ValueError(f"L: expected (h, w), got shape {L.shape}")
    a0, b0 = (float(v) for v in semi_axes0)
    if not (a0 > 0.5 and b0 > 0.5):
        return None
    h, w = L.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    c, s = math.cos(angle0_rad), math.sin(angle0_rad)
    R = np.array([[c, -s], [s, c]])
    M0 = R @ np.diag([1 / a0**2, 1 / b0**2]) @ R.T
    dx, dy = xx - center0[0], yy - center0[1]
    q0 = M0[0, 0] * dx * dx + 2 * M0[0, 1] * dx * dy + M0[1, 1] * dy * dy
    if surround is not None:
        x0s, y0s, x1s, y1s = (float(v) for v in surround)
        if not (x0s < -1.0 < 1.0 < x1s and y0s < -1.0 < 1.0 < y1s):
            raise ValueError(f"surround must hold the ring (-1..1 both ways), got {surround}")
        # Past the nearest edge by about two blur widths, so the level beyond is seen.
        reach = max(reach, min(-x0s, -y0s, x1s, y1s) + 2.5 * sigma0_px / math.sqrt(a0 * b0))
    use = q0 < reach * reach
    x, y, z = xx[use], yy[use], L[use]
    if z.size < 3 * _N_PARAMS:
        return None
    ring = z[(q0[use] < 1.0) & (q0[use] > inner_scale0**2)]
    hole = z[q0[use] < (0.5 * inner_scale0) ** 2]
    outer = z[q0[use] > 1.05**2]
    if ring.size == 0 or outer.size == 0:
        return None
    black = float(np.percentile(ring, 10))
    w_out = float(np.percentile(outer, 70))
    w_in = float(hole.max()) if hole.size else w_out
    p0 = np.array(
        [
            center0[0],
            center0[1],
            M0[0, 0],
            M0[0, 1],
            M0[1, 1],
            inner_scale0,
            black,
            w_in,
            w_out,
            sigma0_px,
        ]
    )
    # Bounds keep the fit a ring: a band that vanishes (rho -> 1) would leave its black
    # free to run off, and a runaway ellipse would explain the surround instead.
    m_lo, m_hi = 0.25 / (a0 * a0), 4.0 / (b0 * b0)
    lo = np.array([center0[0] - a0, center0[1] - a0, m_lo, -m_hi, m_lo, 0.15, -0.05, 0.0, 0.0, 0.2])
    hi = np.array([center0[0] + a0, center0[1] + a0, m_hi, m_hi, m_hi, 0.92, 1.0, 1.5, 1.5, 3.0])
    if inner_scale_fixed is not None:
        if not 0.15 <= inner_scale_fixed <= 0.92:
            raise ValueError(f"inner_scale_fixed must be in [0.15, 0.92], got {inner_scale_fixed}")
    p0 = np.clip(p0, lo + 1e-9, hi - 1e-9)
    free = np.ones(_N_PARAMS, bool)
    if inner_scale_fixed is not None:
        free[5] = False
        p0[5] = float(inner_scale_fixed)
    priors = [(9, sigma_prior), (6, black_prior)]
    priors = [(i, pr) for i, pr in priors if pr is not None]
    w_prior = math.sqrt(0.1 * z.size) * _TYPICAL_RMS
    for i, (mu, _) in priors:
        p0[i] = min(max(mu, lo[i] + 1e-9), hi[i] - 1e-9)
    if surround is not None:
        th0 = _surround_angle(x, y, z, center0, math.sqrt(a0 * b0), surround)
        beyond0 = float(np.percentile(z[q0[use] > 1.1**2], 10)) if (q0[use] > 1.1**2).any() else 0.0
        p0 = np.concatenate([p0, [th0, min(max(beyond0, 1e-6), 1.5 - 1e-6)]])
        lo = np.concatenate([lo, [th0 - math.pi, 0.0]])
        hi = np.concatenate([hi, [th0 + math.pi, 1.5]])
        free = np.concatenate([free, [True, True]])
    n_ring = p0.size

    sol = _solve(p0, lo, hi, free, priors, w_prior, x, y, z, max_nfev, surround)
    if sol is None:
        return None
    p, res, nfev = sol
    glare_amp = 0.0
    if glare:
        # A specular spot on the glass brightens part of the band: the one-black
        # model then moves the outline toward or away from it (measured: 8-10 px
        # rings under the realistic degradation, range errors of -15..-24 %).
        # Seeded at the band's brightest excess over the ring-only fit, a
        # Gaussian spot is added; it is kept only if it explains much more.
        pg = _with_glare(p, lo, hi, x, y, res, a0, b0)
        if pg is not None:
            p0g, log, hig = pg
            freeg = np.concatenate([free, np.ones(4, bool)])
            solg = _solve(p0g, log, hig, freeg, priors, w_prior, x, y, z, max_nfev, surround)
            if solg is not None and _rms(solg[1]) < glare_gain * _rms(res):
                p, res, nfev = solg[0], solg[1], nfev + solg[2]
                glare_amp = float(p[n_ring])
    cx, cy, m11, m12, m22, rho, black, w_in, w_out, sig = (float(v) for v in p[:_N_PARAMS])
    M = np.array([[m11, m12], [m12, m22]])
    ev, evec = np.linalg.eigh(M)
    if not (np.all(np.isfinite(p)) and ev[0] > 0):
        return None
    a, b = 1.0 / math.sqrt(ev[0]), 1.0 / math.sqrt(ev[1])  # ev[0] smallest: the major axis
    ang = math.atan2(evec[1, 0], evec[0, 0])
    contrast = min(w_in, w_out) - black
    rms = _rms(res)
    return RingFit(
        center_px=(cx, cy),
        semi_axes_px=(a, b),
        angle_rad=ang,
        inner_scale=abs(rho),
        black=black,
        white_inner=w_in,
        white_outer=w_out,
        sigma_px=abs(sig),
        rms_rel=rms / contrast if contrast > 0 else math.inf,
        n_px=int(z.size),
        nfev=int(nfev),
        glare_amp=glare_amp,
    )


def _rms(res: np.ndarray) -> float:
    return math.sqrt(float(res @ res) / max(res.size, 1))


def _solve(
    p0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    free: np.ndarray,
    priors: list,
    w_prior: float,
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    max_nfev: int,
    surround: tuple | None = None,
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Least squares over the ``free`` parameters: (all parameters, pixel residuals, nfev)."""

    def full(q: np.ndarray) -> np.ndarray:
        if free.all():
            return q
        p = p0.copy()
        p[free] = q
        return p

    def residuals(q: np.ndarray) -> np.ndarray:
        p = full(q)
        res = _model(p, x, y, surround) - z
        if not priors:
            return res
        extra = [w_prior * (p[i] - mu) / sd for i, (mu, sd) in priors]
        return np.concatenate([res, extra])

    try:
        sol = least_squares(
            residuals,
            p0[free],
            bounds=(lo[free], hi[free]),
            method="trf",
            x_scale="jac",
            max_nfev=max_nfev,
            ftol=FIT_TOL,
            xtol=FIT_TOL,
        )
    except (ValueError, np.linalg.LinAlgError):
        return None
    return full(sol.x), sol.fun[: z.size], int(sol.nfev)


def _with_glare(
    p: np.ndarray,
    lo_ring: np.ndarray,
    hi_ring: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    res: np.ndarray,
    a0: float,
    b0: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Start values and bounds with a glare spot (amplitude, centre, sigma) appended,
    seeded at the largest positive excess (pixels brighter than the ring-only model)
    within the outer ellipse; None when nothing there is brighter than the model."""
    cx, cy, m11, m12, m22 = p[:5]
    dx, dy = x - cx, y - cy
    q = m11 * dx * dx + 2 * m12 * dx * dy + m22 * dy * dy
    excess = np.where(q < 1.1, -res, -np.inf)  # res = model - data: data brighter is < 0
    k = int(np.argmax(excess))
    if not excess[k] > 0:
        return None
    r = math.sqrt(a0 * b0)
    p0 = np.concatenate([p, [float(excess[k]), float(x[k]), float(y[k]), 0.25 * r + 0.5]])
    lo = np.concatenate([lo_ring, [0.0, cx - a0, cy - a0, 0.4]])
    hi = np.concatenate([hi_ring, [1.5, cx + a0, cy + a0, 0.6 * r + 0.5]])
    return np.clip(p0, lo + 1e-9, hi - 1e-9), lo, hi
