"""The simulated autopilot's telemetry into the station: both sim drivers use this.

The world (``dynmarker.sim.telemetry``) emits MAVLink-like ATTITUDE, TIMESYNC and
DISTANCE_SENSOR messages with their arrival times; the driver delivers each at
its arrival and this turns it into what the station's ``AttitudeTracker`` and
``HeightTracker`` take, exactly as the MAVLink link does with a real autopilot
(``dynmarker.vehicles.mavlink``): only the message fields and the station's own
arrival time cross over.
"""

from __future__ import annotations

from dynmarker.control.altitude import HeightTracker, RangeSample
from dynmarker.control.attitude import AttitudeSample, AttitudeTracker
from dynmarker.sim.rangefinder import DistanceSensorMessage
from dynmarker.sim.telemetry import AttitudeMessage, TimesyncMessage


def range_sample(msg: DistanceSensorMessage) -> RangeSample:
    """DISTANCE_SENSOR's fields (cm, autopilot ms) as the station's reading (m, s)."""
    return RangeSample(
        msg.time_boot_ms / 1000.0,
        msg.current_distance_cm / 100.0,
        msg.min_distance_cm / 100.0,
        msg.max_distance_cm / 100.0,
    )


def deliver(
    tracker: AttitudeTracker, msg, now_s: float, height: HeightTracker | None = None
) -> None:
    """One telemetry message reaches the station at ``now_s`` (a height report is
    dropped when there is no ``height`` tracker to take it)."""
    if isinstance(msg, AttitudeMessage):
        sample = AttitudeSample(msg.time_boot_ms / 1000.0, msg.roll_rad, msg.pitch_rad, msg.yaw_rad)
        tracker.on_sample(sample, now_s)
    elif isinstance(msg, TimesyncMessage):
        tracker.clock.on_timesync(msg.ts1_ns / 1e9, msg.tc1_ns / 1e9, now_s)
    elif isinstance(msg, DistanceSensorMessage):
        if height is not None:
            height.on_sample(range_sample(msg), now_s)
    else:
        raise TypeError(f"not a telemetry message: {type(msg).__name__}")
