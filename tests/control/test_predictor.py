import math

import numpy as np
import pytest

from dynmarker.control.predictor import RelativePosePredictor, yaw_of_T_cam_marker
from dynmarker.geometry.transforms import inv_T, make_T, rot_z

LATENCY = 0.1
FPS = 30.0


def _T_cam_marker(p, yaw):
    return inv_T(make_T(rot_z(yaw), np.asarray(p, float)))


def _command(t):
    """Piecewise-constant commanded velocity (marker frame) and yaw rate."""
    k = int(t / 0.5)
    u = np.array([0.4 * math.cos(k), 0.3 * math.sin(1.3 * k), 0.1 * (-1) ** k])
    return u, 0.3 * math.cos(0.7 * k)


def _truth(t, dt=1e-3):
    """Integrate the commands exactly (they switch on multiples of 0.5 s)."""
    p, yaw, s = np.array([0.5, -0.2, -2.0]), 0.1, 0.0
    while s < t - 1e-12:
        h = min(dt, t - s)
        u, r = _command(s)
        p = p + u * h
        yaw += r * h
        s += h
    return p, yaw


def test_prediction_bridges_the_video_delay_with_commanded_velocities():
    rng = np.random.default_rng(0)
    # commands are exact here, so little residual acceleration
    pred = RelativePosePredictor(
        pos_noise_m=0.005, yaw_noise_rad=0.01, accel_noise_mps2=0.1, yaw_accel_noise_radps2=0.1
    )
    truth_cache = {}

    def truth(t):
        key = round(t, 6)
        if key not in truth_cache:
            truth_cache[key] = _truth(t)
        return truth_cache[key]

    errs_pred, errs_naive, errs_yaw = [], [], []
    for i in range(1, 150):  # 5 s of frames
        t_cap = i / FPS
        now = t_cap + LATENCY  # the measurement arrives now
        # the commands flown up to now are known to the station
        for j in range(int(t_cap / 0.5), int(now / 0.5) + 1):
            t_j = j * 0.5
            if not pred._commands or pred._commands[-1][0] < t_j:
                u, r = _command(t_j)
                if t_j <= now:
                    pred.commanded(t_j, u, r)
        p, yaw = truth(t_cap)
        meas = _T_cam_marker(p + rng.normal(0, 0.005, 3), yaw + rng.normal(0, 0.01))
        assert pred.update(meas, t_cap)
        out = pred.predict(now)
        assert out.latency_s == pytest.approx(LATENCY)
        p_now, yaw_now = truth(now)
        if i > 30:
            errs_pred.append(np.linalg.norm(out.p_marker_cam_m - p_now))
            errs_naive.append(np.linalg.norm(p - p_now))
            errs_yaw.append(abs(out.yaw_rad - yaw_now))
            # the predicted transform agrees with the predicted state
            assert yaw_of_T_cam_marker(out.T_cam_marker) == pytest.approx(out.yaw_rad)
    rms = math.sqrt(np.mean(np.square(errs_pred)))
    naive = math.sqrt(np.mean(np.square(errs_naive)))
    assert rms < 0.006  # below the raw noise (8.7 mm rms in 3D)
    assert naive > 0.03  # the delay really matters here
    assert rms < 0.25 * naive
    assert max(errs_yaw) < 0.02


def test_without_commands_it_is_a_constant_velocity_filter():
    v = np.array([0.2, -0.1, 0.05])
    pred = RelativePosePredictor(pos_noise_m=0.002)
    p0 = np.array([0.0, 0.0, -1.5])
    for i in range(90):
        t = i / FPS
        pred.update(_T_cam_marker(p0 + v * t, 0.0), t)
    t_last = 89 / FPS
    out = pred.predict(t_last + LATENCY)
    assert out.v_marker_mps == pytest.approx(v, abs=0.01)
    assert out.p_marker_cam_m == pytest.approx(p0 + v * (t_last + LATENCY), abs=0.003)


def test_a_constant_command_can_be_given_to_predict():
    pred = RelativePosePredictor()
    pred.update(_T_cam_marker([0.0, 0.0, -2.0], 0.0), 1.0)
    out = pred.predict(1.2, np.array([0.5, 0.0, 0.0]), 0.5)
    assert out.p_marker_cam_m == pytest.approx([0.1, 0.0, -2.0])
    assert out.yaw_rad == pytest.approx(0.1)


def test_whycon_measurements_leave_yaw_alone():
    pred = RelativePosePredictor()
    pred.update(_T_cam_marker([0, 0, -2.0], 0.4), 0.0)
    for i in range(1, 10):
        pred.update(_T_cam_marker([0, 0, -2.0], 0.0), i / FPS, yaw_observable=False)
    assert pred.predict(0.5).yaw_rad == pytest.approx(0.4, abs=1e-9)


def test_old_measurements_are_ignored_and_misuse_is_reported():
    pred = RelativePosePredictor()
    with pytest.raises(ValueError, match="before the first update"):
        pred.predict(0.0)
    assert pred.update(_T_cam_marker([0, 0, -2.0], 0.0), 1.0)
    assert not pred.update(_T_cam_marker([1, 0, -2.0], 0.0), 0.5)
    with pytest.raises(ValueError, match="T_cam_marker"):
        pred.update(np.eye(3), 2.0)
    pred.commanded(1.0, np.zeros(3))
    with pytest.raises(ValueError, match="older"):
        pred.commanded(0.5, np.zeros(3))


def test_a_coarser_measurement_moves_the_estimate_less():
    """A beacon fix's own noise: fused with its standard deviation, not the filter's."""
    from dynmarker.geometry.transforms import make_T

    def T_at(x_m):
        # The camera at x_m in the marker frame, level above it at 5 m: p_cam = -p.
        return make_T(np.eye(3), np.array([-x_m, 0.0, 5.0]))

    fine, coarse = RelativePosePredictor(), RelativePosePredictor()
    for p in (fine, coarse):
        p.update(T_at(0.0), 0.0, yaw_observable=False)
    fine.update(T_at(0.5), 0.05, yaw_observable=False)
    coarse.update(T_at(0.5), 0.05, yaw_observable=False, pos_noise_m=(0.3, 0.3, 0.1))
    x_fine, x_coarse = fine.x[0], coarse.x[0]
    assert 0.2 < x_fine <= 0.5 and 0.0 < x_coarse < 0.05
    assert coarse.P[0, 0] > 3 * fine.P[0, 0]  # it learnt less
    with pytest.raises(ValueError, match="pos_noise_m"):
        coarse.update(T_at(0.5), 0.1, pos_noise_m=(0.3, -1.0, 0.1))
