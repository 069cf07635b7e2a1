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


def _model(p: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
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
    out = w_out + (black - w_out) * ndtr(d_o / sig) + (w_in - black) * ndtr(d_i / sig)
    if p.size > _N_PARAMS:  # a glare spot: amplitude, centre, sigma (``_with_glare``)
        ga, gx, gy, gs = p[_N_PARAMS:]
        out = out + ga * np.exp(-((x - gx) ** 2 + (y - gy) ** 2) / (2.0 * gs * gs))
    return out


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

    sol = _solve(p0, lo, hi, free, priors, w_prior, x, y, z, max_nfev)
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
            solg = _solve(p0g, log, hig, freeg, priors, w_prior, x, y, z, max_nfev)
            if solg is not None and _rms(solg[1]) < glare_gain * _rms(res):
                p, res, nfev = solg[0], solg[1], nfev + solg[2]
                glare_amp = float(p[10])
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
        res = _model(p, x, y) - z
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
