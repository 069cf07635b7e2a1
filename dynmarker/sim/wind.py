"""Wind for the simulator: a steady mean plus Dryden-type gusts, world frame, m/s.

The Dryden model (MIL-F-8785C) shapes white noise into turbulence with two
forms of spectrum:

* longitudinal (along the mean wind): first order,
  ``H(s) = 1 / (1 + T s)``;
* transverse (across it, and vertical): second order,
  ``H(s) = (1 + sqrt(3) T s) / (1 + T s)^2``,

with ``T = L / V`` (turbulence scale length over airspeed). A hovering
multirotor has no airspeed to speak of, so ``T`` is given directly as a
correlation time (``WindParams.correlation_s``, ``correlation_z_s``).

The transverse filter is realised with two first-order stages,
``z1 = w / (1 + T s)``, ``z2 = z1 / (1 + T s)``, output
``sqrt(3) z1 + (1 - sqrt(3)) z2`` (which is exactly the form above). For
white noise of intensity q the longitudinal output has variance q / (2T) and
the transverse one q / T; the noise is scaled so that each axis has the
stationary standard deviation asked for. State is kept as plain floats: the
physics steps at 200 Hz and numpy's per-call overhead on 3-vectors is most of
its cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True)
class WindParams:
    """Steady mean and gusts, m/s; correlation times in seconds (Dryden T = L / V)."""

    mean_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0  # stationary standard deviation of each horizontal axis
    gust_std_z_mps: float = 0.0
    correlation_s: float = 2.0  # horizontal: how long one gust lasts
    correlation_z_s: float = 1.0  # vertical gusts are shorter (smaller scale length near ground)

    def __post_init__(self) -> None:
        if self.gust_std_mps < 0 or self.gust_std_z_mps < 0:
            raise ValueError("gust standard deviations must be >= 0")
        if not self.correlation_s > 0:
            raise ValueError(f"correlation_s must be > 0, got {self.correlation_s}")
        if not self.correlation_z_s > 0:
            raise ValueError(f"correlation_z_s must be > 0, got {self.correlation_z_s}")
        if len(self.mean_mps) != 3 or not all(math.isfinite(m) for m in self.mean_mps):
            raise ValueError(f"mean_mps must be 3 finite numbers, got {self.mean_mps!r}")


class DrydenWind:
    """Mean + Dryden gusts; ``step(dt_s)`` advances, ``xyz`` is the wind now (world, m/s).

    The longitudinal axis is the mean wind's horizontal direction (world x
    when there is no mean wind); the transverse axis is horizontal across it.
    """

    def __init__(self, params: WindParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        mx, my, mz = (float(m) for m in params.mean_mps)
        self._mean = (mx, my, mz)
        h = math.hypot(mx, my)
        self._c, self._s = (mx / h, my / h) if h > 1e-9 else (1.0, 0.0)
        self.on = params.gust_std_mps != 0 or params.gust_std_z_mps != 0
        # Stage-1 standard deviations: the longitudinal output is its stage 1; a
        # transverse output has variance q / T, twice its stage 1's q / (2T).
        s_h, s_z = params.gust_std_mps, params.gust_std_z_mps
        self._std1 = (s_h, s_h / math.sqrt(2.0), s_z / math.sqrt(2.0))
        self._T = (params.correlation_s, params.correlation_s, params.correlation_z_s)
        self._dt_s: float | None = None
        n = rng.standard_normal(3).tolist()
        # Stage 1 starts in its stationary distribution; stage 2 starts at stage 1
        # (a transient that dies out within a few T).
        self._z1 = [self._std1[i] * n[i] for i in range(3)]
        self._z2 = list(self._z1)
        self.xyz = self._compose()

    def _coefficients(self, dt_s: float) -> None:
        # Exact OU update for stage 1 (phi, noise gain); exact first-order lag for stage 2.
        self._dt_s = dt_s
        phis = [math.exp(-dt_s / T) for T in self._T]
        self._phi = phis
        self._k = [s * math.sqrt(1.0 - f * f) for s, f in zip(self._std1, phis, strict=True)]
        self._a2 = [1.0 - f for f in phis]

    def _compose(self) -> tuple[float, float, float]:
        z1, z2 = self._z1, self._z2
        u = z1[0]
        v = SQRT3 * z1[1] + (1.0 - SQRT3) * z2[1]
        w = SQRT3 * z1[2] + (1.0 - SQRT3) * z2[2]
        c, s = self._c, self._s
        m = self._mean
        return (m[0] + c * u - s * v, m[1] + s * u + c * v, m[2] + w)

    def step(self, dt_s: float) -> tuple[float, float, float]:
        if not self.on:
            return self.xyz
        if dt_s != self._dt_s:
            self._coefficients(dt_s)
        n = self._rng.standard_normal(3).tolist()
        z1, z2, phi, k, a2 = self._z1, self._z2, self._phi, self._k, self._a2
        for i in (0, 1, 2):
            old = z1[i]
            z1[i] = phi[i] * old + k[i] * n[i]
            # Stage 2 follows stage 1 (taken at its mid-step value) through 1 / (1 + T s).
            z2[i] += a2[i] * (0.5 * (z1[i] + old) - z2[i])
        self.xyz = self._compose()
        return self.xyz

    @property
    def gust_xyz(self) -> tuple[float, float, float]:
        """The gust part only (wind minus the mean), m/s."""
        m = self._mean
        return (self.xyz[0] - m[0], self.xyz[1] - m[1], self.xyz[2] - m[2])
