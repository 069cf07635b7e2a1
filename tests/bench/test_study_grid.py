"""dynmarker-bench study's grid: keys from sim's options and the scenario, typed values, and
tasks that rebuild exactly the scenario ``sim --mode fast --seed S --flags`` flies."""

from __future__ import annotations

import dataclasses

import pytest

from dynmarker.bench import study_grid as g
from dynmarker.sim.scenarios import scenario
from dynmarker.station.sim_cli import scenario_from_args


def test_values_are_typed_by_sim_options_and_scenario_fields():
    grid = g.parse_grid(
        [
            "start_height_m=2.5,6",
            "strategy=dynamic,static_aruco",
            "id_banks=false",
            "wind.gust_std_mps=0.2",
            "image.jpeg_quality=none,60",
            "screen=tablet",
        ]
    )
    assert grid == {
        "start_height_m": [2.5, 6.0],
        "strategy": ["dynamic", "static_aruco"],
        "id_banks": [False],
        "wind.gust_std_mps": [0.2],
        "image.jpeg_quality": [None, 60],
        "screen": ["tablet"],
    }
    conds = g.conditions(grid)
    assert len(conds) == 2 * 2 * 2
    # The first key varies slowest.
    assert [c["start_height_m"] for c in conds] == [2.5] * 4 + [6.0] * 4
    # The identity of a condition does not depend on the order of its keys.
    assert g.condition_key(conds[0]) == g.condition_key(dict(reversed(list(conds[0].items()))))


@pytest.mark.parametrize(
    "item, words",
    [
        ("magic_m=3", ["unknown key", "'magic_m'", "start_height_m", "wind.gust_std_mps"]),
        ("video=true", ["how sim runs", "valid keys"]),
        ("port=8080", ["how sim runs"]),
        ("strategy=dynamic,hover", ["bad value 'hover'", "dynamic", "static_whycon"]),
        ("start_height_m=2.5,high", ["bad value 'high'", "number"]),
        ("start_height_m=nan", ["finite"]),
        ("start_height_m", ["KEY=V1,V2"]),
        ("id_banks=maybe", ["true or false"]),
        ("strategy=dynamic,dynamic", ["given twice"]),
    ],
)
def test_bad_grid_items_get_a_clear_error(item, words):
    with pytest.raises(g.GridError) as exc:
        g.parse_grid([item])
    for w in words:
        assert w in str(exc.value)


def test_a_key_twice_and_both_attitude_spellings_are_refused():
    with pytest.raises(g.GridError, match="twice"):
        g.parse_grid(["strategy=dynamic", "strategy=static_aruco"])
    with pytest.raises(g.GridError, match="same thing"):
        g.parse_grid(["attitude=none", "no_attitude=true"])


def test_a_value_sim_or_the_scenario_refuses_fails_before_any_landing():
    conds = g.conditions(g.parse_grid(["hover_height_m=1,50"]))
    with pytest.raises(g.GridError, match="hover-height-m must be in"):
        g.check_conditions(conds, seed=0)
    conds = g.conditions(g.parse_grid(["wind.gust_std_mps=0.1,-1"]))
    with pytest.raises(g.GridError, match="must be >= 0"):
        g.check_conditions(conds, seed=0)
    g.check_conditions(conds[:1], seed=0)  # the good one passes


def sim_scenario(seed: int, *argv: str):
    """The scenario ``dynmarker-station sim --seed seed argv`` flies."""
    args = g.sim_parser().parse_args(["--seed", str(seed), *argv])
    return scenario_from_args(args)


@pytest.mark.parametrize("seed", [0, 7])
def test_a_task_rebuilds_the_scenario_sim_flies(seed):
    cond = {"start_height_m": 6.0, "screen": "tablet", "strategy": "static_aruco"}
    task = g.make_task(cond, seed)
    # What the worker does (one_landing): the seed's instance, then the overrides.
    rebuilt = scenario(task["scenario"]).sample(seed).with_overrides(**task["overrides"])
    expected = sim_scenario(seed, "--start-height-m", "6", "--screen", "tablet")
    assert rebuilt == expected
    assert rebuilt.start_height_m == 6.0 and rebuilt.hover_height_m == 6.0  # as sim does
    assert rebuilt.start_yaw_deg == scenario("default").sample(seed).start_yaw_deg  # seed's own
    assert task["strategy"] == "static_aruco" and task["timing"] == "timeline"
    assert task["id_banks"] is True and task["attitude"] == "telemetry"


def test_scenario_fields_and_nested_fields_are_set_exactly_after_sampling():
    cond = {"scenario": "paper", "video_latency_s": 0.25, "wind.gust_std_mps": 0.3}
    task = g.make_task(cond, 3)
    sc = scenario("paper").sample(3).with_overrides(**task["overrides"])
    assert sc.video_latency_s == 0.25
    assert sc.wind.gust_std_mps == 0.3
    # The rest of the wind is the seed's draw (the mean wind).
    assert sc.wind.mean_mps == scenario("paper").sample(3).wind.mean_mps
    assert set(task["overrides"]) == {"video_latency_s", "wind"}
    assert task["scenario"] == "paper"


def test_attitude_keys_reach_the_pipeline():
    assert g.make_task({"no_attitude": True}, 0)["attitude"] == "none"
    assert g.make_task({"attitude": "none"}, 0)["attitude"] == "none"
    assert g.make_task({"timing": "none", "id_banks": False}, 0)["timing"] == "none"
    # No condition: the scenario's plain instance, sim's defaults.
    t = g.make_task({}, 4)
    assert t["overrides"] == {} and t["strategy"] == "dynamic"


def test_every_scalar_scenario_field_is_a_key():
    from dynmarker.sim.scenarios import Scenario

    ks = g.keys()
    for f in dataclasses.fields(Scenario):
        if f.name in ("name", "seed", "image", "wind", "vehicle"):
            continue
        assert f.name in ks, f.name
    assert "image.sensor.readout_s" in ks and "vehicle.tau_s" in ks
    assert ks["start_height_m"].kind == "sim"  # sim's flag wins: its checks and hover rule
