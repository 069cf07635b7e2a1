"""The wrong-model counter fires: a naive station without id banks measures frames
with the wrong config, and the simulator's ground truth (what the world's
DisplayHistory had on screen at the true capture time) catches every one.

Run through the ``dynmarker-station sim`` command itself, in fast mode.
"""

from __future__ import annotations

import json
import math

from dynmarker.station.cli import station_main
from dynmarker.station.runlog import read_log


def sim(tmp_path, capsys, *flags: str) -> tuple[dict, list[dict]]:
    argv = ["sim", "--mode", "fast", "--json", "--no-plot", "--out", str(tmp_path), *flags]
    rc = station_main(argv)
    summary = json.loads(capsys.readouterr().out)
    assert rc == (0 if summary["landed"] else 1)
    frames = [r for r in read_log(tmp_path) if r["type"] == "frame"]
    return summary, frames


def test_naive_timing_without_banks_gives_wrong_poses_and_they_are_counted(tmp_path, capsys):
    # The default scenario as is (no --seed): deterministic, 3 wrong poses at the
    # last ArUco resize before touchdown when this was written.
    s, frames = sim(tmp_path, capsys, "--timing", "none", "--no-id-banks")
    assert (s["timing"], s["id_banks"]) == ("none", False)
    assert s["wrong_model_poses"] > 0
    wrong = [f for f in frames if f["wrong_model"]]
    assert len(wrong) == s["wrong_model_poses"]
    for f in wrong:
        # Paired with a config the world was not showing at the true capture time ...
        assert f["paired"] is not None and f["paired"] != f["on_screen"]
        # ... and measured with it: a pose, but the wrong one (the wrong marker size
        # scales the distance), not a missing detection.
        assert f["detected"] and f["est_p_world_m"] is not None
        z_true, z_est = f["p_world_m"][2], f["est_p_world_m"][2]
        assert abs(z_est - z_true) > 0.05 * z_true, f
    # The right pairings of the same run are good poses (so the test is not trivial).
    right = [f for f in frames if f["paired"] is not None and not f["wrong_model"]]
    assert len(right) > 10 * len(wrong)
    errs = [math.dist(f["p_world_m"], f["est_p_world_m"]) for f in right[-40:]]
    assert max(errs) < 0.1


def test_banks_and_the_timeline_give_no_wrong_pose_on_the_same_run(tmp_path, capsys):
    s, frames = sim(tmp_path, capsys, "--timing", "timeline")
    assert (s["timing"], s["id_banks"]) == ("timeline", True)
    assert s["wrong_model_poses"] == 0
    assert not any(f["wrong_model"] for f in frames)
    assert s["frames_with_pose"] > 0.8 * s["frames"]
