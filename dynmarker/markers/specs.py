"""Marker specifications and their 3D models (the paper's a(t)).

A spec says what a display shows, in millimetres on the screen. Its 3D model
is given in the **marker frame**, which is the screen frame: origin at the
screen centre, x to the right, y down the screen, z into the screen (OpenCV
convention), in metres. A spec's ``center_offset_mm`` and ``rotation_deg``
place the drawing on the screen, so they are part of the model: a pose
estimated against the model is always the pose of the screen, whatever
config is shown. (The opt-in "unilateral steering" mode of the controller
exploits exactly that: it changes offset or rotation on screen while the
station keeps the old model.)

``rotation_deg`` turns the drawing about the marker frame's z axis; with y
pointing down the screen, a positive angle turns it clockwise as seen by a
viewer looking at the screen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from dynmarker.markers.dictionaries import ARUCO_DICTIONARIES as _DICTIONARIES

#: ArUco dictionaries we accept (OpenCV's predefined ones and registered custom
#: ones), with their bit size and number of ids: see dynmarker.markers.dictionaries.
ARUCO_DICTIONARIES = _DICTIONARIES

#: Largest physical size a spec may ask for; no screen is bigger than this.
MAX_SIZE_MM = 10_000.0


class _Spec(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    center_offset_mm: tuple[float, float] = Field(
        default=(0.0, 0.0),
        description="Offset of the drawing's centre from the screen centre, "
        "(x right, y down), millimetres.",
    )

    @field_validator("center_offset_mm")
    @classmethod
    def _offset_bounded(cls, v: tuple[float, float]) -> tuple[float, float]:
        if any(abs(c) > MAX_SIZE_MM for c in v):
            raise ValueError(f"center_offset_mm {v} exceeds ±{MAX_SIZE_MM} mm")
        return v


class WhyCon(_Spec):
    """A WhyCon circle: a black ring of outer diameter around a white disk."""

    kind: Literal["whycon"] = "whycon"
    outer_diameter_mm: float = Field(gt=0, le=MAX_SIZE_MM)
    inner_diameter_mm: float = Field(gt=0, le=MAX_SIZE_MM)

    @model_validator(mode="after")
    def _inner_smaller(self) -> WhyCon:
        if not self.inner_diameter_mm < self.outer_diameter_mm:
            raise ValueError(
                f"inner_diameter_mm ({self.inner_diameter_mm}) must be smaller than "
                f"outer_diameter_mm ({self.outer_diameter_mm})"
            )
        return self

    @property
    def diameter_ratio(self) -> float:
        """Inner over outer diameter; the detector measures it, so it tells configs apart."""
        return self.inner_diameter_mm / self.outer_diameter_mm

    def quiet_zone_mm(self) -> float:
        """White margin needed around the ring so the detector sees a closed ring."""
        return 0.1 * self.outer_diameter_mm

    def extent_mm(self) -> tuple[float, float]:
        """Width and height of the drawing including its quiet zone, mm."""
        d = self.outer_diameter_mm + 2 * self.quiet_zone_mm()
        return (d, d)

    def model_3d(self, screen_size_mm: tuple[float, float] | None = None) -> WhyConModel:
        """The ring's model; ``screen_size_mm`` (the display area it is drawn on, all
        white around it) adds that area as the model's ``surround_marker_m``."""
        cx, cy = self.center_offset_mm
        surround = None
        if screen_size_mm is not None:
            w_m, h_m = (float(v) / 1000.0 for v in screen_size_mm)
            surround = (-w_m / 2, -h_m / 2, w_m / 2, h_m / 2)
        return WhyConModel(
            outer_diameter_m=self.outer_diameter_mm / 1000.0,
            inner_diameter_m=self.inner_diameter_mm / 1000.0,
            center_marker_m=np.array([cx / 1000.0, cy / 1000.0, 0.0]),
            surround_marker_m=surround,
        )


class ArucoBoard(_Spec):
    """A grid of ArUco markers that share one coordinate frame.

    ``ids`` are laid out row-major, top-left first, ``cols * rows`` of them.
    """

    kind: Literal["aruco_board"] = "aruco_board"
    dictionary: str = "DICT_4X4_50"
    ids: tuple[int, ...] = Field(min_length=1, max_length=1024)
    cols: int = Field(default=1, ge=1, le=64)
    rows: int = Field(default=1, ge=1, le=64)
    marker_length_mm: float = Field(gt=0, le=MAX_SIZE_MM)
    separation_mm: float = Field(default=0.0, ge=0, le=MAX_SIZE_MM)
    rotation_deg: float = Field(default=0.0, ge=-360.0, le=360.0)

    @model_validator(mode="after")
    def _consistent(self) -> ArucoBoard:
        if self.dictionary not in ARUCO_DICTIONARIES:
            raise ValueError(
                f'unknown ArUco dictionary "{self.dictionary}"; '
                f"known: {', '.join(sorted(ARUCO_DICTIONARIES))}"
            )
        if len(self.ids) != self.cols * self.rows:
            raise ValueError(
                f"{len(self.ids)} ids for a {self.cols}x{self.rows} grid "
                f"(needs {self.cols * self.rows})"
            )
        n_ids = ARUCO_DICTIONARIES[self.dictionary][1]
        bad = [i for i in self.ids if not 0 <= i < n_ids]
        if bad:
            raise ValueError(f"ids {bad} outside {self.dictionary} (0..{n_ids - 1})")
        if len(set(self.ids)) != len(self.ids):
            raise ValueError(f"ids repeat within one board: {list(self.ids)}")
        return self

    @property
    def bits(self) -> int:
        """Data bits per side of one marker (4 for DICT_4X4_*)."""
        return ARUCO_DICTIONARIES[self.dictionary][0]

    @property
    def cells(self) -> int:
        """Cells per side of one marker including its black border."""
        return self.bits + 2

    def board_size_mm(self) -> tuple[float, float]:
        """Width and height of the grid of markers, unrotated, mm."""
        w = self.cols * self.marker_length_mm + (self.cols - 1) * self.separation_mm
        h = self.rows * self.marker_length_mm + (self.rows - 1) * self.separation_mm
        return (w, h)

    def quiet_zone_mm(self) -> float:
        """White margin around the board: one marker cell, as ArUco needs."""
        return self.marker_length_mm / self.cells

    def extent_mm(self) -> tuple[float, float]:
        """Axis-aligned width and height of the rotated board with its quiet zone, mm."""
        w, h = self.board_size_mm()
        q = self.quiet_zone_mm()
        w, h = w + 2 * q, h + 2 * q
        a = math.radians(self.rotation_deg)
        c, s = abs(math.cos(a)), abs(math.sin(a))
        return (w * c + h * s, w * s + h * c)

    def marker_corners_board_mm(self) -> dict[int, np.ndarray]:
        """Corners of each marker in the unrotated board frame (origin at its centre), mm.

        Returns id -> shape (4, 2), in OpenCV's order: top-left, top-right,
        bottom-right, bottom-left.
        """
        w, h = self.board_size_mm()
        pitch = self.marker_length_mm + self.separation_mm
        L = self.marker_length_mm
        out: dict[int, np.ndarray] = {}
        for k, marker_id in enumerate(self.ids):
            r, c = divmod(k, self.cols)
            x0 = -w / 2 + c * pitch
            y0 = -h / 2 + r * pitch
            out[marker_id] = np.array(
                [[x0, y0], [x0 + L, y0], [x0 + L, y0 + L], [x0, y0 + L]], dtype=np.float64
            )
        return out

    def model_3d(self) -> ArucoBoardModel:
        a = math.radians(self.rotation_deg)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        off = np.asarray(self.center_offset_mm, dtype=np.float64)
        corners: dict[int, np.ndarray] = {}
        for marker_id, c_mm in self.marker_corners_board_mm().items():
            xy_m = (c_mm @ R.T + off) / 1000.0
            corners[marker_id] = np.column_stack([xy_m, np.zeros(4)])
        return ArucoBoardModel(dictionary=self.dictionary, corners_marker_m=corners)


#: The default beacon code: a 7-chip maximal-length sequence (1 = patch dark). Its
#: cyclic autocorrelation is flat off the peak, so no shift of it looks like itself,
#: and its runs (1, 2 and 3 chips) are not a period a moving texture repeats.
BEACON_CODE = "1001011"


class Beacon(_Spec):
    """A temporally coded beacon: a large patch that goes dark and light by a known code.

    Only a screen can show it. The display lights chip ``k`` of ``code`` (``"1"``: the
    patch black, ``"0"``: white, like the rest of the screen) from the first refresh at
    or after ``t_presented + k * chip_ms``, cyclically, where ``t_presented`` is when
    the config first lit up (the displayed-ack's time). The station knows that time,
    so it knows the phase: see :mod:`dynmarker.markers.beacon` for the schedule.
    """

    kind: Literal["beacon"] = "beacon"
    width_mm: float = Field(gt=0, le=MAX_SIZE_MM)
    height_mm: float = Field(gt=0, le=MAX_SIZE_MM)
    code: str = Field(default=BEACON_CODE, pattern=r"^[01]{4,64}$")
    #: 125 ms: 3.75 frames of a 30 fps camera, 7.5 refreshes of a 60 Hz panel. Not a whole
    #: number of camera frames, so no row can lock onto a bad phase; long enough that
    #: every row sees each chip clear of its flips (exposure + timing error + one refresh).
    chip_ms: float = Field(default=125.0, ge=20.0, le=2000.0)

    @model_validator(mode="after")
    def _both_states(self) -> Beacon:
        if "0" not in self.code or "1" not in self.code:
            raise ValueError(f"beacon code {self.code!r} must contain both 0 and 1")
        return self

    def extent_mm(self) -> tuple[float, float]:
        """The patch; it needs no quiet zone (the detector looks at its blinking)."""
        return (self.width_mm, self.height_mm)

    def model_3d(self) -> BeaconModel:
        cx, cy = self.center_offset_mm
        return BeaconModel(
            width_m=self.width_mm / 1000.0,
            height_m=self.height_mm / 1000.0,
            center_marker_m=np.array([cx / 1000.0, cy / 1000.0, 0.0]),
            code=self.code,
            chip_s=self.chip_ms / 1000.0,
        )


class Blank(_Spec):
    """A white screen: shown between configs or when nothing should be detected."""

    kind: Literal["blank"] = "blank"

    def extent_mm(self) -> tuple[float, float]:
        return (0.0, 0.0)

    def model_3d(self) -> None:
        return None


MarkerSpec = Annotated[WhyCon | ArucoBoard | Beacon | Blank, Field(discriminator="kind")]


@dataclass(frozen=True)
class WhyConModel:
    """3D model of a WhyCon circle in the marker frame, metres."""

    outer_diameter_m: float
    inner_diameter_m: float
    center_marker_m: np.ndarray  # shape (3,)
    #: The white area around the ring (the screen's display area), (x0, y0, x1, y1) in
    #: the marker frame, or None when unknown. Seen from far, its edge blurs into the
    #: band; the detector's model fit uses it to keep the ring's size unbiased.
    surround_marker_m: tuple[float, float, float, float] | None = None

    @property
    def diameter_ratio(self) -> float:
        return self.inner_diameter_m / self.outer_diameter_m

    def surround_in_radii(self) -> tuple[float, float, float, float] | None:
        """``surround_marker_m`` from the ring's centre, in units of its outer radius; None
        when unknown or when it does not hold the ring."""
        if self.surround_marker_m is None:
            return None
        r = self.outer_diameter_m / 2
        cx, cy = float(self.center_marker_m[0]), float(self.center_marker_m[1])
        x0, y0, x1, y1 = self.surround_marker_m
        out = ((x0 - cx) / r, (y0 - cy) / r, (x1 - cx) / r, (y1 - cy) / r)
        if not (out[0] < -1.0 < 1.0 < out[2] and out[1] < -1.0 < 1.0 < out[3]):
            return None
        return out


@dataclass(frozen=True)
class ArucoBoardModel:
    """3D model of an ArUco board: every marker's corners in the marker frame, metres.

    ``corners_marker_m``: id -> shape (4, 3), OpenCV corner order, z = 0.
    """

    dictionary: str
    corners_marker_m: dict[int, np.ndarray]

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(self.corners_marker_m)


@dataclass(frozen=True)
class BeaconModel:
    """What the station knows of a beacon: its patch (marker frame, metres) and its code."""

    width_m: float
    height_m: float
    center_marker_m: np.ndarray  # shape (3,)
    code: str
    chip_s: float
