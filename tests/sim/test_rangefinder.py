"""The simulated height report (DISTANCE_SENSOR): its readings, and what the station gets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dynmarker.control.altitude import HeightTracker
from dynmarker.control.attitude import AttitudeTracker
from dynmarker.sim.rangefinder import (
    ORIENTATION_DOWN,
    DistanceSensorMessage,
    Rangefinder,
    RangefinderParams,
)
from dynmarker.sim.telemetry import AttitudeMessage, AutopilotTelemetry, TelemetryParams
from dynmarker.sim.vehicle import Vehicle, VehicleParams, VelocityCommand
from dynmarker.station.sim_telemetry import deliver, range_sample


def _vehicle(z_m: float, v_z_mps: float = 0.0, seed: int = 0) -> Vehicle:
    v = Vehicle(np.array([0.0, 0.0, z_m]), 0.3, VehicleParams(command_timeout_s=1e9), seed=seed)
    v.command(VelocityCommand((0.5, 0.0, v_z_mps), 0.0))
    return v


def _fly(tel: AutopilotTelemetry, v: Vehicle, seconds: float, t0: float = 0.0):
    out = []
    for k in range(int(round(seconds / 0.005))):
        v.step(0.005)
        t = t0 + (k + 1) * 0.005
        out += [(t, m, v.body.pz, v.body.tilt_rad) for m in tel.on_physics(t, v)]
    return out


def test_reads_the_slant_range_at_its_rate_in_cm():
    p = TelemetryParams(
        rangefinder=RangefinderParams(noise_m=0.0, noise_frac=0.0, scale_bias_std=0.0, lag_s=0.0)
    )
    tel = AutopilotTelemetry(p, seed=2)
    v = _vehicle(7.0)
    got = [(t, m, z, tilt) for t, m, z, tilt in _fly(tel, v, 2.0)]
    ranges = [(t, m, z, tilt) for t, m, z, tilt in got if isinstance(m, DistanceSensorMessage)]
    atts = [m for _, m, _, _ in got if isinstance(m, AttitudeMessage)]
    assert len(ranges) == 40 and len(atts) == 100  # 20 Hz and 50 Hz on one link
    assert [m.t_arrival_s for _, m, _, _ in got] == sorted(m.t_arrival_s for _, m, _, _ in got)
    assert max(tilt for *_, tilt in ranges) > math.radians(2)  # it accelerates: tilted
    for _, m, z, tilt in ranges:
        assert m.orientation == ORIENTATION_DOWN
        assert (m.min_distance_cm, m.max_distance_cm) == (10, 4000)
        # Exact but for the centimetre: the slant range over flat ground.
        assert m.current_distance_cm == pytest.approx(100 * z / math.cos(tilt), abs=0.51)


def test_noise_lag_and_scale_error_are_the_sensors():
    rf = Rangefinder(RangefinderParams(lag_s=0.2, noise_m=0.0, noise_frac=0.0), seed=5)
    assert rf.scale_error != 1.0 and abs(rf.scale_error - 1.0) < 0.05
    v = _vehicle(5.0)
    rf.step(0.005, v)
    v.body.pz = 3.0  # a step down of 2 m: the reading follows with the lag
    for _ in range(int(0.2 / 0.005)):
        rf.step(0.005, v)
    cm, _, _ = rf.reading_cm(v)
    expected = (3.0 + 2.0 * math.exp(-1.0)) * rf.scale_error
    assert cm / 100 == pytest.approx(expected, abs=0.02)
    noisy = Rangefinder(RangefinderParams(scale_bias_std=0.0, lag_s=0.0), seed=1)
    v.body.roll = v.body.pitch = 0.0
    reads = np.array([noisy.reading_cm(v)[0] for _ in range(400)]) / 100
    assert reads.mean() == pytest.approx(3.0, abs=0.01)
    assert reads.std() == pytest.approx(0.01 + 0.005 * 3.0, rel=0.2)


def test_beyond_its_range_reads_no_return_and_a_faulty_one_reads_wrong():
    far = Rangefinder(RangefinderParams(max_m=20.0, scale_bias_std=0.0), seed=0)
    assert far.reading_cm(_vehicle(30.0))[0] == 2001
    wrong = Rangefinder(RangefinderParams(scale=2.5, noise_m=0.0, noise_frac=0.0), seed=0)
    wrong.scale_error = 1.0
    assert wrong.reading_cm(_vehicle(3.0))[0] == 750
    with pytest.raises(ValueError, match="min_m"):
        RangefinderParams(min_m=50.0)
    with pytest.raises(ValueError, match="scale"):
        RangefinderParams(scale=0.0)


def test_a_dead_sensor_goes_silent_and_the_station_calls_it_stale():
    p = TelemetryParams(rangefinder=RangefinderParams(stop_after_s=1.0))
    tel = AutopilotTelemetry(p, seed=3)
    att, height = AttitudeTracker(), None
    height = HeightTracker(att.clock)
    v = _vehicle(6.0)
    msgs = _fly(tel, v, 2.0)
    for _, m, _, _ in sorted(msgs, key=lambda e: e[1].t_arrival_s):
        deliver(att, m, m.t_arrival_s, height)
    ranges = [m for _, m, _, _ in msgs if isinstance(m, DistanceSensorMessage)]
    assert len(ranges) == 20  # 1 s at 20 Hz, then nothing
    assert max(m.t_arrival_s for m in ranges) < 1.05
    assert height.lookup(0.9).status == "ok"
    assert height.lookup(0.9).range_m == pytest.approx(6.0, abs=0.25)
    assert height.lookup(1.9).status == "stale"


def test_the_station_gets_the_reading_in_its_own_time():
    tel = AutopilotTelemetry(TelemetryParams(), seed=4)  # offset and drift per seed
    att = AttitudeTracker()
    height = HeightTracker(att.clock)
    v = _vehicle(9.0, v_z_mps=-0.4, seed=4)
    truth = {}
    events = []
    for k in range(1200):  # 6 s
        v.step(0.005)
        t = (k + 1) * 0.005
        truth[round(t, 3)] = v.body.pz / (math.cos(v.body.roll) * math.cos(v.body.pitch))
        events += [(m.t_arrival_s, m) for m in tel.on_physics(t, v)]
        if att.clock.timesync_due(t):
            events += [(m.t_arrival_s, m) for m in tel.timesync_request(t, t)]
        events.sort(key=lambda e: e[0])
        while events and events[0][0] <= t:
            arrival, m = events.pop(0)
            deliver(att, m, arrival, height)
    assert height.n_samples > 100 and height.n_invalid == 0
    look = height.lookup(5.5)
    # Within the scale error (1 %), the noise and the 50 ms lag at 0.4 m/s.
    assert look.status == "ok"
    assert look.range_m == pytest.approx(truth[5.5], rel=0.04)
    # Without a height tracker the report is dropped, not an error.
    deliver(att, DistanceSensorMessage(1, 100, 10, 4000, ORIENTATION_DOWN, 0.0), 0.0)
    s = range_sample(DistanceSensorMessage(2500, 731, 10, 4000, ORIENTATION_DOWN, 3.0))
    assert (s.t_autopilot_s, s.range_m, s.min_m, s.max_m) == (2.5, 7.31, 0.1, 40.0)


def test_out_of_range_readings_are_counted_and_aloft_only_when_the_truth_is_in_range():
    """The HIL test's check of the station's invalid count: readings on the ground and
    beyond the range are out of range; aloft is counted only for a reading out of range
    while the true range was well inside it (here a faulty sensor reading 100 times)."""
    quiet = {"noise_m": 0.0, "noise_frac": 0.0, "scale_bias_std": 0.0, "lag_s": 0.0}
    rf = Rangefinder(RangefinderParams(max_m=20.0, **quiet), seed=0)

    def read_at(z_m: float) -> int:
        v = _vehicle(z_m)
        rf.step(0.005, v)  # no lag: the sensor reads this height
        return rf.reading_cm(v)[0]

    assert read_at(0.0) == 0  # on the ground: below min_distance
    assert read_at(30.0) == 2001  # above the range: no return
    assert read_at(3.0) == 300  # a good reading
    assert (rf.n_sent, rf.n_out_of_range, rf.n_out_of_range_aloft) == (3, 2, 0)
    faulty = Rangefinder(RangefinderParams(scale=100.0, **quiet), seed=0)
    assert faulty.reading_cm(_vehicle(3.0))[0] == 4001
    assert (faulty.n_out_of_range, faulty.n_out_of_range_aloft) == (1, 1)
