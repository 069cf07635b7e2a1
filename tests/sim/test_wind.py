"""Dryden-type gusts: stationary standard deviation and correlation of each form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.sim.wind import DrydenWind, WindParams


def _series(params: WindParams, n: int, dt_s: float, seed: int = 3) -> np.ndarray:
    w = DrydenWind(params, np.random.default_rng(seed))
    out = np.empty((n, 3))
    for i in range(n):
        out[i] = w.step(dt_s)
    return out


def _autocorr(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


def test_gust_std_and_dryden_correlations():
    T, Tz, dt = 0.5, 0.25, 0.01
    p = WindParams(gust_std_mps=0.4, gust_std_z_mps=0.2, correlation_s=T, correlation_z_s=Tz)
    x = _series(p, 200_000, dt)[2000:]  # 2000 s, ~4000 correlation times
    lon, lat, ver = x[:, 0], x[:, 1], x[:, 2]
    assert lon.std() == pytest.approx(0.4, rel=0.05)
    assert lat.std() == pytest.approx(0.4, rel=0.05)
    assert ver.std() == pytest.approx(0.2, rel=0.05)
    assert abs(lon.mean()) < 0.03 and abs(lat.mean()) < 0.03
    lag = round(T / dt)
    # Longitudinal (first order): R(T) / R(0) = exp(-1).
    assert _autocorr(lon, lag) == pytest.approx(math.exp(-1), abs=0.04)
    # Transverse (Dryden second order): R(tau) = (1 - tau / 2T) exp(-tau / T): 0.184 at T,
    # and it goes negative past 2T, which a first-order gust never does.
    assert _autocorr(lat, lag) == pytest.approx(0.5 * math.exp(-1), abs=0.04)
    assert _autocorr(lat, 3 * lag) == pytest.approx(-0.5 * math.exp(-3), abs=0.03)
    assert _autocorr(ver, round(Tz / dt)) == pytest.approx(0.5 * math.exp(-1), abs=0.04)
    # Axes are independent.
    assert abs(np.corrcoef(lon, lat)[0, 1]) < 0.05


def test_longitudinal_axis_follows_the_mean_wind():
    p = WindParams(mean_mps=(0.0, 2.0, 0.0), gust_std_mps=0.3, correlation_s=0.5)
    x = _series(p, 100_000, 0.01)[2000:]
    assert x[:, 1].mean() == pytest.approx(2.0, abs=0.03)
    # Along the wind (world y) the gust is first order, across it (world x) second order.
    assert _autocorr(x[:, 1], 50) == pytest.approx(math.exp(-1), abs=0.05)
    assert _autocorr(x[:, 0], 50) == pytest.approx(0.5 * math.exp(-1), abs=0.05)


def test_no_gusts_is_the_mean_exactly_and_bad_params_are_refused():
    w = DrydenWind(WindParams(mean_mps=(0.3, -0.1, 0.0)), np.random.default_rng(0))
    for _ in range(10):
        assert w.step(0.005) == (0.3, -0.1, 0.0)
    with pytest.raises(ValueError, match="correlation_z_s"):
        WindParams(correlation_z_s=0.0)
    with pytest.raises(ValueError, match="mean_mps"):
        WindParams(mean_mps=(math.nan, 0.0, 0.0))
