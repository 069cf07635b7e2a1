"""A tracked 8 px ring on the default rig's realistic camera is kept (issue 14 item 2).

The perception bench's kept mode (acquired at twice the size, the camera backs away,
then holds at 8 px) on seeds the benchmark does not use. The counter side: with the
tracked fit's ray test applied up to 8 px (round 7's bound), the same frames lose
rings: the held-ratio fit reads a blurred 8 px ring a few percent small, so the rays,
meant for the 5 px ring a beacon's edge fitted as, judged real rings.
"""

import pytest

from dynmarker.bench import whycon_limits
from dynmarker.bench.perception_eval import DEGRADATIONS
from dynmarker.vision import whycon

SEEDS = (7, 9)


def _kept_8px(seed: int) -> float:
    return whycon_limits._rate_kept(whycon_limits._Rig(), 8.0, DEGRADATIONS["realistic"], 30, seed)


@pytest.mark.parametrize("seed", SEEDS)
def test_a_tracked_8px_ring_is_kept_on_the_realistic_camera(seed):
    assert _kept_8px(seed) >= 0.95


def test_the_ray_test_up_to_8px_drops_real_8px_rings(monkeypatch):
    monkeypatch.setattr(whycon, "TRACKED_RAYS_BELOW_PX", 8.0)
    rates = [_kept_8px(seed) for seed in SEEDS]
    assert min(rates) < 0.95, rates
