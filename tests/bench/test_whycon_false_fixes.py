"""WhyCon gives no fix on moving textured ground, on seeds the benchmark does not use.

The acquisition bench's ``false_fixes`` (the default rig's realistic camera over
ground with no screen in view, 2-6 m, 0.5-1.5 m/s) on seed 31 (the bench runs
seed 0). The counter fires: a detector with its ground tests weakened (no
small-ring contrast floor, no model fit, loose ratio and residual, contrast 4)
gives dozens of fixes on the same frames.
"""

from dynmarker.bench import acquisition as acq

WEAK = dict(
    min_contrast=4.0,
    small_below_px=0.0,
    fit_below_px=0.0,
    accept_ratio_tolerance=0.3,
    max_fit_rms_px=1.0,
)


def test_no_whycon_fix_on_moving_ground_other_seed():
    assert acq.false_fixes("default", "whycon", 200, seed=31) == {"frames": 200, "false_fixes": 0}


def test_weakened_whycon_gives_false_fixes_on_the_same_frames():
    weak = acq.false_fixes("default", "whycon", 200, seed=31, whycon_options=WEAK)
    assert weak["frames"] == 200 and weak["false_fixes"] >= 10
