"""What a vehicle link is: the run loop feeds it one observation per camera
frame, and it owns everything that reaches the autopilot.

A link is *safe by construction*: it sends nothing that moves the vehicle
unless control was asked for, never arms, never changes the flight mode,
and once put in the safe state it stays there (commands stop) until it is
closed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

#: What the station may send: nothing (perception only), LANDING_TARGET for the
#: autopilot's own precision landing, or body velocity setpoints from the PBVS.
ControlMode = Literal["none", "landing-target", "velocity"]
CONTROL_MODES: tuple[str, ...] = ("none", "landing-target", "velocity")


@dataclass(frozen=True)
class TargetObservation:
    """The result of one processed camera frame, as a vehicle link needs it.

    ``T_cam_marker`` (4, 4) is None when no marker was paired with a model in
    this frame (not seen, or the frame was ambiguous).
    """

    t_capture_s: float
    T_cam_marker: np.ndarray | None
    yaw_observable: bool = False
    target_size_m: float | None = None
    family: str | None = None


@dataclass(frozen=True)
class VelocityCommand:
    """A PBVS output in the camera frame: linear m/s (3,), angular rad/s (3,) or None."""

    v_cam_mps: np.ndarray
    omega_cam_radps: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = np.asarray(self.v_cam_mps, dtype=np.float64).ravel()
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"v_cam_mps: expected 3 finite values, got {self.v_cam_mps!r}")
        object.__setattr__(self, "v_cam_mps", v)
        if self.omega_cam_radps is not None:
            w = np.asarray(self.omega_cam_radps, dtype=np.float64).ravel()
            if w.shape != (3,) or not np.all(np.isfinite(w)):
                raise ValueError(
                    f"omega_cam_radps: expected 3 finite values, got {self.omega_cam_radps!r}"
                )
            object.__setattr__(self, "omega_cam_radps", w)


@dataclass
class VehicleStats:
    """Counters every link keeps, for the run summary and the tests."""

    frames: int = 0
    landing_targets_sent: int = 0
    setpoints_sent: int = 0
    hover_setpoints_sent: int = 0
    heartbeats_sent: int = 0
    safe_state_reason: str | None = None
    events: list[str] = field(default_factory=list)


@runtime_checkable
class Vehicle(Protocol):
    """A vehicle link. Times are station time (``time.monotonic()`` seconds)."""

    name: str
    stats: VehicleStats

    def start(self, now_s: float) -> None:
        """Open the link (and its background sender, if it has one)."""

    def on_frame(
        self, obs: TargetObservation, command: VelocityCommand | None, now_s: float
    ) -> None:
        """One processed frame. ``command`` None means hold (hover)."""

    def enter_safe_state(self, reason: str, now_s: float, *, critical: bool = True) -> None:
        """Stop commanding: hover setpoints if velocity control was on, no more
        LANDING_TARGET, tell the autopilot/GCS why (``critical``: a failure, not a
        normal end). Latched."""

    def close(self) -> None:
        """Stop the link. Idempotent."""
