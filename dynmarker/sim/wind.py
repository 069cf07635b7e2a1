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


class _FirstOrder:
    """Exact discretisation of an Ornstein-Uhlenbeck process with std ``std``."""

    __slots__ = ("std", "T", "x")

    def __init__(self, std: float, T_s: float, n0: float) -> None:
        self.std, self.T = std, T_s
        self.x = std * n0  # start in the stationary distribution

    def step(self, dt_s: float, n: float) -> float:
        phi = math.exp(-dt_s / self.T)
        self.x = phi * self.x + self.std * math.sqrt(1.0 - phi * phi) * n
        return self.x


class _Transverse:
    """Dryden's second-order form, two first-order stages; output std ``std``."""

    __slots__ = ("s1", "z2", "T")

    def __init__(self, std: float, T_s: float, n0: float) -> None:
        # Output variance = q / T; z1's variance = q / (2T): z1 std = std / sqrt(2).
        self.T = T_s
        self.s1 = _FirstOrder(std / math.sqrt(2.0), T_s, n0)
        # z2 (z1 low-passed again) starts at z1: not its stationary distribution,
        # a transient that dies out within a few T.
        self.z2 = self.s1.x

    def output(self) -> float:
        return SQRT3 * self.s1.x + (1.0 - SQRT3) * self.z2

    def step(self, dt_s: float, n: float) -> float:
        z1_old = self.s1.x
        z1 = self.s1.step(dt_s, n)
        # z2 follows z1 through 1/(1+Ts); z1 taken as its mid-step value.
        a = 1.0 - math.exp(-dt_s / self.T)
        self.z2 += a * (0.5 * (z1 + z1_old) - self.z2)
        return self.output()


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
        n = rng.standard_normal(3).tolist()
        self._lon = _FirstOrder(params.gust_std_mps, params.correlation_s, n[0])
        self._lat = _Transverse(params.gust_std_mps, params.correlation_s, n[1])
        self._ver = _Transverse(params.gust_std_z_mps, params.correlation_z_s, n[2])
        self.xyz = self._compose()

    def _compose(self) -> tuple[float, float, float]:
        u, v, w = self._lon.x, self._lat.output(), self._ver.output()
        c, s = self._c, self._s
        m = self._mean
        return (m[0] + c * u - s * v, m[1] + s * u + c * v, m[2] + w)

    def step(self, dt_s: float) -> tuple[float, float, float]:
        if self.on:
            n = self._rng.standard_normal(3).tolist()
            self._lon.step(dt_s, n[0])
            self._lat.step(dt_s, n[1])
            self._ver.step(dt_s, n[2])
            self.xyz = self._compose()
        return self.xyz

    @property
    def gust_xyz(self) -> tuple[float, float, float]:
        """The gust part only (wind minus the mean), m/s."""
        m = self._mean
        return (self.xyz[0] - m[0], self.xyz[1] - m[1], self.xyz[2] - m[2])
