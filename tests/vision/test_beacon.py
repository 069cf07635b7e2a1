"""The beacon detector on real rendered frames (the rig's realistic camera).

Quick versions of the bench's measurements: the 1000-frame false-fix count and
the acquisition ranges are measured by ``dynmarker-bench perception --only
acquisition``, not here.
"""

import math

import numpy as np
import pytest

from dynmarker.bench import acquisition as acq
from dynmarker.sim.vehicle import screen_pose
from dynmarker.sim.world import CameraRig, DisplayHistory
from dynmarker.vision.beacon import BeaconDetector, BeaconDetectorConfig, BeaconTiming


@pytest.fixture(scope="module")
def default_rig():
    return acq._setup("default", "beacon")


def test_beacon_gives_a_correct_bearing_at_10_m(default_rig):
    sc, camera, screen, fut = default_rig
    results = [acq.trial(sc, camera, screen, fut, 10.0, seed) for seed in range(3)]
    assert [r["ok"] for r in results] == [True, True, True]
    assert all(r["wrong"] == 0 and r["t_s"] <= 1.0 for r in results)


def _hover(default_rig, p_world_m, config: BeaconDetectorConfig | None = None):
    """A still hover at ``p_world_m`` over the beacon (seed 1): rig, history, flight, detector."""
    sc, camera, screen, fut = default_rig
    rig = CameraRig(camera, screen, screen_pose(), sc.image, seed=1)
    history = DisplayHistory(screen)
    history.add(0.0, 1, fut.spec)
    flight = acq._Flight(np.array(p_world_m, float), np.zeros(3), 0.0, 0.0, 0.5, 0.0)
    timing = BeaconTiming(sc.image.sensor.readout_s, sc.image.sensor.exposure_max_s)
    return rig, history, flight, BeaconDetector(camera, timing, config)


def test_fix_has_bearing_angles(default_rig):
    fut = default_rig[3]
    # Hover 8 m up, 1 m east of the screen: the screen is left of the image centre.
    rig, history, flight, det = _hover(default_rig, [1.0, 0.0, 8.0])
    fix = None
    t_end = 0.02
    while fix is None and t_end < 1.2:
        exp = rig.expose(flight.T_world_cam(t_end), history, t_end)
        fix = det.detect(exp.image, exp.t_mid_s, 0.0, fut.spec.code, fut.spec.chip_ms / 1000)
        t_end += 1 / 30
    assert fix is not None
    # Camera x is world x: the screen at world x = 0 is 1 m to the camera's -x, 8 m down.
    assert fix.angle_x_rad == pytest.approx(math.atan2(-1.0, 8.0), abs=0.005)
    assert fix.angle_y_rad == pytest.approx(0.0, abs=0.005)
    assert np.linalg.norm(fix.bearing_cam) == pytest.approx(1.0)


def test_wrong_code_gives_no_fix(default_rig):
    """The blinking is there, but not the expected code: never a fix."""
    sc, camera, screen, fut = default_rig
    rig = CameraRig(camera, screen, screen_pose(), sc.image, seed=2)
    history = DisplayHistory(screen)
    history.add(0.0, 1, fut.spec)
    flight = acq._Flight(np.array([0.5, 0.3, 10.0]), np.array([0.2, 0.0, 0.0]), 0.3, 0.02, 0.5, 0.0)
    det = BeaconDetector(
        camera, BeaconTiming(sc.image.sensor.readout_s, sc.image.sensor.exposure_max_s)
    )
    complement = "".join("1" if c == "0" else "0" for c in fut.spec.code)
    fixes = 0
    for k in range(45):
        t_end = 0.02 + k / 30
        exp = rig.expose(flight.T_world_cam(t_end), history, t_end, *flight.motion_cam(t_end))
        fixes += det.detect(exp.image, exp.t_mid_s, 0.0, complement, 0.125) is not None
    assert fixes == 0


def test_no_false_fix_on_moving_ground_but_weakened_detector_fires():
    full = acq.false_fixes("default", "beacon", 150, seed=3)
    weak = acq.false_fixes(
        "default", "beacon", 150, seed=3, beacon_config=BeaconDetectorConfig(check_code=False)
    )
    assert full == {"frames": 150, "false_fixes": 0}
    assert weak["frames"] == 150 and weak["false_fixes"] >= 10


def test_bad_input_is_a_clear_error(default_rig):
    _, camera, _, _ = default_rig
    det = BeaconDetector(camera)
    with pytest.raises(ValueError, match="expected"):
        det.detect(np.zeros((4, 4, 4, 4), np.uint8), 0.0, None)
    with pytest.raises(ValueError, match="schedule"):
        det.detect(np.zeros((48, 64), np.uint8), 0.0, 0.0)


def test_label_runs_are_the_rows_of_each_nonzero_label():
    from dynmarker.vision.beacon import _label_runs

    rl = np.array([0, 1, 1, -1, -1, 0, 1, 1, 1, 0], dtype=np.int8)
    assert _label_runs(rl, 0, 10) == [(1, 3, 1), (3, 5, -1), (6, 9, 1)]
    # clipped to the overlap's rows
    assert _label_runs(rl, 2, 7) == [(2, 3, 1), (3, 5, -1), (6, 7, 1)]
    assert _label_runs(rl, 4, 4) == []
    # every row of a run has its label, and no labelled row is left out
    runs = _label_runs(rl, 0, 10)
    covered = {r: lab for a, b, lab in runs for r in range(a, b)}
    assert covered == {r: int(rl[r]) for r in range(10) if rl[r] != 0}


def _fixes_with_biased_schedule(default_rig, bias_s: float, search_s: float, t_end_s: float):
    """Fixes over a hover at 10 m when the station's beacon times are ``bias_s`` late."""
    fut = default_rig[3]
    config = BeaconDetectorConfig(offset_search_s=search_s)
    rig, history, flight, det = _hover(default_rig, [0.5, 0.0, 10.0], config)
    fixes, t = 0, 0.02
    while t < t_end_s:
        exp = rig.expose(flight.T_world_cam(t), history, t)
        fixes += det.detect(exp.image, exp.t_mid_s, bias_s, fut.spec.code, 0.125) is not None
        t += 1 / 30
    return fixes, det.time_offset_s


def test_a_latency_belief_45_ms_off_is_found_by_the_offset_search(default_rig):
    """Frame times 45 ms early against the beacon's schedule (an unconfirmed latency
    prior): without the search the code fit fails throughout; with it the detector
    steps to an offset of the right sign and gives fixes."""
    assert _fixes_with_biased_schedule(default_rig, 0.045, 0.0, 3.0) == (0, 0.0)
    fixes, offset_s = _fixes_with_biased_schedule(default_rig, 0.045, 0.075, 3.0)
    assert fixes >= 20
    assert offset_s in (pytest.approx(0.025), pytest.approx(0.05))


def test_offset_schedule_alternates_outwards_and_rejects_bad_steps():
    from dynmarker.vision.beacon import _offset_schedule

    assert _offset_schedule(0.05, 0.025) == pytest.approx([0.0, -0.025, 0.025, -0.05, 0.05])
    assert _offset_schedule(0.0, 0.025) == [0.0]
    with pytest.raises(ValueError, match="offset_step_s"):
        _offset_schedule(0.05, 0.0)
