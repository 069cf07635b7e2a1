"""The plain-float helpers agree with numpy's matrix products."""

from __future__ import annotations

import numpy as np
import pytest

from dynmarker.geometry import vec3
from dynmarker.geometry.transforms import R_to_rotvec, make_T, rotvec_to_R


@pytest.mark.parametrize("seed", range(5))
def test_helpers_match_numpy(seed):
    rng = np.random.default_rng(seed)
    R = rotvec_to_R(rng.normal(size=3))
    t = rng.normal(size=3)
    a, b = rng.normal(size=3), rng.normal(size=3)
    Rm, tv = vec3.split_T(make_T(R, t))
    np.testing.assert_allclose(np.array(Rm), R, atol=0)
    np.testing.assert_allclose(tv, t, atol=0)
    np.testing.assert_allclose(vec3.mat_vec(Rm, tuple(a)), R @ a, atol=1e-15)
    np.testing.assert_allclose(vec3.matT_vec(Rm, tuple(a)), R.T @ a, atol=1e-15)
    R2 = rotvec_to_R(rng.normal(size=3))
    Rm2, _ = vec3.split_T(make_T(R2, t))
    np.testing.assert_allclose(np.array(vec3.mat_matT(Rm, Rm2)), R @ R2.T, atol=1e-15)
    np.testing.assert_allclose(vec3.cross(tuple(a), tuple(b)), np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(vec3.rotvec(Rm), R_to_rotvec(R), atol=1e-12)


def test_saturated_caps_the_norm_only_when_longer():
    assert vec3.saturated((3.0, 4.0, 0.0), 10.0) == (3.0, 4.0, 0.0)
    np.testing.assert_allclose(vec3.saturated((3.0, 4.0, 0.0), 1.0), (0.6, 0.8, 0.0))


def test_rotvec_near_pi_and_identity():
    assert vec3.rotvec(((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))) == (0.0, 0.0, 0.0)
    R = rotvec_to_R(np.array([0.0, 0.0, np.pi - 1e-8]))
    np.testing.assert_allclose(np.abs(vec3.rotvec(tuple(map(tuple, R)))), [0, 0, np.pi], atol=1e-6)
