"""The paper's race: a marker changed on screen without updating a(t) gives a wrong pose.

Pure projection math: the displayed marker's corners are projected with a
pinhole camera, and the pose is solved against a model with a small DLT
homography decomposition written here (no OpenCV)."""

import numpy as np
import pytest

from dynmarker.control.marker_controller import MarkerController, MarkerControllerConfig
from dynmarker.control.timeline import MarkerTimeline
from dynmarker.geometry.camera import preset
from dynmarker.geometry.transforms import inv_T, make_T, rot_z
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard

CAM = preset("640x480")
TABLET = ScreenGeometry(width_px=2048, height_px=1536, px_per_mm=2048 / 197.0)


def _corners_m(spec: ArucoBoard) -> np.ndarray:
    model = spec.model_3d()
    return np.concatenate([model.corners_marker_m[i] for i in spec.ids])  # (4N, 3)


def _project(T_cam_marker: np.ndarray, p_marker: np.ndarray) -> np.ndarray:
    p_cam = p_marker @ T_cam_marker[:3, :3].T + T_cam_marker[:3, 3]
    uv1 = (p_cam / p_cam[:, 2:3]) @ CAM.K.T
    return uv1[:, :2]


def _solve_height_m(model_xy_m: np.ndarray, image_px: np.ndarray) -> float:
    """Planar pose from a DLT homography: returns the marker's depth t_z (metres)."""
    n = np.column_stack([image_px, np.ones(len(image_px))]) @ np.linalg.inv(CAM.K).T
    rows = []
    for (x, y), (u, v, _) in zip(model_xy_m, n, strict=True):
        rows.append([-x, -y, -1, 0, 0, 0, u * x, u * y, u])
        rows.append([0, 0, 0, -x, -y, -1, v * x, v * y, v])
    H = np.linalg.svd(np.asarray(rows))[2][-1].reshape(3, 3)
    lam = 1.0 / np.linalg.norm(H[:, 0])
    t = lam * H[:, 2]
    return float(abs(t[2]))


def _camera_above(height_m: float, x_m: float = 0.02, yaw: float = 0.3) -> np.ndarray:
    return inv_T(make_T(rot_z(yaw), np.array([x_m, -0.01, -height_m])))


def test_halving_the_displayed_marker_without_updating_a_t_doubles_the_height():
    cfg = MarkerControllerConfig(
        switch_distance_m=1.2,
        min_dwell_s=0.0,
        min_change_interval_s=0.0,
        allow_unilateral_steering=True,
    )
    ctrl = MarkerController(CAM, TABLET, cfg)
    for i in range(20):
        ctrl.update(0.8, 0.05 * i)
    ctrl.set_steering(scale=0.5)  # the opt-in unilateral mode: display only
    cmd = ctrl.update(0.8, 2.0)
    assert cmd.displayed_spec.marker_length_mm == pytest.approx(cmd.model_spec.marker_length_mm / 2)
    T = _camera_above(1.0)
    image = _project(T, _corners_m(cmd.displayed_spec))
    # the station solves with the model a(t), which was not updated
    h_virtual = _solve_height_m(_corners_m(cmd.model_spec)[:, :2], image)
    assert h_virtual == pytest.approx(2.0, rel=1e-6)
    # with the displayed model the same image gives the true height
    assert _solve_height_m(_corners_m(cmd.displayed_spec)[:, :2], image) == pytest.approx(1.0)


def test_the_timeline_never_pairs_a_frame_across_the_change():
    big = ArucoBoard(ids=(0,), marker_length_mm=100.0)
    half = ArucoBoard(ids=(25,), marker_length_mm=50.0)  # a genuine change to half the size
    t0, tb, tc = 1.0, 1.030, 1.042
    tl = MarkerTimeline("timeline", frame_period_s=1 / 30, margin_s=0.008)
    tl.commanded(0, big, 0.0)
    tl.displayed(0, 0.03, 0.04)
    tl.commanded(1, half, t0)
    tl.displayed(1, tb, tc)
    T = _camera_above(1.0)
    latest_commanded_wrong = 0
    paired = 0
    for k in range(60):
        t_cap = 0.5 + k / 60  # frames straddling the change
        shown = half if t_cap >= tb else big
        image = _project(T, _corners_m(shown))
        res = tl.lookup(t_cap, t_cap + 0.1)
        if not res.ambiguous:
            paired += 1
            assert _solve_height_m(_corners_m(res.model_spec)[:, :2], image) == pytest.approx(1.0)
        naive = half if t_cap >= t0 else big  # no timing logic: the latest commanded model
        if abs(_solve_height_m(_corners_m(naive)[:, :2], image) - 1.0) > 0.1:
            latest_commanded_wrong += 1
    assert paired >= 58
    assert latest_commanded_wrong >= 1  # the race is real: these frames are between t0 and tb
