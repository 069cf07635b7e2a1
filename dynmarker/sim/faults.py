"""Faults the fast mode can inject (issue 8): what breaks, and when, in station time.

Each field off by default; ``Faults()`` is a healthy run. The world applies
them: display disconnects and never-acking displays on the virtual network,
lost/duplicated/reordered/delayed messages on its links, video freezes and
dropped frames on the camera link, a jump of the display's clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Faults:
    #: The display connection is down over [t, t + duration): both directions drop.
    disconnect_at_s: float | None = None
    disconnect_for_s: float = 2.0
    #: The display shows configs but never sends ``ack displayed``.
    never_ack: bool = False
    #: Station <-> display message faults (both directions).
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    extra_delay_s: float = 0.0
    #: The video freezes over [t, t + d): no frames reach the station.
    video_freeze_at_s: float | None = None
    video_freeze_for_s: float = 1.0
    #: The lens is blinded over [t, t + d) (glare, a splash, a leg in front of it):
    #: frames still reach the station, but show nothing (a uniform grey image).
    camera_blind_at_s: float | None = None
    camera_blind_for_s: float = 1.0
    #: Probability a camera frame is lost on the video link.
    frame_drop: float = 0.0
    #: The display's clock jumps by ``clock_jump_s`` at this instant.
    clock_jump_at_s: float | None = None
    clock_jump_s: float = 0.5
    #: Real-time mode only: the station's display server stops at this instant and
    #: starts again (same port and token) ``station_restart_for_s`` later; the agent
    #: reconnects by itself. (In fast mode a restart of the server is a disconnect.)
    station_restart_at_s: float | None = None
    station_restart_for_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "frame_drop"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        for name in (
            "disconnect_at_s",
            "video_freeze_at_s",
            "camera_blind_at_s",
            "clock_jump_at_s",
            "station_restart_at_s",
            "clock_jump_s",
        ):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v}")
        for name in (
            "disconnect_for_s",
            "video_freeze_for_s",
            "camera_blind_for_s",
            "extra_delay_s",
            "station_restart_for_s",
        ):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be a finite number, got {getattr(self, name)}")
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    @property
    def any(self) -> bool:
        return self != Faults()


#: Named fault classes for ``dynmarker-bench faults``. From the default start the
#: WhyCon -> ArUco switch and the first rescales happen 3-8 s into the landing,
#: so the timed faults are placed across them.
FAULT_CLASSES: dict[str, Faults] = {
    "none": Faults(),
    "display_disconnect": Faults(disconnect_at_s=4.0, disconnect_for_s=3.0),
    "display_never_acks": Faults(never_ack=True),
    "message_loss": Faults(loss=0.2),
    "message_duplicate": Faults(duplicate=0.3),
    "message_reorder": Faults(reorder=0.3),
    "message_delay": Faults(extra_delay_s=0.15),
    "video_freeze": Faults(video_freeze_at_s=5.0, video_freeze_for_s=1.0),
    "frame_drop": Faults(frame_drop=0.2),
    "display_clock_jump": Faults(clock_jump_at_s=4.0, clock_jump_s=0.5),
}
