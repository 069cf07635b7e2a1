"""The beacon observation: a levelled bearing scaled to the reported height."""

import math

import numpy as np
import pytest

from dynmarker.geometry.camera import preset
from dynmarker.geometry.transforms import rot_x
from dynmarker.station.beacon_observer import BeaconObserver, ground_point_level


def test_ground_point_from_bearing_and_height():
    # Straight down from a level camera: the point is height_m along z.
    p = ground_point_level(np.array([0.0, 0.0, 1.0]), np.eye(3), 12.0)
    assert p == pytest.approx([0.0, 0.0, 12.0])
    # A camera tilted 10 deg about x sees the ground point straight below at -10 deg.
    tilt = math.radians(10.0)
    R_lcam_cam = rot_x(tilt)
    b = R_lcam_cam.T @ np.array([0.0, 0.0, 1.0])
    assert ground_point_level(b, R_lcam_cam, 5.0) == pytest.approx([0.0, 0.0, 5.0])
    # A ray 45 deg off the vertical lands as far to the side as it is high.
    b = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)
    assert ground_point_level(b, np.eye(3), 3.0) == pytest.approx([3.0, 0.0, 3.0])
    assert ground_point_level(np.array([0.0, 1.0, -0.1]), np.eye(3), 3.0) is None
    with pytest.raises(ValueError, match="height_m"):
        ground_point_level(b, np.eye(3), 0.0)


def test_no_beacon_on_screen_no_observation():
    obs = BeaconObserver(preset("640x480"))
    img = np.full((480, 640), 128, np.uint8)
    assert obs.observe(img, 0.0, 1, None, None) is None
    assert obs.n_fixes == 0
