"""``--vehicle none``: no vehicle at all — perception and marker control only.

Hold a camera over the tablet and watch the marker switch and scale: the
quickest real-world test. The link only counts and remembers what it was told.
"""

from __future__ import annotations

import logging

from dynmarker.vehicles.base import TargetObservation, VehicleStats, VelocityCommand

log = logging.getLogger(__name__)


class NoVehicle:
    name = "none"

    def __init__(self) -> None:
        self.stats = VehicleStats()
        self.last_command: VelocityCommand | None = None

    def start(self, now_s: float) -> None:
        pass

    def on_frame(
        self, obs: TargetObservation, command: VelocityCommand | None, now_s: float
    ) -> None:
        if self.stats.safe_state_reason is not None:
            return
        self.stats.frames += 1
        self.last_command = command

    def enter_safe_state(self, reason: str, now_s: float, *, critical: bool = True) -> None:
        if self.stats.safe_state_reason is None:
            self.stats.safe_state_reason = reason
            self.stats.events.append(f"safe state: {reason}")
            log.log(logging.WARNING if critical else logging.INFO, "safe state: %s", reason)
        self.last_command = None

    def close(self) -> None:
        pass
