"""The link waits for the autopilot and notices when it goes silent: a pymavlink peer on
127.0.0.1 that streams a heartbeat (and PX4's telemetry), or does not."""

from __future__ import annotations

import importlib.util
import pathlib
import time

import numpy as np
import pytest

from dynmarker.geometry.transforms import make_T
from dynmarker.vehicles.base import TargetObservation
from dynmarker.vehicles.mavlink import MavlinkLinkError, MavlinkVehicle

_spec = importlib.util.spec_from_file_location(
    "mavlink_peer", pathlib.Path(__file__).parent / "mavlink_peer.py"
)
mavlink_peer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mavlink_peer)
AutopilotPeer = mavlink_peer.AutopilotPeer


def _link(peer, **kw) -> MavlinkVehicle:
    v = MavlinkVehicle(peer.url[len("mavlink:") :], autopilot_timeout_s=0.6, **kw)
    v.start(time.monotonic())
    return v


def test_no_heartbeat_is_an_error_naming_it_and_nothing_but_heartbeats_went_out():
    peer = AutopilotPeer(heartbeat=False)
    v = _link(peer, autopilot="ardupilot", control="landing-target")
    try:
        t0 = time.monotonic()
        with pytest.raises(MavlinkLinkError, match=r"no ardupilot heartbeat .* within 0.6 s"):
            v.wait_until_ready()
        assert 0.55 < time.monotonic() - t0 < 3.0
        time.sleep(0.1)
        assert {m.get_type() for m in peer.received} == {"HEARTBEAT"}
        assert v.autopilot_heartbeats_heard == 0 and v.stats.landing_targets_sent == 0
    finally:
        v.close()
        peer.close()


def test_heartbeat_makes_the_link_ready_and_its_loss_is_reported():
    peer = AutopilotPeer()
    v = _link(peer, autopilot="ardupilot", control="landing-target")
    try:
        assert v.wait_until_ready() < 0.6
        assert v.link_problem(time.monotonic()) is None
        peer.heartbeat = False
        deadline = time.monotonic() + 3.0
        problem = None
        while problem is None and time.monotonic() < deadline:
            time.sleep(0.05)
            problem = v.link_problem(time.monotonic())
        assert problem is not None and problem.startswith("autopilot heartbeat lost for")
        lost_s = float(problem.split("for ")[1].split(" s")[0])
        assert 0.6 <= lost_s < 1.5
        assert v.autopilot_heartbeats_heard >= 1
    finally:
        v.close()
        peer.close()


def test_px4_landing_target_needs_its_telemetry_before_it_is_ready():
    peer = AutopilotPeer("common", telemetry=False)
    v = _link(peer, autopilot="px4", control="landing-target")
    try:
        with pytest.raises(MavlinkLinkError, match="PX4 sent no ATTITUDE \\+ LOCAL_POSITION_NED"):
            v.wait_until_ready()
        # It did ask for the stream (SET_MESSAGE_INTERVAL), and sent no LANDING_TARGET.
        v.on_frame(TargetObservation(time.monotonic(), make_T(np.eye(3), [0, 0, 2.0])), None, 0.0)
        time.sleep(0.1)
        assert peer.of("COMMAND_LONG") and not peer.of("LANDING_TARGET")
        peer.telemetry = True
        assert v.wait_until_ready() < 0.6
    finally:
        v.close()
        peer.close()


def test_px4_velocity_control_needs_only_the_heartbeat():
    peer = AutopilotPeer("common", telemetry=False)
    v = _link(peer, autopilot="px4", control="velocity")
    try:
        assert v.wait_until_ready() < 0.6
    finally:
        v.close()
        peer.close()


def test_px4_telemetry_going_silent_is_a_link_problem_while_the_heartbeat_lives():
    peer = AutopilotPeer("common", telemetry=True)
    v = _link(peer, autopilot="px4", control="landing-target")
    try:
        assert v.wait_until_ready() < 0.6
        peer.telemetry = False  # heartbeats go on
        deadline = time.monotonic() + 3.0
        problem = None
        while problem is None and time.monotonic() < deadline:
            time.sleep(0.05)
            problem = v.link_problem(time.monotonic())
        assert problem is not None
        assert problem.startswith("PX4 ATTITUDE + LOCAL_POSITION_NED silent for")
    finally:
        v.close()
        peer.close()
