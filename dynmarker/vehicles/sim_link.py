"""``--vehicle sim``: a dry-run link. It computes exactly what the MAVLink link
would send for every frame (LANDING_TARGET fields, velocity setpoints, hover in
the safe state) and keeps them, but sends nothing anywhere.

Use it to check a camera, a calibration and a recorded run end to end before
a flight; replay compares its messages frame by frame.
"""

from __future__ import annotations

import logging

import numpy as np

from dynmarker.vehicles import landing_target as lt
from dynmarker.vehicles.base import CONTROL_MODES, TargetObservation, VehicleStats, VelocityCommand

log = logging.getLogger(__name__)

#: Dry runs have no telemetry: the PX4 conversion assumes a level vehicle at the
#: local origin, heading north (so LOCAL_NED equals the body FRD line of sight).
LEVEL_AT_ORIGIN = lt.VehicleAttitude(0.0, 0.0, 0.0, np.zeros(3))


class DryRunVehicle:
    name = "sim"

    def __init__(
        self,
        *,
        autopilot: str = "ardupilot",
        control: str = "none",
        mount: lt.CameraMount | None = None,
        max_speed_mps: float | None = 1.0,
    ) -> None:
        if autopilot not in lt.AUTOPILOTS:
            raise ValueError(f"unknown autopilot {autopilot!r}; known: {', '.join(lt.AUTOPILOTS)}")
        if control not in CONTROL_MODES:
            raise ValueError(f"unknown control {control!r}; known: {', '.join(CONTROL_MODES)}")
        self.autopilot = autopilot
        self.control = control
        self.mount = mount or lt.CameraMount()
        self.max_speed_mps = max_speed_mps
        self.stats = VehicleStats()
        #: What would have been sent for the last frame: a LandingTargetFields,
        #: a VelocitySetpoint, or None.
        self.last_message: lt.LandingTargetFields | lt.VelocitySetpoint | None = None
        #: The attitude the PX4 conversion uses (a replay sets the recorded one).
        self.attitude: lt.VehicleAttitude = LEVEL_AT_ORIGIN
        self.last_attitude: lt.VehicleAttitude | None = None

    def start(self, now_s: float) -> None:
        pass

    def on_frame(
        self, obs: TargetObservation, command: VelocityCommand | None, now_s: float
    ) -> None:
        self.last_message = None
        self.last_attitude = None
        if self.stats.safe_state_reason is not None:
            if self.control == "velocity":
                self.last_message = lt.hover_setpoint(self.autopilot)
            return
        self.stats.frames += 1
        if self.control == "landing-target" and obs.T_cam_marker is not None:
            t_usec = int(round(obs.t_capture_s * 1e6))
            kw = {"yaw_observable": obs.yaw_observable, "target_size_m": obs.target_size_m}
            if self.autopilot == "ardupilot":
                msg = lt.ardupilot_landing_target(obs.T_cam_marker, t_usec, self.mount, **kw)
            else:
                msg = lt.px4_landing_target(
                    obs.T_cam_marker, t_usec, self.mount, self.attitude, **kw
                )
                self.last_attitude = self.attitude
            self.last_message = msg
            self.stats.landing_targets_sent += 1
        elif self.control == "velocity":
            if command is None or obs.T_cam_marker is None:
                sp = lt.hover_setpoint(self.autopilot)
            else:
                sp = lt.velocity_setpoint(
                    command.v_cam_mps,
                    self.mount,
                    self.autopilot,
                    omega_cam_radps=command.omega_cam_radps if obs.yaw_observable else None,
                    roll_rad=self.attitude.roll_rad,
                    pitch_rad=self.attitude.pitch_rad,
                    max_speed_mps=self.max_speed_mps,
                )
                self.last_attitude = self.attitude
            self.last_message = sp
            self.stats.setpoints_sent += 1
            self.stats.hover_setpoints_sent += int(sp.is_hover)

    def enter_safe_state(self, reason: str, now_s: float, *, critical: bool = True) -> None:
        if self.stats.safe_state_reason is None:
            self.stats.safe_state_reason = reason
            self.stats.events.append(f"safe state: {reason}")
            log.log(logging.WARNING if critical else logging.INFO, "safe state: %s", reason)
        self.last_message = (
            lt.hover_setpoint(self.autopilot) if self.control == "velocity" else None
        )

    def close(self) -> None:
        pass
