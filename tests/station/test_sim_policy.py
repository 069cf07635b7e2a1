"""Fast-mode landings under the display policy's rules (issue 15 items 6 and 10)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dynmarker.protocol.events import ChangeUnconfirmed, DisplayDisconnected, ShowDisplayed
from dynmarker.sim.scenarios import scenario
from dynmarker.station.pipeline import DisplayLinkState, PipelineConfig
from dynmarker.station.sim_fast import FastSim, SimOptions

FREEZE_S = (8.0, 12.0)  # seed 4 switches WhyCon -> board at 8.4 s (about 0.9 m up)


def _frozen_landing(hold: bool):
    sc = scenario("default").sample(4).with_overrides(camera="320x240", max_time_s=30.0)
    sim = FastSim(sc, SimOptions(pipeline=PipelineConfig(hold_unconfirmed=hold)))
    # The display freezes: its socket stays open but nothing goes either way.
    for link in (sim.to_display, sim.to_station):
        link.params = replace(link.params, down_intervals_s=(FREEZE_S,))
    res = sim.run()
    return res


def _height_m(res, t_s: float) -> float:
    frames = res.metrics.frames
    i = int(np.argmin([abs(f.t_capture_s - t_s) for f in frames]))
    return frames[i].p_world_m[2]


def test_a_frozen_display_across_a_change_holds_descent_then_lands():
    res = _frozen_landing(hold=True)
    s = res.summary
    policy = [r for r in res.log.records if r["type"] == "display_policy"]
    assert [r["event"] for r in policy] == ["ChangeUnconfirmed"]
    t_unconfirmed = policy[0]["t_s"]
    assert FREEZE_S[0] < t_unconfirmed < FREEZE_S[1]
    # From the report until the display answers again, the vehicle holds its height.
    z0, z1 = _height_m(res, t_unconfirmed + 0.3), _height_m(res, FREEZE_S[1])
    assert abs(z1 - z0) < 0.05, (z0, z1)
    assert s["landed"] and s["unsafe_descents"] == 0 and s["wrong_model_poses"] == 0


def test_without_the_hold_the_vehicle_descends_through_the_unconfirmed_change():
    # The same freeze with the policy's hold off: the WhyCon poses (named by their bank)
    # keep the descent going while the board change is unconfirmed (issue 15 item 10).
    res = _frozen_landing(hold=False)
    policy = [r for r in res.log.records if r["type"] == "display_policy"]
    t_unconfirmed = policy[0]["t_s"]
    z0, z1 = _height_m(res, t_unconfirmed + 0.3), _height_m(res, FREEZE_S[1])
    assert z0 - z1 > 0.2, (z0, z1)


def test_link_state_holds_for_an_unconfirmed_change_until_named_or_acked():
    st = DisplayLinkState()
    assert st.descent_allowed
    st.on_event(ChangeUnconfirmed(5, t0_s=10.0, t_s=11.0))
    assert not st.descent_allowed and st.unconfirmed == (5, 10.0)
    st.on_named_detection(4)  # a detection of the old config confirms nothing
    assert not st.descent_allowed
    st.on_named_detection(5)  # the detection names the change: it is on screen
    assert st.descent_allowed
    st.on_event(ChangeUnconfirmed(6, t0_s=12.0, t_s=13.0))
    st.on_event(ShowDisplayed(0, 6, 12.0, None, 12.05, 12.06, 0.05, 0.06, 0.0, 0.002, 3))
    assert st.descent_allowed
    st.on_event(DisplayDisconnected("tablet", "s1", 14.0))
    assert not st.descent_allowed and st.display_down_since_s == 14.0
    off = DisplayLinkState(hold_unconfirmed=False)
    off.on_event(ChangeUnconfirmed(5, t0_s=10.0, t_s=11.0))
    assert off.descent_allowed
