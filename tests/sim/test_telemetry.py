"""The simulated autopilot's ATTITUDE/TIMESYNC stream: rate, clock, latency, angles, and
what the station's tracker makes of it (it must recover the clock it is never told)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.control.attitude import AttitudeTracker
from dynmarker.sim.telemetry import AutopilotTelemetry, TelemetryParams, mavlink_angles
from dynmarker.sim.vehicle import Vehicle, VehicleParams, VelocityCommand
from dynmarker.station.sim_telemetry import deliver


def _flying(seed: int = 0) -> Vehicle:
    v = Vehicle(np.array([0.0, 0.0, 2.0]), 0.9, VehicleParams(command_timeout_s=1e9), seed=seed)
    v.command(VelocityCommand((0.6, -0.4, 0.0), 0.3))
    return v


def test_stream_rate_clock_latency_and_angles():
    p = TelemetryParams(
        noise_deg=0.0, bias_std_deg=0.0, clock_offset_s=100.0, drift_ppm=50.0, rangefinder=None
    )
    tel = AutopilotTelemetry(p, seed=1)
    v = _flying()
    msgs, truth = [], []
    for k in range(400):  # 2 s at 200 Hz
        v.step(0.005)
        t = (k + 1) * 0.005
        out = tel.on_physics(t, v)
        msgs += out
        truth += [(t, mavlink_angles(v.R_world_body))] * len(out)
    assert len(msgs) == 100  # 50 Hz
    arrivals = [m.t_arrival_s for m in msgs]
    assert arrivals == sorted(arrivals)
    for m, (t, (roll, pitch, yaw)) in zip(msgs, truth, strict=True):
        assert m.time_boot_ms == math.floor((t * (1 + 50e-6) + 100.0) * 1000)
        assert p.latency_s <= m.t_arrival_s - t <= p.latency_s + 4 * p.jitter_s + 0.02
        assert (m.roll_rad, m.pitch_rad) == pytest.approx((roll, pitch), abs=1e-12)
        assert math.remainder(m.yaw_rad - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert max(abs(m.roll_rad) + abs(m.pitch_rad) for m in msgs) > math.radians(3)


def test_timesync_answer_and_a_dead_link():
    tel = AutopilotTelemetry(TelemetryParams(clock_offset_s=50.0, drift_ppm=0.0, jitter_s=0.0))
    (ans,) = tel.timesync_request(3.0, 3.0)
    assert ans.ts1_ns == 3_000_000_000
    assert ans.tc1_ns == round((3.0 + 0.010 + 50.0) * 1e9)
    assert ans.t_arrival_s == pytest.approx(3.02)
    dead = AutopilotTelemetry(TelemetryParams(stop_after_s=1.0, answer_timesync=False))
    v = _flying()
    assert dead.timesync_request(0.5, 0.5) == []
    assert dead.on_physics(0.5, v) and not dead.on_physics(1.5, v)


def test_the_station_recovers_the_autopilot_clock_and_the_attitude():
    tel = AutopilotTelemetry(TelemetryParams(), seed=4)  # offset, drift and bias per seed
    tracker = AttitudeTracker()
    v = _flying(seed=4)
    events = []  # (arrival, message): what the driver would deliver
    truth = {}
    for k in range(1200):  # 6 s
        v.step(0.005)
        t = (k + 1) * 0.005
        truth[round(t, 3)] = mavlink_angles(v.R_world_body)
        events += [(m.t_arrival_s, m) for m in tel.on_physics(t, v)]
        if tracker.clock.timesync_due(t):
            events += [(m.t_arrival_s, m) for m in tel.timesync_request(t, t)]
        events.sort(key=lambda e: e[0])
        while events and events[0][0] <= t:
            arrival, m = events.pop(0)
            deliver(tracker, m, arrival)
    true_offset = tel.autopilot_time_s(6.0) - 6.0
    assert tracker.clock.source == "timesync"
    assert tracker.clock.offset_s == pytest.approx(true_offset, abs=0.002)
    got = tracker.lookup(5.5)
    roll, pitch, _ = truth[5.5]
    # Within the estimator's bias and noise (0.2 deg and 0.05 deg per axis, 4 sigma).
    assert got.status == "ok"
    assert got.roll_rad == pytest.approx(roll, abs=math.radians(0.8))
    assert got.pitch_rad == pytest.approx(pitch, abs=math.radians(0.8))
