"""The dynamic marker controller: which family the display shows, and at which size.

A table-driven state machine (h11 style). The states are the marker families;
``TRANSITIONS`` maps (state, event) to the next state and is the only place a
family change is decided. Guards only decide which event fires:

* NEAR: the distance estimate stayed below the switch distance for
  ``confirm_s`` and ``min_consecutive`` estimates in a row;
* FAR: it stayed above the exit distance (switch distance + hysteresis) as long
  (showing WhyCon with the beacon enabled: above ``beacon_enter_m``, where the
  ring is too small to be resolved reliably);
* LOST: no estimate for ``lost_timeout_s`` (re-acquire with the long-range marker);

and no event is acted on before the state has been held for ``min_dwell_s``.
So one noisy estimate never flips the family.

Sizes follow the paper's rule m = 2·h·tan(s·φ_half) (see
``dynmarker.geometry.size_rule`` for why φ is the half view), clamped to the
screen minus the quiet zone, quantised on a geometric ladder with hysteresis;
every command is rate-limited by ``min_change_interval_s`` so the display is
never flooded. A board marker smaller than the screen gets neighbours of the
same board (one coordinate frame). Ids and WhyCon ratios come from
``IdBanks`` so that consecutive configs name themselves; with ``id_banks``
off every config of a family uses the same ids and the same WhyCon ratio, so
a frame paired with the wrong config of that family gives a wrong pose (the
wrong size), not a missing detection — what a station without banks risks.

Opt-in unilateral steering (``allow_unilateral_steering``): the displayed spec
is rotated / offset / scaled while the model spec — what the station pairs
frames with, a(t) — stays unchanged, which steers the vehicle by the marker
alone (paper, section II.D and V).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from dynmarker.control.family_choice import Candidate, Choice, best_marker
from dynmarker.control.id_banks import BankKey, IdBanks
from dynmarker.geometry.camera import CameraModel
from dynmarker.geometry.size_rule import (
    largest_square_marker_mm,
    marker_size_m,
    switch_distance_m,
)
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ARUCO_DICTIONARIES, ArucoBoard, Beacon, WhyCon


class MarkerState(StrEnum):
    BEACON = "beacon"
    WHYCON = "whycon"
    ARUCO = "aruco"


class MarkerEvent(StrEnum):
    NEAR = "near"
    FAR = "far"
    LOST = "lost"
    #: Beacon only: a distance estimate below ``beacon_exit_m`` (WhyCon will be seen).
    ACQUIRED = "acquired"


# (state, event) -> next state. Every family change the controller can make
# lives here and nowhere else; a pair that is missing means "stay".
TRANSITIONS: dict[tuple[MarkerState, MarkerEvent], MarkerState] = {
    (MarkerState.WHYCON, MarkerEvent.NEAR): MarkerState.ARUCO,
    (MarkerState.ARUCO, MarkerEvent.FAR): MarkerState.WHYCON,
    (MarkerState.ARUCO, MarkerEvent.LOST): MarkerState.WHYCON,
}

#: With ``beacon_acquire``: the blinking beacon (only a screen shows it) acquires from
#: far away and whenever WhyCon is lost; WhyCon takes over once the beacon's distance
#: says the ring will be seen.
BEACON_TRANSITIONS: dict[tuple[MarkerState, MarkerEvent], MarkerState] = {
    **TRANSITIONS,
    (MarkerState.BEACON, MarkerEvent.ACQUIRED): MarkerState.WHYCON,
    (MarkerState.WHYCON, MarkerEvent.LOST): MarkerState.BEACON,
    # WhyCon seen, but farther than it is resolved reliably (``beacon_enter_m``).
    (MarkerState.WHYCON, MarkerEvent.FAR): MarkerState.BEACON,
}

#: WhyCon quiet zone per side as a fraction of the outer diameter (as in specs.WhyCon).
_WHYCON_QUIET = 0.1
#: Shrinks screen-filling sizes a hair so rounding never makes them not fit.
_FIT_SLACK = 0.999


@dataclass(frozen=True)
class MarkerControllerConfig:
    """Settings of the marker controller; defaults are safe for a tablet and a 640x480 camera.

    Distances in metres, times in seconds, sizes in millimetres or pixels as named.
    """

    #: Below this distance the ArUco board is used. None: derived from camera and screen
    #: (where the largest board marker still spans ``side_margin × min_side_px``).
    switch_distance_m: float | None = None
    #: Back to WhyCon only above switch distance × (1 + hysteresis_frac).
    hysteresis_frac: float = 0.15
    #: The ArUco dictionary of the boards (any name of dynmarker.markers.dictionaries:
    #: OpenCV's predefined ones, AprilTag, or a registered custom file).
    aruco_dictionary: str = "DICT_4X4_100"
    #: Smallest image side the ArUco detector reads reliably (perception: ~14 px for 4x4).
    min_side_px: float = 14.0
    #: Safety factor on min_side_px for the derived switch distance.
    side_margin: float = 2.0
    confirm_s: float = 0.3
    min_consecutive: int = 3
    min_dwell_s: float = 1.0
    lost_timeout_s: float = 1.0
    #: Scale factor s of the size rule for the ArUco marker, 0 < s <= 1.
    aruco_s: float = 0.5
    #: Geometric size step: consecutive ladder sizes differ by this fraction.
    size_step: float = 0.125
    #: Hysteresis of the size ladder, in steps.
    size_hysteresis_steps: float = 0.3
    #: Smallest marker cell on the screen, in screen pixels (a legibility floor).
    min_cell_screen_px: float = 3.0
    min_change_interval_s: float = 0.5
    #: Fill the screen with more markers of the same board when they fit.
    fill_board: bool = True
    #: Gap between board markers, in marker cells.
    separation_cells: float = 1.0
    max_board_side: int = 7
    #: WhyCon outer diameter; None: the largest that fits the screen.
    whycon_outer_mm: float | None = None
    #: Scale WhyCon by the size rule too (otherwise it stays at one size).
    whycon_scaling: bool = False
    whycon_s: float = 0.5
    #: Alternate WhyCon ratios between configs (id banks); else always the first ratio.
    whycon_alternate_ratio: bool = True
    #: Id banks: consecutive configs of a family get disjoint ids / another WhyCon
    #: ratio. Off: every config of a family reuses bank 0's ids and the first ratio,
    #: and its command names no bank (``MarkerCommand.bank`` is None).
    id_banks: bool = True
    allow_unilateral_steering: bool = False
    #: Show the temporally coded beacon: True: first and whenever WhyCon is lost;
    #: False: never; "auto" (the default): when nothing is seen from a reported height
    #: (``update``'s ``height_m``) where the largest WhyCon spans fewer than
    #: ``beacon_enter_px`` (too small to be resolved: the beacon needs a few pixels).
    #: Without a height report "auto" never shows it.
    beacon_acquire: bool | str = "auto"
    #: 10 px: WhyCon's measured floor (>= 95 % correct at 8-11 px over the default
    #: rig's degradations). At 15 px a 320x240 camera 2.5 m over a laptop (14 px)
    #: already began on the beacon, where WhyCon lands it faster and surer.
    beacon_enter_px: float = 10.0
    #: Beacon -> WhyCon below this distance; None: where the largest WhyCon spans
    #: ``beacon_handover_px`` (well inside WhyCon's reliable range).
    beacon_exit_m: float | None = None
    beacon_handover_px: float = 30.0
    #: "distance": family by the switch distance (and beacon_exit_m); "accuracy": the
    #: family with the best expected pose from the measured curves (family_choice).
    choice: str = "distance"

    def __post_init__(self) -> None:
        positive = (
            "hysteresis_frac",
            "min_side_px",
            "size_step",
            "min_cell_screen_px",
            "separation_cells",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("confirm_s", "min_dwell_s", "lost_timeout_s", "min_change_interval_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.beacon_acquire not in (True, False, "auto"):
            raise ValueError(
                f"beacon_acquire must be True, False or 'auto', got {self.beacon_acquire!r}"
            )
        if not self.beacon_enter_px > 0:
            raise ValueError(f"beacon_enter_px must be positive, got {self.beacon_enter_px}")
        if self.choice not in ("distance", "accuracy"):
            raise ValueError(f"choice must be 'distance' or 'accuracy', got {self.choice!r}")
        for name in ("aruco_s", "whycon_s"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)}")
        if self.switch_distance_m is not None and not self.switch_distance_m > 0:
            raise ValueError(f"switch_distance_m must be positive, got {self.switch_distance_m}")
        if self.side_margin < 1:
            raise ValueError(f"side_margin must be >= 1, got {self.side_margin}")
        if self.min_consecutive < 1 or self.max_board_side < 1:
            raise ValueError("min_consecutive and max_board_side must be >= 1")
        if self.size_hysteresis_steps < 0:
            raise ValueError("size_hysteresis_steps must be >= 0")


@dataclass(frozen=True)
class Steering:
    """Displayed-only change for unilateral steering: rotation (deg, clockwise on
    screen), centre offset (mm, x right, y down) and scale of the displayed marker."""

    rotation_deg: float = 0.0
    offset_mm: tuple[float, float] = (0.0, 0.0)
    scale: float = 1.0

    @property
    def is_identity(self) -> bool:
        return self.rotation_deg == 0.0 and self.offset_mm == (0.0, 0.0) and self.scale == 1.0


@dataclass(frozen=True)
class MarkerCommand:
    """One new config. Send ``displayed_spec`` to the display; register
    ``model_spec`` (a(t)) in the timeline under ``config_id``. The two differ only
    in unilateral-steering mode. ``bank`` is what a detection of it names (None
    without id banks: a detection then names only its family)."""

    config_id: int
    displayed_spec: WhyCon | ArucoBoard | Beacon
    model_spec: WhyCon | ArucoBoard | Beacon
    bank: BankKey | None
    state: MarkerState
    reason: str


class MarkerController:
    """Chooses the marker family and size from distance estimates; pure, ``now`` is passed in.

    Call ``update(distance_m, now_s)`` once per pose (``distance_m`` None when
    the frame gave no pose); it returns a ``MarkerCommand`` when the display
    should change, else None. The first call always returns the initial
    WhyCon config (long range, so the marker is found from far away).
    """

    def __init__(
        self,
        camera: CameraModel,
        screen: ScreenGeometry,
        config: MarkerControllerConfig | None = None,
        banks: IdBanks | None = None,
    ) -> None:
        self.camera = camera
        self.screen = screen
        self.config = config or MarkerControllerConfig()
        self.banks = banks or IdBanks(dictionary=self.config.aruco_dictionary)
        cfg = self.config
        cells = ARUCO_DICTIONARIES[self.banks.dictionary][0] + 2
        self._cells = cells
        self.max_marker_mm = _FIT_SLACK * largest_square_marker_mm(
            screen.width_mm, screen.height_mm, cells, quiet_cells=1.0
        )
        self.min_marker_mm = cells * cfg.min_cell_screen_px / screen.px_per_mm
        if self.min_marker_mm >= self.max_marker_mm:
            raise ValueError(
                f"screen {screen.width_mm:.0f}x{screen.height_mm:.0f} mm cannot hold a legible "
                f"ArUco marker (needs > {self.min_marker_mm:.1f} mm)"
            )
        if cfg.switch_distance_m is not None:
            self.switch_distance_m = cfg.switch_distance_m
        else:
            self.switch_distance_m = switch_distance_m(
                camera.fx, self.max_marker_mm / 1000.0, cfg.min_side_px, cfg.side_margin
            )
        self.exit_distance_m = self.switch_distance_m * (1.0 + cfg.hysteresis_frac)
        self.max_whycon_outer_mm = _FIT_SLACK * min(screen.size_mm) / (1 + 2 * _WHYCON_QUIET)
        if cfg.whycon_outer_mm is not None and cfg.whycon_outer_mm > self.max_whycon_outer_mm:
            raise ValueError(
                f"whycon_outer_mm {cfg.whycon_outer_mm} does not fit the screen "
                f"(max {self.max_whycon_outer_mm:.1f} mm)"
            )
        self._ladder_ratio = 1.0 + cfg.size_step
        self._max_level = int(
            math.floor(
                math.log(self.max_marker_mm / self.min_marker_mm) / math.log(self._ladder_ratio)
            )
        )

        self._auto_beacon = cfg.beacon_acquire == "auto"
        forced = bool(cfg.beacon_acquire) and not self._auto_beacon
        self.state = MarkerState.BEACON if forced else MarkerState.WHYCON
        self._table = BEACON_TRANSITIONS if cfg.beacon_acquire else TRANSITIONS
        #: "auto": the beacon is shown when nothing is seen from above this height, m.
        self.beacon_enter_m = camera.fx * self.max_whycon_outer_mm / 1000.0 / cfg.beacon_enter_px
        self.beacon_exit_m = (
            cfg.beacon_exit_m
            if cfg.beacon_exit_m is not None
            else camera.fx * self.max_whycon_outer_mm / 1000.0 / cfg.beacon_handover_px
        )
        self._entered_s: float | None = None
        self._near_since: float | None = None
        self._far_since: float | None = None
        self._near_count = 0
        self._far_count = 0
        self._last_estimate_s: float | None = None
        self._last_command_s: float | None = None
        self._next_config_id = 0
        self._last_bank: dict[str, BankKey | None] = {"aruco_board": None, "whycon": None}
        self._aruco_level: int | None = None
        self._whycon_level: int | None = None
        self._steering = Steering()
        self._current: MarkerCommand | None = None

    # -- public ---------------------------------------------------------------------

    @property
    def current(self) -> MarkerCommand | None:
        """The last command issued (what should be on screen now)."""
        return self._current

    def set_steering(
        self,
        rotation_deg: float = 0.0,
        offset_mm: tuple[float, float] = (0.0, 0.0),
        scale: float = 1.0,
    ) -> None:
        """Rotate / offset / scale the displayed marker without changing a(t).

        Raises ValueError unless the config allows unilateral steering: it makes
        the pose estimate deliberately wrong, so it must be asked for.
        """
        if not self.config.allow_unilateral_steering:
            raise ValueError(
                "unilateral steering is off; set allow_unilateral_steering=True to use it"
            )
        if not (0.1 <= scale <= 10.0 and math.isfinite(rotation_deg) and abs(rotation_deg) <= 360):
            raise ValueError(f"steering out of range: rotation {rotation_deg}, scale {scale}")
        self._steering = Steering(
            float(rotation_deg), (float(offset_mm[0]), float(offset_mm[1])), float(scale)
        )

    def beacon_needed(self, height_m: float | None) -> bool:
        """ "auto": is the reported height one where WhyCon cannot be resolved?"""
        return height_m is not None and height_m > self.beacon_enter_m

    def update(
        self, distance_m: float | None, now_s: float, height_m: float | None = None
    ) -> MarkerCommand | None:
        """Feed one distance estimate (camera to marker, metres) or None; maybe get a command.

        ``height_m``: the autopilot's reported height above the ground (None: unknown),
        which decides whether "auto" shows the beacon."""
        if distance_m is not None and not (math.isfinite(distance_m) and distance_m > 0):
            raise ValueError(
                f"distance_m must be a positive finite number or None, got {distance_m}"
            )
        if self._entered_s is None:
            if self._auto_beacon and self.beacon_needed(height_m):
                self.state = MarkerState.BEACON
            self._entered_s = now_s
            self._last_estimate_s = now_s if distance_m is not None else None
            first = "beacon" if self.state == MarkerState.BEACON else "WhyCon"
            return self._issue(now_s, f"initial {first} (long range)", distance_m)

        event = self._event(distance_m, now_s)
        reason = None
        if event is not None and now_s - self._entered_s >= self.config.min_dwell_s:
            nxt = self._table.get((self.state, event))
            if self._auto_beacon and nxt == MarkerState.BEACON and not self.beacon_needed(height_m):
                nxt = None  # WhyCon can be resolved from here: keep looking for it
            if nxt is not None and self._rate_ok(now_s):
                self.state = nxt
                self._entered_s = now_s
                self._reset_guards()
                self._aruco_level = None
                self._whycon_level = None
                return self._issue(now_s, f"{event.value}: switch to {nxt.value}", distance_m)
        if not self._rate_ok(now_s):
            return None
        if distance_m is not None and self._resize_wanted(distance_m):
            reason = f"resize for distance {distance_m:.2f} m"
        elif self._current is not None and self._steering_changed():
            reason = "steering changed"
        if reason is None:
            return None
        return self._issue(now_s, reason, distance_m)

    # -- guards ---------------------------------------------------------------------

    def _reset_guards(self) -> None:
        self._near_since = self._far_since = None
        self._near_count = self._far_count = 0

    def _event(self, distance_m: float | None, now_s: float) -> MarkerEvent | None:
        cfg = self.config
        if distance_m is None:
            last = self._last_estimate_s if self._last_estimate_s is not None else self._entered_s
            if now_s - last >= cfg.lost_timeout_s:
                return MarkerEvent.LOST
            return None
        self._last_estimate_s = now_s
        if self.state == MarkerState.BEACON:
            # The beacon has one way out: close enough for WhyCon, confirmed like NEAR.
            leave = (
                self.expected_choice(distance_m).candidate.family != "beacon"
                if cfg.choice == "accuracy"
                else distance_m < self.beacon_exit_m
            )
            if leave:
                self._near_since = now_s if self._near_since is None else self._near_since
                self._near_count += 1
            else:
                self._near_since, self._near_count = None, 0
            if (
                self._near_count >= cfg.min_consecutive
                and now_s - self._near_since >= cfg.confirm_s
            ):
                return MarkerEvent.ACQUIRED
            return None
        if cfg.choice == "accuracy":
            # The family with the best expected pose at this distance, not a threshold.
            fam = self.expected_choice(distance_m).candidate.family
            near, far = fam == "aruco_board", fam != "aruco_board"
        else:
            near, far = distance_m < self.switch_distance_m, distance_m > self.exit_distance_m
        if self.state == MarkerState.WHYCON and cfg.beacon_acquire:
            # Far for WhyCon means where its ring is too small to be resolved reliably.
            far = distance_m > self.beacon_enter_m
        if near:
            self._near_since = now_s if self._near_since is None else self._near_since
            self._near_count += 1
        else:
            self._near_since, self._near_count = None, 0
        if far:
            self._far_since = now_s if self._far_since is None else self._far_since
            self._far_count += 1
        else:
            self._far_since, self._far_count = None, 0
        if (
            self._near_since is not None
            and self._near_count >= cfg.min_consecutive
            and now_s - self._near_since >= cfg.confirm_s
        ):
            return MarkerEvent.NEAR
        if (
            self._far_since is not None
            and self._far_count >= cfg.min_consecutive
            and now_s - self._far_since >= cfg.confirm_s
        ):
            return MarkerEvent.FAR
        return None

    def _rate_ok(self, now_s: float) -> bool:
        return (
            self._last_command_s is None
            or now_s - self._last_command_s >= self.config.min_change_interval_s
        )

    # -- sizes ----------------------------------------------------------------------

    def ladder_size_mm(self, level: int, family: str = "aruco_board") -> float:
        """Marker side (ArUco) or outer diameter (WhyCon) of ladder ``level``, mm (0 = largest)."""
        top = self.max_marker_mm if family == "aruco_board" else self.max_whycon_outer_mm
        return top / self._ladder_ratio**level

    def _level_float(self, size_mm: float, family: str) -> float:
        top = self.max_marker_mm if family == "aruco_board" else self.max_whycon_outer_mm
        return max(0.0, math.log(top / size_mm) / math.log(self._ladder_ratio))

    def _target_level(self, distance_m: float, family: str, current: int | None) -> int:
        s = self.config.aruco_s if family == "aruco_board" else self.config.whycon_s
        raw_mm = 1000.0 * marker_size_m(distance_m, self.camera.half_fov_min_rad, s)
        n_f = self._level_float(raw_mm, family)
        h = self.config.size_hysteresis_steps
        if current is not None and current - 1 - h < n_f <= current + h:
            return current
        # ceil: the ladder size at or below the rule's size, so it still fits the view.
        return min(self._max_level, int(math.ceil(n_f - 1e-9)))

    def _resize_wanted(self, distance_m: float) -> bool:
        if self.state == MarkerState.ARUCO:
            return (
                self._target_level(distance_m, "aruco_board", self._aruco_level)
                != self._aruco_level
            )
        if self.config.whycon_scaling:
            return (
                self._target_level(distance_m, "whycon", self._whycon_level) != self._whycon_level
            )
        return False

    def _steering_changed(self) -> bool:
        cur = self._current
        assert cur is not None
        return cur.displayed_spec != self._apply_steering(cur.model_spec)

    # -- building specs -------------------------------------------------------------

    def expected_choice(self, distance_m: float) -> Choice:
        """The family and size with the best expected pose at ``distance_m`` (the measured
        accuracy curves, ``control.family_choice``): the largest WhyCon, the board at
        the size the ladder would give, and the beacon when ``beacon_acquire`` is on."""
        level = self._target_level(distance_m, "aruco_board", self._aruco_level)
        cands = [
            Candidate("whycon", self.max_whycon_outer_mm / 1000.0),
            Candidate("aruco_board", self.ladder_size_mm(level, "aruco_board") / 1000.0),
        ]
        if self.config.beacon_acquire:
            cands.append(Candidate("beacon", min(self.beacon_spec().extent_mm()) / 1000.0))
        return best_marker(cands, distance_m, self.camera.fx)

    def beacon_spec(self) -> Beacon:
        """The beacon as large as the screen: every screen pixel blinks."""
        w, h = self.screen.size_mm
        return Beacon(width_mm=round(_FIT_SLACK * w, 3), height_mm=round(_FIT_SLACK * h, 3))

    def _issue(self, now_s: float, reason: str, distance_m: float | None) -> MarkerCommand:
        if self.state == MarkerState.BEACON:
            spec = self.beacon_spec()
            cmd = MarkerCommand(self._next_config_id, spec, spec, None, self.state, reason)
            self._next_config_id += 1
            self._last_command_s = now_s
            self._current = cmd
            return cmd
        if self.state == MarkerState.ARUCO:
            if distance_m is not None:
                self._aruco_level = self._target_level(distance_m, "aruco_board", self._aruco_level)
            elif self._aruco_level is None:
                self._aruco_level = 0
            model, displayed, bank = self._aruco_specs(self._aruco_level)
        else:
            if self.config.whycon_scaling and distance_m is not None:
                self._whycon_level = self._target_level(distance_m, "whycon", self._whycon_level)
            model, displayed, bank = self._whycon_specs()
        cmd = MarkerCommand(
            config_id=self._next_config_id,
            displayed_spec=displayed,
            model_spec=model,
            bank=bank if self.config.id_banks else None,
            state=self.state,
            reason=reason,
        )
        self._next_config_id += 1
        self._last_command_s = now_s
        if bank is not None:
            self._last_bank[bank.family] = bank
        self._current = cmd
        return cmd

    def _fits(self, spec: WhyCon | ArucoBoard) -> bool:
        w, h = spec.extent_mm()
        ox, oy = spec.center_offset_mm
        sw, sh = self.screen.size_mm
        return w + 2 * abs(ox) <= sw and h + 2 * abs(oy) <= sh

    def board_layout(self, marker_mm: float, max_ids: int) -> tuple[int, int]:
        """(cols, rows) of the board for a marker side: odd counts (a marker sits
        at the screen centre, under a centred camera), as many as fit the screen
        with separation and quiet zone, capped by ``max_board_side`` and ``max_ids``."""
        if not self.config.fill_board:
            return (1, 1)
        cell = marker_mm / self._cells
        sep = self.config.separation_cells * cell

        def fit(span_mm: float) -> int:
            n = int(math.floor((span_mm - 2 * cell + sep) / (marker_mm + sep) + 1e-9))
            n = max(1, min(n, self.config.max_board_side))
            return n if n % 2 == 1 else n - 1

        cols, rows = fit(self.screen.width_mm), fit(self.screen.height_mm)
        while cols * rows > max_ids:
            if cols >= rows and cols > 1:
                cols -= 2
            elif rows > 1:
                rows -= 2
            else:
                break
        return (max(cols, 1), max(rows, 1))

    def largest_board_specs(self) -> tuple[ArucoBoard, ArucoBoard, BankKey]:
        """(model, displayed, bank) of the largest board that fits the screen (ladder level 0).

        The static-ArUco baseline shows it throughout; the benches size their sweeps by it.
        """
        return self._aruco_specs(0)

    def _aruco_specs(self, level: int) -> tuple[ArucoBoard, ArucoBoard, BankKey]:
        # Without id banks every board starts over at bank 0: the same ids each time.
        prev = self._last_bank["aruco_board"] if self.config.id_banks else None
        bank = self.banks.next_key("aruco_board", prev)
        bank_ids = self.banks.aruco_bank_ids(bank.index)
        while True:
            marker_mm = self.ladder_size_mm(level)
            cols, rows = self.board_layout(marker_mm, len(bank_ids))
            model = ArucoBoard(
                dictionary=self.banks.dictionary,
                ids=bank_ids[: cols * rows],
                cols=cols,
                rows=rows,
                marker_length_mm=round(marker_mm, 3),
                separation_mm=round(self.config.separation_cells * marker_mm / self._cells, 3),
            )
            displayed = self._apply_steering(model)
            # Steering may push the displayed board off the screen: step down the ladder.
            if self._fits(displayed) or level >= self._max_level:
                return model, displayed, bank
            level += 1

    def _whycon_specs(self) -> tuple[WhyCon, WhyCon, BankKey]:
        cfg = self.config
        prev = self._last_bank["whycon"]
        if cfg.whycon_alternate_ratio and cfg.id_banks:
            bank = self.banks.next_key("whycon", prev)
        else:
            bank = self.banks.next_key("whycon", None)
        ratio = self.banks.whycon_ratio(bank)
        if cfg.whycon_scaling and self._whycon_level is not None:
            outer = self.ladder_size_mm(self._whycon_level, "whycon")
        else:
            outer = cfg.whycon_outer_mm or self.max_whycon_outer_mm
        while True:
            model = WhyCon(
                outer_diameter_mm=round(outer, 3), inner_diameter_mm=round(outer * ratio, 3)
            )
            displayed = self._apply_steering(model)
            if self._fits(displayed) or outer < 5.0:
                return model, displayed, bank
            outer /= self._ladder_ratio

    def _apply_steering(self, spec):
        st = self._steering
        if st.is_identity:
            return spec
        update: dict = {"center_offset_mm": st.offset_mm}
        if isinstance(spec, ArucoBoard):
            update["rotation_deg"] = st.rotation_deg
            update["marker_length_mm"] = spec.marker_length_mm * st.scale
            update["separation_mm"] = spec.separation_mm * st.scale
        else:
            update["outer_diameter_mm"] = spec.outer_diameter_mm * st.scale
            update["inner_diameter_mm"] = spec.inner_diameter_mm * st.scale
        # model_copy skips validation; rebuild so the displayed spec is validated too.
        return type(spec)(**{**spec.model_dump(), **update})
