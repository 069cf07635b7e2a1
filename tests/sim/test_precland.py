"""The simulated autopilots' precision landing (``dynmarker.sim.precland``): frames,
lag compensation, descent gating, target timeout and search, final approach."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.geometry.transforms import rot_y, rot_z
from dynmarker.sim.precland import PrecisionLander, PrecLandParams

BODY_FRD, LOCAL_NED = 12, 1
CAM_FLU = np.array([0.04, 0.0, 0.06])


def test_px4_takes_local_ned_absolute_target_and_rejects_body_frd():
    pl = PrecisionLander("px4", CAM_FLU)
    assert not pl.on_landing_target(BODY_FRD, (0.1, 0.2, 2.0), 1, 0.0)
    assert pl.stats.targets_rejected == 1
    # Target at north 0.3, east 0.2 -> world x 0.3, y -0.2.
    assert pl.on_landing_target(LOCAL_NED, (0.3, 0.2, 0.0), 1, 0.0)
    np.testing.assert_allclose(pl.target_world_m, [0.3, -0.2])
    # position_valid = 0 is not a target for PX4 either.
    assert not pl.on_landing_target(LOCAL_NED, (0.3, 0.2, 0.0), 0, 0.1)
    assert pl.stats.targets_rejected == 2 and pl.stats.targets_used == 1


def test_ardupilot_body_frd_sight_adds_camera_offset_and_uses_pose_lag_ago():
    pl = PrecisionLander("ardupilot", CAM_FLU, PrecLandParams(lag_s=0.1))
    assert not pl.on_landing_target(LOCAL_NED, (0.0, 0.0, 2.0), 1, 0.0)  # wrong frame
    # yaw 90°: nose along world y
    pl.record_pose(0.0, np.array([1.0, 0.0, 2.0]), rot_z(math.pi / 2))
    pl.record_pose(0.1, np.array([5.0, 5.0, 2.0]), np.eye(3))  # now: must not be used
    # Camera sees the target 0.5 m ahead (FRD x) of the camera, 2 m below.
    assert pl.on_landing_target(BODY_FRD, (0.5, 0.0, 2.0), 1, 0.1)
    # Body origin -> target = 0.54 m along the nose (world +y at yaw 90°).
    np.testing.assert_allclose(pl.target_world_m, [1.0, 0.54], atol=1e-9)


def test_ardupilot_sight_is_rotated_by_the_tilted_body():
    pl = PrecisionLander("ardupilot", np.zeros(3), PrecLandParams(lag_s=0.0))
    # Pitched 10° nose down (FLU pitch +10°) straight above the target at 2 m: the
    # camera, fixed to the body, sees it ahead along the tilted body: FRD x = 2 sin 10°.
    pitch = math.radians(10.0)
    pl.record_pose(0.0, np.array([0.0, 0.0, 2.0]), rot_y(pitch))
    sight = (2.0 * math.sin(pitch), 0.0, 2.0 * math.cos(pitch))
    assert pl.on_landing_target(BODY_FRD, sight, 1, 0.0)
    np.testing.assert_allclose(pl.target_world_m, [0.0, 0.0], atol=1e-9)


def test_descends_only_near_the_target_and_holds_height_far_from_it():
    pl = PrecisionLander("px4", CAM_FLU, PrecLandParams(gain_per_s=1.0, max_speed_xy_mps=0.6))
    assert np.all(pl.velocity_world_mps(0.0, np.array([0.0, 0.0, 2.0])) == 0)  # no target yet
    pl.on_landing_target(LOCAL_NED, (0.0, 0.0, 0.0), 1, 0.0)
    far = pl.velocity_world_mps(0.1, np.array([1.0, 0.0, 2.0]))
    assert far[2] == 0.0 and far[0] == pytest.approx(-0.6)  # speed-limited approach
    near = pl.velocity_world_mps(0.1, np.array([0.05, 0.0, 2.0]))
    assert near[2] == pytest.approx(-0.25) and near[0] == pytest.approx(-0.05)


def test_target_timeout_holds_then_searches_upwards_and_a_new_target_resumes():
    pr = PrecLandParams(target_timeout_s=1.0, search_after_s=2.0, search_height_m=3.0)
    pl = PrecisionLander("px4", CAM_FLU, pr)
    pl.on_landing_target(LOCAL_NED, (0.0, 0.0, 0.0), 1, 0.0)
    p = np.array([0.0, 0.0, 2.0])
    assert pl.velocity_world_mps(0.5, p)[2] < 0  # descending while fresh
    np.testing.assert_allclose(pl.velocity_world_mps(1.5, p), [0, 0, 0])  # held
    assert pl.stats.target_timeouts == 1
    assert pl.velocity_world_mps(3.5, p)[2] == pytest.approx(0.2)  # search: climbs
    assert pl.velocity_world_mps(3.5, np.array([0.0, 0.0, 3.1]))[2] == 0.0  # up to its limit
    assert pl.stats.target_timeouts == 1  # one loss, counted once
    pl.on_landing_target(LOCAL_NED, (0.0, 0.0, 0.0), 1, 4.0)
    assert pl.velocity_world_mps(4.1, p)[2] < 0


def test_target_estimate_is_smoothed_with_its_time_constant():
    pl = PrecisionLander("px4", CAM_FLU, PrecLandParams(target_tau_s=0.3))
    pl.on_landing_target(LOCAL_NED, (0.0, 0.0, 0.0), 1, 0.0)  # the first one as is
    pl.on_landing_target(LOCAL_NED, (1.0, 0.0, 0.0), 1, 0.3)  # one tau later
    assert pl.target_world_m[0] == pytest.approx(1.0 - math.exp(-1.0))
    raw = PrecisionLander("px4", CAM_FLU, PrecLandParams(target_tau_s=0.0))
    raw.on_landing_target(LOCAL_NED, (0.0, 0.0, 0.0), 1, 0.0)
    raw.on_landing_target(LOCAL_NED, (1.0, 0.0, 0.0), 1, 0.3)
    assert raw.target_world_m[0] == 1.0


def test_final_approach_keeps_descending_without_targets():
    pl = PrecisionLander("px4", CAM_FLU, PrecLandParams(gain_per_s=1.0))
    pl.on_landing_target(LOCAL_NED, (0.1, 0.0, 0.0), 1, 0.0)
    v = pl.velocity_world_mps(0.1, np.array([0.0, 0.0, 0.2]))
    assert pl.stats.final_approach_t_s == 0.1
    v = pl.velocity_world_mps(10.0, np.array([0.0, 0.0, 0.2]))  # long after the last target
    assert v[2] == pytest.approx(-0.25) and v[0] == pytest.approx(0.1)


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="autopilot"):
        PrecisionLander("inav", CAM_FLU)
    with pytest.raises(ValueError, match="descent_mps"):
        PrecLandParams(descent_mps=0.0)
    with pytest.raises(ValueError, match="target_tau_s"):
        PrecLandParams(target_tau_s=-1.0)
